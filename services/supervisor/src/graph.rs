//! The process graph of a set, as data: which service publishes and which subscribes each
//! topic, from the ports every service declares (`<binary> --ports`, see
//! `dualcam_runtime::service`). Pure: the driver (`dualcam up --dry-run`) gathers the
//! declarations; this checks and prints them.
//!
//! A set is refused when a topic a service subscribes has no publisher, when two services
//! publish a topic that admits one (`shared` is false: a second publisher is a wiring
//! mistake, two cameras both called `ground`), or when a publisher and a subscriber of one
//! topic disagree on its message type. The supervisor's own ports take part: it publishes
//! the transmitter's control topic; its subscriptions only observe, so they need no
//! publisher (a hardware set has no plant truth). The topics of [`FROM_TOOLS`] are fed by a
//! `dualcam` command, not by a service.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use dualcam_ipc::{
    Actuation, ControlCommand, Heartbeat, HostRequest, HostStatus, PlantState, PoseEstimate,
    RoverState, TransmitterControl, TransmitterStatus, names,
};
use dualcam_runtime::{Direction, PortDecl, Qos};

/// One process of the graph and its ports.
#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    /// The manifest's service name.
    pub service: String,
    /// Its declared ports.
    pub ports: Vec<PortDecl>,
    /// True for a process whose subscriptions only observe (the supervisor).
    pub observer: bool,
}

/// The name the supervisor has in the graph.
pub const SUPERVISOR: &str = "supervisor";

/// The supervisor's own ports (what `run::up` opens); a host's part of a split set adds
/// its table and requests to and from the other hosts' supervisors.
pub fn supervisor_node(split: bool) -> Node {
    fn port<T>(direction: Direction, topic: &str, qos: Qos) -> PortDecl {
        PortDecl::new::<T>(&topic.replace('/', "-"), direction, topic.into(), qos)
    }
    fn sub<T>(topic: &str, qos: Qos) -> PortDecl {
        port::<T>(Direction::Subscribe, topic, qos)
    }
    fn publ<T>(topic: &str, qos: Qos) -> PortDecl {
        port::<T>(Direction::Publish, topic, qos)
    }
    let mut ports = vec![
        sub::<Heartbeat>(names::HEARTBEAT, Qos::HEARTBEAT),
        sub::<PlantState>(names::PLANT, Qos::STREAM),
        sub::<RoverState>(names::ROVER, Qos::STREAM),
        sub::<PoseEstimate>(names::POSE, Qos::STREAM),
        sub::<Actuation>(names::TRANSMITTED, Qos::STREAM),
        sub::<ControlCommand>(names::COMMAND, Qos::MULTI),
        sub::<TransmitterStatus>(names::TRANSMITTER_STATUS, Qos::LATEST),
        PortDecl::new::<TransmitterControl>(
            "tx-control",
            Direction::Publish,
            names::TRANSMITTER_CONTROL.into(),
            Qos::MULTI,
        ),
    ];
    if split {
        ports.extend([
            publ::<HostStatus>(names::SUPERVISOR_STATUS, Qos::MULTI),
            sub::<HostStatus>(names::SUPERVISOR_STATUS, Qos::MULTI),
            publ::<HostRequest>(names::SUPERVISOR_REMOTE, Qos::MULTI),
            sub::<HostRequest>(names::SUPERVISOR_REMOTE, Qos::MULTI),
        ]);
    }
    Node {
        service: SUPERVISOR.into(),
        ports,
        observer: true,
    }
}

/// Every service publishes its heartbeat (the actor opens it, not the service's ports).
fn heartbeat() -> PortDecl {
    PortDecl::new::<Heartbeat>(
        "heartbeat",
        Direction::Publish,
        names::HEARTBEAT.into(),
        Qos::HEARTBEAT,
    )
}

/// Topics a `dualcam` command publishes into a running set (`dualcam head` points the pan/tilt
/// head): a subscriber of one needs no publisher among the set's services.
pub const FROM_TOOLS: &[&str] = &[names::HEAD_COMMAND];

/// One topic: who publishes it, who subscribes, and its message type.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Topic {
    /// Publishing services, in manifest order.
    pub publishers: Vec<String>,
    /// Subscribing services, in manifest order.
    pub subscribers: Vec<String>,
    /// (service, message type) of every port on it.
    pub messages: Vec<(String, String)>,
    /// Whether several publishers are allowed.
    pub shared: bool,
}

/// The graph: topics by name.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Graph {
    pub topics: BTreeMap<String, Topic>,
}

/// Builds the graph of `nodes` (the supervisor's own node is added) and checks it; the
/// error lists every wiring mistake.
pub fn check(nodes: &[Node]) -> Result<Graph, Vec<String>> {
    check_with(nodes, false)
}

/// [`check`] for a host's part of a split set (`split`): the supervisor's own ports include
/// its table and requests to and from the other hosts.
pub fn check_with(nodes: &[Node], split: bool) -> Result<Graph, Vec<String>> {
    let mut all: Vec<Node> = nodes.to_vec();
    all.push(supervisor_node(split));
    let mut g = Graph::default();
    let mut observers: BTreeMap<String, bool> = BTreeMap::new();
    for n in &all {
        observers.insert(n.service.clone(), n.observer);
        let beat = (!n.observer).then(heartbeat);
        for p in n.ports.iter().chain(beat.iter()) {
            let t = g.topics.entry(p.topic.clone()).or_default();
            let list = match p.direction {
                Direction::Publish => &mut t.publishers,
                Direction::Subscribe => &mut t.subscribers,
            };
            if !list.contains(&n.service) {
                list.push(n.service.clone());
            }
            t.messages.push((n.service.clone(), p.message.clone()));
            t.shared |= p.shared;
        }
    }
    let mut errors = Vec::new();
    for (name, t) in &g.topics {
        let needy: Vec<&String> = t
            .subscribers
            .iter()
            .filter(|s| !observers.get(*s).copied().unwrap_or(false))
            .collect();
        if t.publishers.is_empty() && !needy.is_empty() && !FROM_TOOLS.contains(&name.as_str()) {
            errors.push(format!(
                "topic {name}: subscribed by {} but no service of the set publishes it",
                join(&needy)
            ));
        }
        if t.publishers.len() > 1 && !t.shared {
            errors.push(format!(
                "topic {name}: published by {} but it admits one publisher (two services of one role?)",
                join(&t.publishers.iter().collect::<Vec<_>>())
            ));
        }
        let mut kinds: Vec<&str> = t.messages.iter().map(|(_, m)| m.as_str()).collect();
        kinds.sort_unstable();
        kinds.dedup();
        if kinds.len() > 1 {
            let who: Vec<String> = t
                .messages
                .iter()
                .map(|(s, m)| format!("{s} ({m})"))
                .collect();
            errors.push(format!(
                "topic {name}: its ports disagree on the message type: {}",
                who.join(", ")
            ));
        }
    }
    if errors.is_empty() {
        Ok(g)
    } else {
        Err(errors)
    }
}

fn join(v: &[&String]) -> String {
    v.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(", ")
}

impl Graph {
    /// One line per topic: `topic (Message): publishers -> subscribers`.
    pub fn describe(&self) -> String {
        let mut s = String::new();
        for (name, t) in &self.topics {
            let message = t.messages.first().map_or("", |(_, m)| m.as_str());
            let subs = if t.subscribers.is_empty() {
                "(no subscriber)".to_string()
            } else {
                t.subscribers.join(", ")
            };
            let pubs = if t.publishers.is_empty() && FROM_TOOLS.contains(&name.as_str()) {
                "(a dualcam command)".to_string()
            } else {
                t.publishers.join(", ")
            };
            let _ = writeln!(s, "  {name:<22} {message:<18} {pubs} -> {subs}");
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn port(dir: Direction, topic: &str, message: &str, shared: bool) -> PortDecl {
        PortDecl {
            port: topic.into(),
            direction: dir,
            topic: topic.into(),
            message: message.into(),
            shared,
            qos: if shared { Qos::MULTI } else { Qos::STREAM },
        }
    }

    fn node(service: &str, ports: Vec<PortDecl>) -> Node {
        Node {
            service: service.into(),
            ports,
            observer: false,
        }
    }

    fn set() -> Vec<Node> {
        use Direction::*;
        vec![
            node(
                "camera",
                vec![port(Publish, "frames/ground", "Frame", false)],
            ),
            node(
                "tracker",
                vec![
                    port(Subscribe, "frames/ground", "Frame", false),
                    port(Publish, "blobs/ground", "BlobList", false),
                ],
            ),
            node(
                "estimator",
                vec![port(Subscribe, "blobs/ground", "BlobList", false)],
            ),
        ]
    }

    #[test]
    fn a_wired_set_passes_and_prints_every_edge() {
        let g = check(&set()).unwrap();
        let t = &g.topics["frames/ground"];
        assert_eq!(
            (t.publishers.clone(), t.subscribers.clone()),
            (vec!["camera".to_string()], vec!["tracker".to_string()])
        );
        let text = g.describe();
        assert!(
            text.contains("frames/ground") && text.contains("camera -> tracker"),
            "{text}"
        );
        // every service beats; the supervisor listens
        assert!(g.topics[names::HEARTBEAT].publishers.len() == 3);
    }

    #[test]
    fn a_missing_publisher_a_second_publisher_and_a_type_clash_are_refused() {
        let mut s = set();
        s.remove(0);
        let e = check(&s).unwrap_err();
        assert!(
            e.iter()
                .any(|e| e.contains("frames/ground") && e.contains("no service")),
            "{e:?}"
        );

        let mut s = set();
        s.push(node(
            "camera-2",
            vec![port(Direction::Publish, "frames/ground", "Frame", false)],
        ));
        let e = check(&s).unwrap_err();
        assert!(
            e.iter()
                .any(|e| e.contains("camera, camera-2") && e.contains("one publisher")),
            "{e:?}"
        );

        let mut s = set();
        s[2].ports[0].message = "Frame".into();
        let e = check(&s).unwrap_err();
        assert!(e.iter().any(|e| e.contains("disagree")), "{e:?}");
    }

    #[test]
    fn shared_topics_take_several_publishers_and_observers_need_none() {
        let mut s = set();
        s.push(node(
            "controller-1",
            vec![port(Direction::Publish, "command", "ControlCommand", true)],
        ));
        s.push(node(
            "controller-2",
            vec![port(Direction::Publish, "command", "ControlCommand", true)],
        ));
        check(&s).unwrap();
        // the supervisor subscribes the plant's truth; a set without a plant is fine
        let g = check(&set()).unwrap();
        assert!(g.topics[names::PLANT].publishers.is_empty());
    }
}
