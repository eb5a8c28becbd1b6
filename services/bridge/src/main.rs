//! `dualcam-bridge`: carries chosen iceoryx2 topics between two hosts over Zenoh.
//!
//! One bridge runs on each host. Its `--send` topics are read from this host's iceoryx2
//! world and put on Zenoh; its `--receive` topics are taken from Zenoh and published into
//! this host's world. Every message carries the sender's session, a sequence number per
//! topic and its send stamp ([`wire`]); the receiving side keeps the latest-wins accounting
//! of [`dualcam_runtime::link`] (duplicates, late, lost, restarts, the link up or down) and
//! converts every stamp into its own clock with [`dualcam_runtime::clocksync`], fed by a
//! two-way probe of the peer's clock several times a second. The summary line gives, per
//! topic, the counts and the link's one-way latency, and the clock offset, its uncertainty
//! and the drift.
//!
//! Threads: the service loop (iceoryx2 → Zenoh, the shape of every dualcam service; its tick
//! also watches the received topics' links go down); a prober. Zenoh → iceoryx2 runs in
//! Zenoh's own callback: it stamps the arrival, decodes, converts and publishes at once
//! through a thread-safe iceoryx2 node, so that a message is not handed to another thread
//! on its way (that wake-up cost as much as a third of the hop here). What bounds the
//! backlog is Zenoh's own queues, the subscribers' iceoryx2 buffers (the newest win) and
//! `--max-age-ms`.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::anyhow;
use dualcam_bridge::security::{self, Split, Transport};
use dualcam_bridge::wire::{self, Carried, Header, Kind};
use dualcam_bridge::zenoh_config;
use dualcam_ipc::{
    Actuation, BlobList, ControlCommand, Frame, Heartbeat, HostRequest, HostStatus, PlantState,
    PoseEstimate, Trigger,
};
use dualcam_runtime::clocksync::{ClockSync, Estimate, Probe, SyncConfig};
use dualcam_runtime::link::{Link, LinkConfig, LinkCounts, Verdict};
use dualcam_runtime::service::{Direction, Event, PortDecl, Ports, Service};
use dualcam_runtime::{
    Actor, ActorSpec, EventPublisher, EventSubscriber, Exit, Flow, Input, LoopCtx, Qos,
    RuntimeError, now_ns,
};
use hdrhistogram::Histogram;
use iceoryx2::prelude::{Node, NodeBuilder, ZeroCopySend, ipc_threadsafe};
use serde::Serialize;
use zenoh::Wait;

/// A topic carried one way: its kind and its name in the deployment.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Route {
    kind: Kind,
    topic: String,
}

fn parse_route(s: &str) -> Result<Route, String> {
    let (kind, topic) = s
        .split_once(':')
        .ok_or_else(|| format!("`{s}`: expected KIND:TOPIC, e.g. blobs:blobs/onboard"))?;
    let kind = Kind::parse(kind).map_err(|e| e.to_string())?;
    if topic.is_empty() || topic.contains(['*', '$', '#', '?']) || topic.starts_with('/') {
        return Err(format!(
            "`{s}`: the topic must be a plain name relative to the deployment"
        ));
    }
    Ok(Route {
        kind,
        topic: topic.into(),
    })
}

fn qos_of(kind: Kind) -> Qos {
    match kind {
        Kind::Blobs | Kind::Pose | Kind::Actuation | Kind::Plant => Qos::STREAM,
        Kind::Heartbeat => Qos::HEARTBEAT,
        Kind::Trigger => Qos::TRIGGER,
        Kind::Frames => Qos::FRAMES,
        // as the supervisors and the controllers open them
        Kind::Status | Kind::Request | Kind::Command => Qos::MULTI,
    }
}

/// `$body` with the type alias `$t` standing for the message type of `$kind`.
macro_rules! by_kind {
    ($kind:expr, |$t:ident| $body:expr) => {
        match $kind {
            Kind::Blobs => {
                type $t = BlobList;
                $body
            }
            Kind::Heartbeat => {
                type $t = Heartbeat;
                $body
            }
            Kind::Trigger => {
                type $t = Trigger;
                $body
            }
            Kind::Status => {
                type $t = HostStatus;
                $body
            }
            Kind::Request => {
                type $t = HostRequest;
                $body
            }
            Kind::Command => {
                type $t = ControlCommand;
                $body
            }
            Kind::Pose => {
                type $t = PoseEstimate;
                $body
            }
            Kind::Actuation => {
                type $t = Actuation;
                $body
            }
            Kind::Plant => {
                type $t = PlantState;
                $body
            }
            Kind::Frames => {
                type $t = Frame;
                $body
            }
        }
    };
}

/// Arguments of `dualcam-bridge`.
#[derive(Debug, Clone, clap::Args)]
struct BridgeArgs {
    /// This host's name (the peer probes its clock under it).
    #[arg(long, value_parser = parse_host)]
    host: String,
    /// The other host's name.
    #[arg(long, value_parser = parse_host)]
    peer: String,
    /// The name both bridges of a set share on Zenoh (their keys are `dualcam/LINK/…`).
    #[arg(long, default_value = "dualcam", value_parser = parse_host)]
    link: String,
    /// This host's keys: the directory `dualcam keys host HOST` made (ca.pem, host.pem,
    /// host.key; copied to this host). Default: keys/HOST.
    #[arg(long)]
    keys: Option<std::path::PathBuf>,
    /// Plain TCP instead of mutual TLS: no authentication, no encryption, no access
    /// control; anyone who reaches the endpoint reads every topic and puts commands. A
    /// closed bench only.
    #[arg(long, conflicts_with = "keys")]
    insecure: bool,
    /// Zenoh endpoints to listen on (e.g. quic/10.213.0.1:7447; tcp/… with --insecure).
    #[arg(long)]
    listen: Vec<String>,
    /// Zenoh endpoints to connect to (retried until the peer is there).
    #[arg(long)]
    connect: Vec<String>,
    /// A topic of this host sent to the peer, KIND:TOPIC (kinds: blobs, heartbeat, trigger,
    /// status, request, command, pose, actuation, plant, frames).
    #[arg(long = "send", value_parser = parse_route)]
    send: Vec<Route>,
    /// A topic of the peer published here, KIND:TOPIC.
    #[arg(long = "receive", value_parser = parse_route)]
    receive: Vec<Route>,
    /// Clock probes per second.
    #[arg(long, default_value_t = 10.0, value_parser = parse_rate)]
    probe_hz: f64,
    /// Silence after which a received topic's link is down, ms.
    #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(10..=60_000))]
    link_down_ms: u64,
    /// A received message older than this (from the peer's send, in our clock) is dropped as
    /// stale: after a cut, the link's backlog is of no use to a latest-wins topic, ms.
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u64).range(1..=60_000))]
    max_age_ms: u64,
    /// Frames: send every N-th (3: 10 Hz of a 30 Hz camera).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=1000))]
    frame_every: u64,
    /// Frames: the zstd level of their pixels (1 fastest … 19).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(i32).range(1..=19))]
    frame_level: i32,
    /// Both hosts read one CLOCK_MONOTONIC (network namespaces or containers of one
    /// machine): stamps pass unconverted. The probes still run and report their estimate.
    #[arg(long)]
    same_clock: bool,
    /// Tests only: this host's clock as the peer sees it runs this many ns ahead (its probe
    /// answers and the stamps it sends).
    #[arg(long, default_value_t = 0, hide = true, allow_hyphen_values = true)]
    clock_offset_ns: i64,
}

/// A host's name: the rule its certificate's name follows ([`dualcam_keys::check_name`]).
fn parse_host(s: &str) -> Result<String, String> {
    dualcam_keys::check_name(s)
        .map(|()| s.into())
        .map_err(|e| e.to_string())
}

fn parse_rate(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if (0.1..=1000.0).contains(&v) => Ok(v),
        _ => Err(format!("`{s}`: expected probes per second, 0.1 to 1000")),
    }
}

use security::{clock_key, topic_key as key};

/// How the link is secured: `--insecure`, or the keys of `--keys` (default keys/HOST),
/// checked.
fn transport(a: &BridgeArgs) -> anyhow::Result<Transport> {
    if a.insecure {
        return Ok(Transport::Insecure);
    }
    let dir = a
        .keys
        .clone()
        .unwrap_or_else(|| std::path::Path::new("keys").join(&a.host));
    let keys = dualcam_keys::load(&dir, &a.host).map_err(|e| {
        anyhow!("{e}\n(the link is mutual TLS by default; --insecure runs it as plain TCP, open to anyone on the network)")
    })?;
    Ok(Transport::Quic(keys))
}

/// The checks across the arguments, the keys loaded and checked among them: the link's
/// transport, or why the bridge cannot start.
fn checked(a: &BridgeArgs) -> anyhow::Result<Transport> {
    if a.host == a.peer {
        anyhow::bail!(
            "--host and --peer are both `{}`: name the two hosts apart",
            a.host
        );
    }
    if a.listen.is_empty() && a.connect.is_empty() {
        anyhow::bail!("give --listen or --connect (a Zenoh endpoint such as quic/10.213.0.1:7447)");
    }
    if a.send.is_empty() && a.receive.is_empty() {
        anyhow::bail!("nothing to carry: give --send KIND:TOPIC or --receive KIND:TOPIC");
    }
    let t = transport(a)?;
    security::check_endpoints(&t, a.listen.iter().chain(&a.connect))?;
    Ok(t)
}

fn split_of(a: &BridgeArgs) -> Split {
    Split {
        link: a.link.clone(),
        host: a.host.clone(),
        peer: a.peer.clone(),
        send: a.send.iter().map(|r| r.topic.clone()).collect(),
        receive: a.receive.iter().map(|r| r.topic.clone()).collect(),
    }
}

/// The inputs: the `--send` topics, by their index among them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct BridgeInput(usize);

/// The subscriber of one `--send` topic, whatever its kind.
trait Outbound {
    fn input(&self) -> &dyn Input;
    /// Puts every waiting value on Zenoh as `--send` topic `index`; returns how many.
    fn forward(&self, index: usize, bridge: &mut Bridge) -> u64;
}

/// Puts every waiting value of `sub` on Zenoh as `--send` topic `index`; returns how many.
fn forward_carried<T: Carried + ZeroCopySend>(
    sub: &EventSubscriber<T>,
    index: usize,
    bridge: &mut Bridge,
) -> u64 {
    let (mut got, mut echoes) = (Vec::new(), 0);
    let me = std::process::id();
    // what this bridge delivered into the world is the peer's: never sent back (a topic
    // carried both ways would otherwise bounce between the bridges for ever)
    sub.drain_from(|origin, v| {
        if origin.pid == Some(me) {
            echoes += 1;
        } else {
            got.push(*v);
        }
    });
    bridge.publishers[index].1.echoes += echoes;
    for v in &got {
        bridge.put(index, *v);
    }
    got.len() as u64
}

/// The ports of the kinds that are [`Carried`] values (a frame is carried its own way).
macro_rules! carried_ports {
    ($($t:ty),* $(,)?) => {$(
        impl Outbound for EventSubscriber<$t> {
            fn input(&self) -> &dyn Input {
                self
            }
            fn forward(&self, index: usize, bridge: &mut Bridge) -> u64 {
                forward_carried(self, index, bridge)
            }
        }

        impl Inbound for EventPublisher<$t, ipc_threadsafe::Service> {
            fn deliver(
                &self,
                bytes: &[u8],
                at: u64,
                estimate: Option<Estimate>,
                max_age: u64,
                t: &mut Rx,
            ) -> Result<(), Refused> {
                deliver_carried(self, bytes, at, estimate, max_age, t)
            }
        }
    )*};
}

carried_ports!(
    BlobList,
    Heartbeat,
    Trigger,
    HostStatus,
    HostRequest,
    ControlCommand,
    PoseEstimate,
    Actuation,
    PlantState,
);

impl Outbound for EventSubscriber<Frame> {
    fn input(&self) -> &dyn Input {
        self
    }
    fn forward(&self, index: usize, bridge: &mut Bridge) -> u64 {
        let me = std::process::id();
        let mut n = 0;
        // a frame is read where it lies in shared memory, never copied out whole
        self.drain_from(|origin, f| {
            if origin.pid == Some(me) {
                bridge.publishers[index].1.echoes += 1;
            } else {
                bridge.put_frame(index, f);
                n += 1;
            }
        });
        n
    }
}

/// The ports: a subscriber per `--send` topic, in their order. The `--receive` topics are
/// published by the receiver thread on its own node; they are declared here so `--ports` and
/// `up --dry-run` see them.
struct BridgePorts {
    send: Vec<Box<dyn Outbound>>,
}

impl Ports for BridgePorts {
    type Args = BridgeArgs;
    type Input = BridgeInput;
    fn declare(a: &BridgeArgs) -> Vec<PortDecl> {
        let decl = |r: &Route, dir| {
            by_kind!(r.kind, |T| PortDecl::new::<T>(
                "carried",
                dir,
                r.topic.clone(),
                qos_of(r.kind)
            ))
        };
        a.send
            .iter()
            .map(|r| decl(r, Direction::Subscribe))
            .chain(a.receive.iter().map(|r| decl(r, Direction::Publish)))
            .collect()
    }
    fn open(a: &BridgeArgs, actor: &Actor) -> Result<Self, RuntimeError> {
        let send = a
            .send
            .iter()
            .map(|r| {
                Ok(by_kind!(r.kind, |T| Box::new(actor.subscriber::<T>(
                    &r.topic,
                    qos_of(r.kind),
                    None
                )?)
                    as Box<dyn Outbound>))
            })
            .collect::<Result<_, RuntimeError>>()?;
        Ok(BridgePorts { send })
    }
    fn inputs(&self) -> Vec<(&dyn Input, BridgeInput)> {
        self.send
            .iter()
            .enumerate()
            .map(|(i, p)| (p.input(), BridgeInput(i)))
            .collect()
    }
}

/// What the threads share.
struct Shared {
    stop: AtomicBool,
    clock: Mutex<ClockSync>,
    probes: AtomicU64,
    probes_unanswered: AtomicU64,
}

/// Per received topic.
#[derive(Debug, Clone, Serialize)]
struct Received {
    topic: String,
    #[serde(flatten)]
    counts: LinkCounts,
    /// Refused bytes (not a message of this kind).
    malformed: u64,
    /// Not published: this host's world refused the sample (the error is logged once).
    publish_failed: u64,
    /// Held back: no clock estimate yet to convert their stamps.
    no_clock: u64,
    /// Dropped as older than `--max-age-ms` when they arrived.
    stale: u64,
    /// One-way latency from the peer's send to our receipt, µs (in our clock).
    latency_us: dualcam_runtime::latency::Percentiles,
    /// From the peer's send to the sample published here, µs (in our clock): the bridge's
    /// whole hop, its decoding, accounting, conversion and publishing included.
    through_us: dualcam_runtime::latency::Percentiles,
}

/// Per sent topic.
#[derive(Debug, Clone, Serialize)]
struct Sent {
    topic: String,
    sent: u64,
    failed: u64,
    /// The peer's messages this bridge had delivered into its world, not sent back.
    echoes: u64,
    /// Bytes put on Zenoh (headers included).
    bytes: u64,
    /// Frames: taken from this host's world.
    offered: u64,
    /// Frames: left out by `--frame-every`.
    decimated: u64,
    /// Frames: not sent, nobody on the peer subscribed.
    unasked: u64,
}

/// The clock's part of the summary.
#[derive(Debug, Clone, Serialize)]
struct ClockReport {
    /// θ = the peer's clock minus ours, ns.
    offset_ns: Option<f64>,
    uncertainty_ns: Option<f64>,
    drift_ppm: Option<f64>,
    best_rtt_us: Option<f64>,
    probes: u64,
    unanswered: u64,
    rejected: u64,
}

/// The link's security in the summary.
#[derive(Debug, Clone, Serialize)]
struct SecurityReport {
    transport: &'static str,
    /// The certificate name the peer must present.
    peer_expected: String,
    /// The names the peers that opened links presented (empty on --insecure).
    peer_identities: Vec<String>,
    /// Days before this host's certificate expires.
    cert_days_left: Option<f64>,
    /// Links opened (TLS: handshakes completed).
    links_opened: u64,
    /// Of those, links of another name: the access control grants them nothing.
    wrong_identity: u64,
    /// Handshakes refused by this listener, by cause.
    refused_connections: std::collections::BTreeMap<&'static str, u64>,
    /// The last refusal of each cause, as Zenoh told it.
    refused_last: std::collections::BTreeMap<&'static str, String>,
    /// Messages the access control dropped: `rx:put` the peer's samples on keys it may not
    /// publish, `rx:declare` its subscriptions to keys it may not read, `rx:query` its
    /// queries, `tx:…` ours it may not have.
    acl_dropped: std::collections::BTreeMap<String, u64>,
    /// Samples refused after the transport, by cause, over all received topics.
    refused_samples: std::collections::BTreeMap<&'static str, u64>,
}

#[derive(Debug, Serialize)]
struct Summary {
    host: String,
    peer: String,
    security: SecurityReport,
    sent: Vec<Sent>,
    received: Vec<Received>,
    clock: ClockReport,
}

/// What the link events tell of the peers.
#[derive(Debug, Default)]
struct Peers {
    identities: std::collections::BTreeSet<String>,
    links_opened: u64,
    wrong_identity: u64,
}

struct Bridge {
    a: BridgeArgs,
    transport: Transport,
    peers: Arc<Mutex<Peers>>,
    /// Kept alive while the bridge runs (dropping undeclares).
    _link_events: Option<zenoh::session::LinkEventsListener<()>>,
    session: Option<zenoh::Session>,
    publishers: Vec<(zenoh::pubsub::Publisher<'static>, Sent, u64)>,
    /// Kept alive while the bridge runs (dropping undeclares).
    _queryable: Option<zenoh::query::Queryable<()>>,
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<()>>,
    /// The `--receive` topics, in their order; Zenoh's callbacks deliver into them.
    inlets: Vec<Arc<Inlet>>,
    /// Their Zenoh subscribers (dropped first at the end: no callback runs after).
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    /// The thread-safe node the inlets publish through (dropped after them).
    _node: Option<Node<ipc_threadsafe::Service>>,
    session_id: u64,
}

/// A `--receive` topic: its publisher into this host's world and its accounting.
struct Inlet {
    topic: String,
    out: Box<dyn Inbound + Send + Sync>,
    rx: Mutex<Rx>,
}

impl Inlet {
    /// One message from Zenoh, `at` its arrival (our clock).
    fn take(&self, bytes: &[u8], at: u64, shared: &Shared, max_age: u64, same_clock: bool) {
        let estimate: Option<Estimate> = if same_clock {
            Some(Estimate::same_clock(at))
        } else {
            shared.clock.lock().ok().and_then(|c| c.estimate())
        };
        let Ok(mut r) = self.rx.lock() else { return };
        match self.out.deliver(bytes, at, estimate, max_age, &mut r) {
            Ok(()) => {}
            Err(Refused::Wire(e)) => {
                r.malformed += 1;
                if r.malformed == 1 {
                    tracing::warn!(topic = %self.topic, "refused bytes from the peer: {e}");
                }
            }
            Err(Refused::Publish(e)) => {
                r.publish_failed += 1;
                if r.publish_failed == 1 {
                    tracing::warn!(topic = %self.topic, "cannot publish into this host's world: {e}");
                }
            }
        }
    }
}

impl Bridge {
    fn offset(&self) -> i64 {
        self.a.clock_offset_ns
    }

    fn put<T: Carried>(&mut self, index: usize, mut value: T) {
        let off = self.offset();
        if off != 0 {
            value.map_stamps(&|s| shift(s, off));
        }
        let h = self.next_header(index, T::KIND);
        self.send_bytes(index, wire::encode(&h, &value));
    }

    /// Puts `frame` on Zenoh as `--send` topic `index`: every `--frame-every`-th, and only
    /// while the peer subscribes to it (frames cross when asked for, never by default).
    fn put_frame(&mut self, index: usize, frame: &Frame) {
        let (publisher, stats, _) = &mut self.publishers[index];
        stats.offered += 1;
        if (stats.offered - 1) % self.a.frame_every != 0 {
            stats.decimated += 1;
            return;
        }
        let asked = publisher
            .matching_status()
            .wait()
            .is_ok_and(|m| m.matching());
        if !asked {
            stats.unasked += 1;
            return;
        }
        let off = self.offset();
        let mut trace = frame.trace;
        wire::map_trace(&mut trace, &|s| shift(s, off));
        let h = self.next_header(index, Kind::Frames);
        let bytes = wire::encode_frame(&h, frame, trace, self.a.frame_level);
        self.send_bytes(index, bytes);
    }

    /// The header of `--send` topic `index`'s next message.
    fn next_header(&mut self, index: usize, kind: Kind) -> Header {
        let off = self.offset();
        let seq = &mut self.publishers[index].2;
        let h = Header {
            kind,
            session: self.session_id,
            seq: *seq,
            sent_ns: shift(now_ns(), off),
        };
        *seq += 1;
        h
    }

    fn send_bytes(&mut self, index: usize, bytes: Result<Vec<u8>, wire::WireError>) {
        let (publisher, stats, _) = &mut self.publishers[index];
        let sent = bytes.map_err(|e| e.to_string()).and_then(|bytes| {
            let n = bytes.len() as u64;
            publisher
                .put(bytes)
                .wait()
                .map(|()| n)
                .map_err(|e| e.to_string())
        });
        match sent {
            Ok(n) => {
                stats.sent += 1;
                stats.bytes += n;
            }
            Err(_) => stats.failed += 1,
        }
    }
}

/// `s` moved by `off` ns; 0 (unset) stays 0.
fn shift(s: u64, off: i64) -> u64 {
    if s == 0 {
        0
    } else {
        s.saturating_add_signed(off).max(1)
    }
}

impl Service for Bridge {
    const BINARY: &'static str = "dualcam-bridge";
    const ABOUT: &'static str =
        "carries chosen topics between two hosts over Zenoh, with the clock offset between them";
    type Ports = BridgePorts;
    type Summary = Summary;

    fn spec(a: &BridgeArgs) -> ActorSpec {
        ActorSpec::new("bridge", &format!("bridge@{}", a.host))
    }

    fn init_logging() {
        use tracing_subscriber::Layer;
        // the QUIC listener's refusals are known only from its warnings
        let refusals = security::RefusalLayer.with_filter(
            tracing_subscriber::filter::Targets::new()
                .with_targets(security::LISTENER_LOG_TARGETS.map(|t| (t, tracing::Level::WARN))),
        );
        dualcam_runtime::init_logging_with(refusals);
    }

    fn check(a: &BridgeArgs) -> anyhow::Result<()> {
        checked(a).map(|_| ())
    }

    fn start(a: &BridgeArgs) -> anyhow::Result<Self> {
        let transport = checked(a)?;
        match &transport {
            Transport::Insecure => tracing::warn!(
                "INSECURE link (--insecure): plain TCP, no authentication, no encryption; anyone who reaches {:?} reads every topic and puts commands",
                a.listen.iter().chain(&a.connect).collect::<Vec<_>>()
            ),
            Transport::Quic(k) => {
                tracing::info!(peer = %a.peer, "mutual TLS with {}, certificate valid {:.0} more days", k.cert.display(), k.days_left());
                if k.days_left() < 30.0 {
                    tracing::warn!(
                        "this host's certificate expires in {:.0} days: make a new one with `dualcam keys host {}`",
                        k.days_left(),
                        a.host
                    );
                }
            }
        }
        let session_id = now_ns() ^ (u64::from(std::process::id()) << 40);
        Ok(Self {
            a: a.clone(),
            transport,
            peers: Arc::default(),
            _link_events: None,
            session: None,
            publishers: Vec::new(),
            _queryable: None,
            shared: Arc::new(Shared {
                stop: AtomicBool::new(false),
                clock: Mutex::new(ClockSync::new(SyncConfig::default())),
                probes: AtomicU64::new(0),
                probes_unanswered: AtomicU64::new(0),
            }),
            threads: Vec::new(),
            inlets: Vec::new(),
            subscribers: Vec::new(),
            _node: None,
            session_id,
        })
    }

    fn opened(&mut self, _: &BridgePorts, actor: &Actor) -> anyhow::Result<()> {
        let link = self.a.link.clone();
        let mut config = zenoh_config(&self.a.listen, &self.a.connect)?;
        security::configure(&mut config, &self.transport, &split_of(&self.a))?;
        let session = zenoh::open(config)
            .wait()
            .map_err(|e| anyhow!("opening the Zenoh session: {e}"))?;
        // who opens links: the peer's certificate name on each (a name of this deployment's
        // CA that is not the peer's is let through the handshake, granted nothing, counted)
        let (peers, peer, secured) = (
            self.peers.clone(),
            self.a.peer.clone(),
            matches!(self.transport, Transport::Quic(_)),
        );
        self._link_events = Some(
            session
                .info()
                .link_events_listener()
                .history(true)
                .callback(move |ev| {
                    if ev.kind() != zenoh::sample::SampleKind::Put {
                        return;
                    }
                    let id = ev.link().auth_identifier().map(str::to_string);
                    let Ok(mut p) = peers.lock() else { return };
                    p.links_opened += 1;
                    if let Some(id) = &id {
                        p.identities.insert(id.clone());
                    }
                    if secured && id.as_deref() != Some(peer.as_str()) {
                        p.wrong_identity += 1;
                        tracing::warn!(
                            "a link from {} presented `{}`, not the peer `{peer}`: the access control grants it nothing",
                            ev.link().dst(),
                            id.as_deref().unwrap_or("no name")
                        );
                    }
                })
                .wait()
                .map_err(|e| anyhow!("listening to the session's links: {e}"))?,
        );
        // --send topics: a publisher each, in their order (that of the ports)
        for r in &self.a.send {
            let p = session
                .declare_publisher(key(&link, &r.topic))
                .congestion_control(zenoh::qos::CongestionControl::Drop)
                .express(true)
                .wait()
                .map_err(|e| anyhow!("declaring the Zenoh publisher of {}: {e}", r.topic))?;
            self.publishers.push((
                p,
                Sent {
                    topic: r.topic.clone(),
                    sent: 0,
                    failed: 0,
                    echoes: 0,
                    bytes: 0,
                    offered: 0,
                    decimated: 0,
                    unasked: 0,
                },
                0,
            ));
        }
        // our clock, for the peer's probes
        let off = self.offset();
        self._queryable = Some(
            session
                .declare_queryable(clock_key(&link, &self.a.host))
                .callback(move |q| {
                    let t2 = shift(now_ns(), off);
                    let t3 = shift(now_ns(), off);
                    let _ = q
                        .reply(q.key_expr().clone(), wire::encode_answer(t2, t3))
                        .wait();
                })
                .wait()
                .map_err(|e| anyhow!("declaring the clock queryable: {e}"))?,
        );
        // the prober
        let (s, shared, peer_key, hz) = (
            session.clone(),
            self.shared.clone(),
            clock_key(&link, &self.a.peer),
            self.a.probe_hz,
        );
        self.threads.push(
            std::thread::Builder::new()
                .name("bridge-probe".into())
                .spawn(move || probe_loop(&s, &shared, &peer_key, hz))?,
        );
        // the received topics: published from Zenoh's callbacks through a thread-safe node
        if !self.a.receive.is_empty() {
            let ipc = actor.ipc();
            let node = NodeBuilder::new()
                .config(&ipc.config()?)
                .create::<ipc_threadsafe::Service>()
                .map_err(|e| anyhow!("creating the bridge's receiving node: {e:?}"))?;
            let cfg = LinkConfig {
                down_after_ns: self.a.link_down_ms * 1_000_000,
            };
            for r in &self.a.receive {
                let out: Box<dyn Inbound + Send + Sync> =
                    by_kind!(r.kind, |T| Box::new(dualcam_runtime::open_publisher_on::<
                        T,
                        _,
                    >(
                        &node,
                        &ipc.deployment,
                        &r.topic,
                        qos_of(r.kind)
                    )?));
                self.inlets.push(Arc::new(Inlet {
                    topic: r.topic.clone(),
                    out,
                    rx: Mutex::new(Rx {
                        link: Link::new(cfg),
                        malformed: 0,
                        publish_failed: 0,
                        no_clock: 0,
                        stale: 0,
                        latency: Histogram::new_with_bounds(1, 60_000_000_000, 3)?,
                        through: Histogram::new_with_bounds(1, 60_000_000_000, 3)?,
                    }),
                }));
            }
            let (max_age, same_clock) = (self.a.max_age_ms * 1_000_000, self.a.same_clock);
            for (r, inlet) in self.a.receive.iter().zip(&self.inlets) {
                let (inlet, shared) = (inlet.clone(), self.shared.clone());
                self.subscribers.push(
                    session
                        .declare_subscriber(key(&link, &r.topic))
                        // a topic carried both ways is also put by this session: what it
                        // puts is the peer's to take, never its own (nor a second sender's
                        // session beside the peer's, which the link would refuse as a replay)
                        .allowed_origin(zenoh::sample::Locality::Remote)
                        .callback(move |sample| {
                            let at = now_ns();
                            inlet.take(
                                &sample.payload().to_bytes(),
                                at,
                                &shared,
                                max_age,
                                same_clock,
                            );
                        })
                        .wait()
                        .map_err(|e| {
                            anyhow!("declaring the Zenoh subscriber of {}: {e}", r.topic)
                        })?,
                );
            }
            self._node = Some(node);
        }
        self.session = Some(session);
        Ok(())
    }

    fn tick(&self) -> Option<Duration> {
        Some(Duration::from_millis(100))
    }

    fn handle(
        &mut self,
        event: Event<BridgeInput>,
        ports: &BridgePorts,
        ctx: &mut LoopCtx,
    ) -> anyhow::Result<Flow> {
        if let Event::Input(BridgeInput(i)) = event {
            ctx.produced += ports.send[i].forward(i, self);
        }
        if let Event::Tick = event {
            let now = now_ns();
            for inlet in &self.inlets {
                let down = inlet.rx.lock().ok().and_then(|mut r| r.link.poll(now));
                if down.is_some() {
                    tracing::warn!(topic = %inlet.topic, "the link is down: nothing for {} ms", self.a.link_down_ms);
                }
            }
        }
        Ok(Flow::Continue)
    }

    fn finish(mut self, _: Exit, _: &BridgePorts, _: &LoopCtx) -> anyhow::Result<Summary> {
        self.shared.stop.store(true, Ordering::SeqCst);
        // no callback runs once the subscribers are undeclared
        for sub in self.subscribers.drain(..) {
            let _ = sub.undeclare().wait();
        }
        let received = self
            .inlets
            .iter()
            .map(|inlet| {
                let r = inlet
                    .rx
                    .lock()
                    .map_err(|_| anyhow!("a delivery panicked"))?;
                Ok(Received {
                    topic: inlet.topic.clone(),
                    counts: r.link.counts(),
                    malformed: r.malformed,
                    publish_failed: r.publish_failed,
                    no_clock: r.no_clock,
                    stale: r.stale,
                    latency_us: dualcam_runtime::latency::Percentiles::of(&r.latency),
                    through_us: dualcam_runtime::latency::Percentiles::of(&r.through),
                })
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        let clock = self
            .shared
            .clock
            .lock()
            .map_err(|_| anyhow!("clock lock"))?;
        let e = clock.estimate();
        let security = self.security_report(&received);
        let summary = Summary {
            host: self.a.host.clone(),
            peer: self.a.peer.clone(),
            security,
            sent: self.publishers.iter().map(|p| p.1.clone()).collect(),
            received,
            clock: ClockReport {
                offset_ns: e.map(|e| e.offset_ns),
                uncertainty_ns: e.map(|e| e.uncertainty_ns),
                drift_ppm: e.map(|e| e.drift_ppm),
                best_rtt_us: e.map(|e| e.best_rtt_ns as f64 / 1e3),
                probes: self.shared.probes.load(Ordering::SeqCst),
                unanswered: self.shared.probes_unanswered.load(Ordering::SeqCst),
                rejected: clock.rejected(),
            },
        };
        drop(clock);
        if let Some(s) = self.session.take() {
            close_within(s, SESSION_CLOSE_WAIT);
        }
        Ok(summary)
    }
}

/// How long the end waits for the Zenoh session to close its links. Zenoh's own bound is
/// 10 s, longer than a stopping supervisor's grace: a link left half open (a refused
/// stranger's, a peer gone) must not cost the summary.
const SESSION_CLOSE_WAIT: Duration = Duration::from_secs(2);

/// Closes `session` on a thread of its own and waits up to `wait` for it; a close still
/// under way then is said and left to the process's exit.
fn close_within(session: zenoh::Session, wait: Duration) {
    let (done, closed) = std::sync::mpsc::channel();
    let spawned = std::thread::Builder::new()
        .name("zenoh-close".into())
        .spawn(move || {
            let _ = done.send(session.close().wait());
        });
    if let Err(e) = spawned {
        tracing::warn!("the Zenoh session is left to the exit (no thread to close it: {e})");
        return;
    }
    match closed.recv_timeout(wait) {
        Ok(Ok(())) => {}
        Ok(Err(e)) => tracing::warn!("closing the Zenoh session: {e}"),
        Err(_) => tracing::warn!(
            "the Zenoh session had not closed its links after {} ms; the bridge ends without \
             waiting longer",
            wait.as_millis()
        ),
    }
}

impl Bridge {
    /// The link's security: the transport, who connected, what was refused where.
    fn security_report(&self, received: &[Received]) -> SecurityReport {
        let refused = security::refused_handshakes();
        let (identities, links_opened, wrong_identity) = self.peers.lock().map_or_else(
            |_| (Vec::new(), 0, 0),
            |p| {
                (
                    p.identities.iter().cloned().collect(),
                    p.links_opened,
                    p.wrong_identity,
                )
            },
        );
        let acl_dropped = match (&self.transport, &self.session) {
            (Transport::Quic(_), Some(s)) => acl_dropped(s),
            _ => Default::default(),
        };
        let mut refused_samples = std::collections::BTreeMap::new();
        let mut add = |k: &'static str, n: u64| {
            if n > 0 {
                *refused_samples.entry(k).or_insert(0) += n;
            }
        };
        add(
            "key not granted (access control)",
            acl_dropped.get("rx:put").copied().unwrap_or(0),
        );
        for r in received {
            add("replayed session", r.counts.replayed);
            add("old sequence number", r.counts.duplicates + r.counts.late);
            add("stale", r.stale);
            add("malformed", r.malformed);
        }
        SecurityReport {
            transport: self.transport.label(),
            peer_expected: self.a.peer.clone(),
            peer_identities: identities,
            cert_days_left: match &self.transport {
                Transport::Quic(k) => Some((k.days_left() * 10.0).round() / 10.0),
                Transport::Insecure => None,
            },
            links_opened,
            wrong_identity,
            refused_connections: refused.by_cause,
            refused_last: refused.last,
            acl_dropped,
            refused_samples,
        }
    }
}

/// What the session's access control dropped, from its own metrics (closed transports
/// included: a refused stranger's is gone by the end).
fn acl_dropped(session: &zenoh::Session) -> std::collections::BTreeMap<String, u64> {
    let key = format!(
        "@/{}/peer/metrics?compression=false;disconnected=true;descriptors=false",
        session.zid()
    );
    match first_answer(session, &key, Duration::from_millis(500)) {
        Some(t) => security::acl_drops(&String::from_utf8_lossy(&t)),
        None => {
            tracing::warn!(
                "the session's metrics did not answer: the access control's drops are not counted"
            );
            Default::default()
        }
    }
}

/// The payload of the first answer to a query of `key` within `timeout`.
fn first_answer(session: &zenoh::Session, key: &str, timeout: Duration) -> Option<Vec<u8>> {
    session
        .get(key)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(timeout)
        .wait()
        .ok()
        .and_then(|replies| replies.recv().ok())
        .and_then(|reply| {
            reply
                .result()
                .ok()
                .map(|s| s.payload().to_bytes().into_owned())
        })
}

/// Probes the peer's clock `hz` times a second until told to stop.
fn probe_loop(session: &zenoh::Session, shared: &Shared, peer_key: &str, hz: f64) {
    let period = Duration::from_secs_f64(1.0 / hz);
    while !shared.stop.load(Ordering::SeqCst) {
        let t1 = now_ns();
        shared.probes.fetch_add(1, Ordering::Relaxed);
        let answer = first_answer(session, peer_key, Duration::from_millis(250));
        let t4 = now_ns();
        match answer.map(|b| wire::decode_answer(&b)) {
            Some(Ok((t2, t3))) => {
                if let Ok(mut c) = shared.clock.lock() {
                    let _ = c.add(Probe { t1, t2, t3, t4 });
                }
            }
            _ => {
                shared.probes_unanswered.fetch_add(1, Ordering::Relaxed);
            }
        }
        std::thread::sleep(period.saturating_sub(Duration::from_nanos(now_ns() - t1)));
    }
}

/// A received topic's accounting.
struct Rx {
    link: Link,
    malformed: u64,
    publish_failed: u64,
    no_clock: u64,
    stale: u64,
    latency: Histogram<u64>,
    through: Histogram<u64>,
}

/// The publisher of one `--receive` topic, whatever its kind.
trait Inbound {
    /// Decodes one message, applies the link's verdict, converts its stamps and publishes
    /// it unless it is older than `max_age` ns.
    fn deliver(
        &self,
        bytes: &[u8],
        at: u64,
        estimate: Option<Estimate>,
        max_age: u64,
        t: &mut Rx,
    ) -> Result<(), Refused>;
}

/// Why a received message was not published.
enum Refused {
    Wire(wire::WireError),
    Publish(RuntimeError),
}

/// The estimate to convert message `h`'s stamps with, when it is to be published: the
/// link's verdict is to deliver it, the clock is known, and it is not older than `max_age`
/// ns on arrival; each refusal is counted.
fn admit(
    h: &Header,
    at: u64,
    estimate: Option<Estimate>,
    max_age: u64,
    t: &mut Rx,
) -> Option<Estimate> {
    let (verdict, _) = t.link.receive(h.session, h.seq, at);
    if verdict != Verdict::Deliver {
        return None;
    }
    let Some(e) = estimate else {
        t.no_clock += 1;
        return None;
    };
    let age = at.saturating_sub(e.to_local(h.sent_ns));
    let _ = t.latency.record(age.max(1));
    if age > max_age {
        t.stale += 1;
        return None;
    }
    Some(e)
}

/// Decodes one message, applies the link's verdict, converts its stamps and publishes it
/// unless it is older than `max_age` ns.
fn deliver_carried<T: Carried + ZeroCopySend>(
    out: &EventPublisher<T, ipc_threadsafe::Service>,
    bytes: &[u8],
    at: u64,
    estimate: Option<Estimate>,
    max_age: u64,
    t: &mut Rx,
) -> Result<(), Refused> {
    let (h, mut value) = wire::decode::<T>(bytes).map_err(Refused::Wire)?;
    let Some(e) = admit(&h, at, estimate, max_age, t) else {
        return Ok(());
    };
    value.map_stamps(&|s| e.to_local(s));
    out.send_copy(value).map_err(Refused::Publish)?;
    let through = now_ns().saturating_sub(e.to_local(h.sent_ns));
    let _ = t.through.record(through.max(1));
    Ok(())
}

impl Inbound for EventPublisher<Frame, ipc_threadsafe::Service> {
    fn deliver(
        &self,
        bytes: &[u8],
        at: u64,
        estimate: Option<Estimate>,
        max_age: u64,
        t: &mut Rx,
    ) -> Result<(), Refused> {
        let (h, _) = wire::header(bytes).map_err(Refused::Wire)?;
        if h.kind != Kind::Frames {
            return Err(Refused::Wire(wire::WireError::WrongKind {
                got: h.kind.as_str(),
                want: Kind::Frames.as_str(),
            }));
        }
        let Some(e) = admit(&h, at, estimate, max_age, t) else {
            return Ok(());
        };
        // decompressed straight into the loaned sample
        let mut refused = None;
        // SAFETY: the sample is sent only when decode_frame succeeded, and it writes every
        // field then.
        let sent = unsafe {
            self.send_in_place_if(|m| match wire::decode_frame(bytes, m) {
                Ok(_) => {
                    // decode_frame initialised the whole frame (the block's SAFETY)
                    let f = m.assume_init_mut();
                    wire::map_trace(&mut f.trace, &|s| e.to_local(s));
                    true
                }
                Err(err) => {
                    refused = Some(err);
                    false
                }
            })
        }
        .map_err(Refused::Publish)?;
        if let Some(err) = refused {
            return Err(Refused::Wire(err));
        }
        if sent {
            let through = now_ns().saturating_sub(e.to_local(h.sent_ns));
            let _ = t.through.record(through.max(1));
        }
        Ok(())
    }
}

fn main() -> std::process::ExitCode {
    dualcam_runtime::service::main::<Bridge>()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn routes_parse_and_refuse_by_name() {
        assert_eq!(
            parse_route("blobs:blobs/onboard"),
            Ok(Route {
                kind: Kind::Blobs,
                topic: "blobs/onboard".into()
            })
        );
        for bad in [
            "blobs",
            "video:frames/ground",
            "nothing:x",
            "blobs:",
            "blobs:a/*",
            "heartbeat:/x",
        ] {
            assert!(
                parse_route(bad)
                    .unwrap_err()
                    .contains(bad.split(':').next().unwrap())
            );
        }
        assert!(parse_host("ground").is_ok());
        assert!(parse_host("gr ound").is_err());
    }

    #[test]
    fn a_shift_keeps_unset_stamps_unset() {
        assert_eq!(shift(0, 5), 0);
        assert_eq!(shift(10, -20), 1);
        assert_eq!(shift(10, 5), 15);
    }
}
