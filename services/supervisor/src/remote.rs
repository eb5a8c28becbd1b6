//! The other hosts of a split set, as one host's supervisor sees them: policy without I/O.
//!
//! Each host's supervisor publishes its table ([`HostStatus`]) a few times a second; the
//! bridges carry it to the other host, whose supervisor keeps the latest per host
//! ([`Remote::on_status`]). A host not heard from for `stale_after` is unreachable: its
//! services are listed with [`STATE_UNREACHABLE`] and the change is reported once, as when
//! it is heard again. `dualcam restart NAME` of another host's service becomes a
//! [`HostRequest`] to that host's supervisor ([`Remote::restart`]), which carries it out as
//! its own request ([`accepts`]). The manifest's other-host services are listed from the
//! start, so that `dualcam status` shows the whole set before the link is up.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use dualcam_ipc::{
    HostRequest, HostStatus, MAX_SERVICES, STATE_UNREACHABLE, ServiceStatus, SupervisorOp,
    fixed_name, name_str,
};

use crate::manifest::Service;

/// What the supervisor knows of one other host.
#[derive(Debug, Clone, Default)]
struct HostView {
    /// Its latest table and when it came.
    last: Option<(HostStatus, Instant)>,
    /// Whether it counts as reachable now (changes are reported).
    reachable: bool,
}

/// A host that became reachable or unreachable.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Change {
    pub host: String,
    pub reachable: bool,
}

/// The other hosts of this host's split set.
/// A restart for another host's service refused: that host's supervisor is not heard from,
/// and the request would be lost with the link.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "{service} runs on {host}, whose supervisor has not been heard from for {silent_ms} ms: is the link (its bridge) up?"
)]
pub struct Unreachable {
    pub service: String,
    pub host: String,
    pub silent_ms: u128,
}

#[derive(Debug, Clone)]
pub struct Remote {
    me: String,
    /// The other hosts' services, from the manifest: (name, host).
    expected: Vec<(String, String)>,
    hosts: BTreeMap<String, HostView>,
    stale_after: Duration,
    next_id: u64,
    seq: u64,
}

impl Remote {
    /// `me`'s view of `remote` (the manifest's services on other hosts); a host is
    /// unreachable after `stale_after` without its table.
    pub fn new(me: &str, remote: &[Service], stale_after: Duration) -> Self {
        let expected: Vec<(String, String)> = remote
            .iter()
            .filter_map(|s| Some((s.spec.name.clone(), s.spec.host.clone()?)))
            .collect();
        let hosts = expected
            .iter()
            .map(|(_, h)| (h.clone(), HostView::default()))
            .collect();
        Self {
            me: me.into(),
            expected,
            hosts,
            stale_after,
            next_id: 1,
            seq: 0,
        }
    }

    /// This host's name.
    pub fn me(&self) -> &str {
        &self.me
    }

    /// A table that came in: kept when it is another host's of this set and newer than the
    /// one held (a new supervisor pid starts again). Returns the host's becoming reachable.
    pub fn on_status(&mut self, st: &HostStatus, now: Instant) -> Option<Change> {
        let host = name_str(&st.host);
        if host == self.me {
            return None;
        }
        let view = self.hosts.get_mut(&host)?;
        if let Some((old, _)) = &view.last
            && old.pid == st.pid
            && st.seq <= old.seq
        {
            return None;
        }
        view.last = Some((*st, now));
        if view.reachable {
            return None;
        }
        view.reachable = true;
        Some(Change {
            host,
            reachable: true,
        })
    }

    /// The hosts that have gone unheard for `stale_after` since the last call.
    pub fn poll(&mut self, now: Instant) -> Vec<Change> {
        let mut out = Vec::new();
        for (host, v) in &mut self.hosts {
            let fresh = v
                .last
                .as_ref()
                .is_some_and(|(_, at)| now.saturating_duration_since(*at) < self.stale_after);
            if v.reachable && !fresh {
                v.reachable = false;
                out.push(Change {
                    host: host.clone(),
                    reachable: false,
                });
            }
        }
        out
    }

    /// The other hosts' services as status rows: from their latest table while the host is
    /// reachable; otherwise the manifest's names, unreachable (with what was last known).
    pub fn rows(&self) -> Vec<ServiceStatus> {
        let mut out = Vec::new();
        for (name, host) in &self.expected {
            let view = &self.hosts[host];
            let known = view.last.as_ref().and_then(|(st, _)| {
                st.services[..(st.count as usize).min(MAX_SERVICES)]
                    .iter()
                    .find(|s| name_str(&s.name) == *name)
                    .copied()
            });
            let mut row = known.unwrap_or(ServiceStatus {
                name: fixed_name(name),
                ..Default::default()
            });
            row.host = fixed_name(host);
            row.remote = 1;
            if !view.reachable {
                row.state = STATE_UNREACHABLE;
                row.loop_hz = 0.0;
            }
            out.push(row);
        }
        out
    }

    /// The host of another host's service `name`, if it is one.
    pub fn host_of(&self, name: &str) -> Option<&str> {
        self.expected
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, h)| h.as_str())
    }

    /// The request that asks `name`'s host to restart it (`None` when `name` is not another
    /// host's service); refused while that host is unreachable, since the request would be
    /// lost with the link.
    pub fn restart(&mut self, name: &str, now_ns: u64) -> Option<Result<HostRequest, Unreachable>> {
        let host = self.host_of(name)?.to_string();
        if !self.hosts[&host].reachable {
            return Some(Err(Unreachable {
                service: name.to_string(),
                host,
                silent_ms: self.stale_after.as_millis(),
            }));
        }
        let id = self.next_id;
        self.next_id += 1;
        Some(Ok(HostRequest {
            host: fixed_name(&host),
            from: fixed_name(&self.me),
            op: SupervisorOp::Restart as u8,
            name: fixed_name(name),
            id,
            stamp_ns: now_ns,
        }))
    }

    /// This host's own table, numbered.
    pub fn own_status(&mut self, pid: u32, rows: &[ServiceStatus], now_ns: u64) -> HostStatus {
        let mut st = HostStatus {
            host: fixed_name(&self.me),
            pid,
            seq: self.seq,
            stamp_ns: now_ns,
            ..Default::default()
        };
        self.seq += 1;
        for (slot, r) in st.services.iter_mut().zip(rows) {
            *slot = *r;
            slot.host = fixed_name(&self.me);
            slot.remote = 0;
        }
        st.count = rows.len().min(MAX_SERVICES) as u8;
        st
    }
}

/// The service `req` asks `me` to restart, if it is a request for `me` that this host
/// carries out (only `Restart` is).
pub fn accepts(me: &str, req: &HostRequest) -> Option<String> {
    (name_str(&req.host) == me && req.op == SupervisorOp::Restart as u8)
        .then(|| name_str(&req.name))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::manifest::ServiceSpec;
    use std::path::Path;

    fn service(name: &str, host: &str) -> Service {
        let mut spec = ServiceSpec::new(name, Path::new("/bin/true"), vec![], name);
        spec.host = Some(host.into());
        Service::new(spec, "/bin/true".into(), name.into(), 1000)
    }

    fn table(host: &str, pid: u32, seq: u64, rows: &[(&str, u8, u32)]) -> HostStatus {
        let mut st = HostStatus {
            host: fixed_name(host),
            pid,
            seq,
            count: rows.len() as u8,
            ..Default::default()
        };
        for (slot, (n, state, restarts)) in st.services.iter_mut().zip(rows) {
            slot.name = fixed_name(n);
            slot.state = *state;
            slot.restarts = *restarts;
            slot.loop_hz = 30.0;
        }
        st
    }

    #[test]
    fn another_hosts_services_are_listed_unreachable_until_heard_then_as_told() {
        let t0 = Instant::now();
        let mut r = Remote::new(
            "ground",
            &[
                service("camera-onboard", "vehicle"),
                service("tracker-onboard", "vehicle"),
            ],
            Duration::from_secs(2),
        );
        let rows = r.rows();
        assert_eq!(rows.len(), 2);
        assert!(rows.iter().all(|s| s.state == STATE_UNREACHABLE));
        assert_eq!(name_str(&rows[0].host), "vehicle");
        assert!(rows.iter().all(|s| s.remote == 1));
        // heard: reachable once, as told
        let st = table(
            "vehicle",
            7,
            0,
            &[("camera-onboard", 2, 1), ("tracker-onboard", 2, 0)],
        );
        assert_eq!(
            r.on_status(&st, t0),
            Some(Change {
                host: "vehicle".into(),
                reachable: true
            })
        );
        let newer = table("vehicle", 7, 1, &[("camera-onboard", 2, 0)]);
        assert_eq!(r.on_status(&newer, t0), None);
        let rows = r.rows();
        assert_eq!((rows[0].state, rows[0].restarts), (2, 0), "seq 1 is newer");
        // an older seq of the same supervisor is ignored; our own table and strangers too
        assert_eq!(r.on_status(&st, t0), None);
        assert_eq!(r.rows()[0].restarts, 0);
        assert_eq!(r.on_status(&table("ground", 1, 9, &[]), t0), None);
        assert_eq!(r.on_status(&table("moon", 1, 9, &[]), t0), None);
        // silent for 2 s: unreachable, once
        assert!(r.poll(t0 + Duration::from_millis(1900)).is_empty());
        let gone = r.poll(t0 + Duration::from_secs(2));
        assert_eq!(
            gone,
            [Change {
                host: "vehicle".into(),
                reachable: false
            }]
        );
        assert!(r.poll(t0 + Duration::from_secs(3)).is_empty());
        assert!(
            r.rows()
                .iter()
                .all(|s| s.state == STATE_UNREACHABLE && s.loop_hz == 0.0)
        );
        // a restarted supervisor (new pid) starts again from seq 0
        let back = table("vehicle", 8, 0, &[("camera-onboard", 1, 0)]);
        assert!(r.on_status(&back, t0 + Duration::from_secs(4)).is_some());
        assert_eq!(r.rows()[0].state, 1);
        assert_eq!(
            r.rows()[1].state,
            0,
            "not in its table: as the manifest names it"
        );
    }

    #[test]
    fn a_restart_of_another_hosts_service_is_a_request_to_its_supervisor() {
        let t0 = Instant::now();
        let mut r = Remote::new(
            "ground",
            &[service("camera-onboard", "vehicle")],
            Duration::from_secs(2),
        );
        assert!(r.restart("estimator", 5).is_none(), "ours, not remote");
        let e = r.restart("camera-onboard", 5).unwrap().unwrap_err();
        assert_eq!(
            (e.service.as_str(), e.host.as_str()),
            ("camera-onboard", "vehicle")
        );
        let m = e.to_string();
        assert!(m.contains("vehicle") && m.contains("link"), "{m}");
        r.on_status(&table("vehicle", 7, 0, &[]), t0);
        let req = r.restart("camera-onboard", 5).unwrap().unwrap();
        assert_eq!(
            (name_str(&req.host), name_str(&req.from), req.id),
            ("vehicle".to_string(), "ground".to_string(), 1)
        );
        assert_eq!(r.restart("camera-onboard", 6).unwrap().unwrap().id, 2);
        // the vehicle takes it; the ground and other ops do not
        assert_eq!(accepts("vehicle", &req).as_deref(), Some("camera-onboard"));
        assert_eq!(accepts("ground", &req), None);
        let stop = HostRequest {
            op: SupervisorOp::Stop as u8,
            ..req
        };
        assert_eq!(accepts("vehicle", &stop), None);
    }

    #[test]
    fn the_own_table_is_numbered_and_names_its_host() {
        let mut r = Remote::new("vehicle", &[], Duration::from_secs(2));
        let rows = vec![
            ServiceStatus {
                name: fixed_name("camera-onboard"),
                state: 2,
                ..Default::default()
            };
            30
        ];
        let a = r.own_status(3, &rows, 10);
        let b = r.own_status(3, &rows[..1], 20);
        assert_eq!((a.seq, b.seq, a.count, b.count), (0, 1, 24, 1));
        assert_eq!(name_str(&a.services[0].host), "vehicle");
        assert_eq!(name_str(&a.host), "vehicle");
    }
}
