//! `deploy/two-host/netns.sh`: two network namespaces joined by a veth pair, the two "hosts"
//! the two-host set runs on (issue 20). A TCP connection from the vehicle to the ground works,
//! nothing but the pair's subnet is routed, a cut stops it and a restore brings it back,
//! and `down` leaves nothing. Needs root; skips with a message where namespaces can't be made.

use std::process::{Command, Output, Stdio};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use dualcam_ipc::{BlobList, Trace};
use dualcam_runtime::child::ChildGuard;
use dualcam_runtime::{Qos, now_ns};
use iceoryx2::prelude::*;

use crate::util::{TestWorld, bin, python, repo, run_summary, wait_event, zenoh_shm};
use dualcam_supervisor::events::Event;

fn netns(args: &[&str]) -> Output {
    Command::new(repo().join("deploy/two-host/netns.sh"))
        .args(args)
        .output()
        .expect("running deploy/two-host/netns.sh")
}

/// The pair `<tag><pid>` made (run.sh makes it again, idempotently), removed when dropped;
/// `None`, with the reason printed, where namespaces can't be made (not root, no support).
fn namespaces(tag: char) -> Option<Pair> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        crate::util::skip("network namespaces need root");
        return None;
    }
    let prefix = format!("{tag}{}", std::process::id() % 100_000);
    let up = netns(&["up", "--prefix", &prefix]);
    if up.status.code() == Some(1) {
        crate::util::skip(String::from_utf8_lossy(&up.stderr).trim());
        return None;
    }
    let pair = Pair(prefix);
    assert!(
        up.status.success(),
        "{}",
        String::from_utf8_lossy(&up.stderr)
    );
    Some(pair)
}

/// Removes the pair whatever the test's end.
struct Pair(String);

impl Drop for Pair {
    fn drop(&mut self) {
        let _ = netns(&["down", "--prefix", &self.0]);
    }
}

/// Connects from the vehicle to a listener on the ground, once: true when a byte came back.
fn connects(prefix: &str) -> bool {
    let py = python();
    let py = py.to_str().unwrap();
    let server = Command::new(repo().join("deploy/two-host/netns.sh"))
        .args(["exec", "ground", "--prefix", prefix, "--", py, "-c"])
        .arg(
            "import socket\n\
             s = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)\n\
             s.bind(('10.213.0.1', 7447)); s.listen(1); s.settimeout(5)\n\
             try:\n    c, _ = s.accept(); c.sendall(b'k'); c.close()\n\
             except OSError:\n    pass\n",
        )
        .spawn()
        .unwrap();
    let client = Command::new(repo().join("deploy/two-host/netns.sh"))
        .args(["exec", "vehicle", "--prefix", prefix, "--", py, "-c"])
        .arg(
            "import socket, sys, time\n\
             for _ in range(10):\n\
             \x20   try:\n\
             \x20       c = socket.create_connection(('10.213.0.1', 7447), timeout=0.5)\n\
             \x20       sys.exit(0 if c.recv(1) == b'k' else 1)\n\
             \x20   except OSError:\n\
             \x20       time.sleep(0.1)\n\
             sys.exit(1)\n",
        )
        .output()
        .unwrap();
    let mut server = server;
    let _ = server.kill();
    let _ = server.wait();
    client.status.success()
}

#[test]
fn two_namespaces_join_cut_restore_and_go() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        crate::util::skip("network namespaces need root");
        return;
    }
    let prefix = format!("t{}", std::process::id() % 100_000);
    let up = netns(&["up", "--prefix", &prefix]);
    if up.status.code() == Some(1) {
        crate::util::skip(String::from_utf8_lossy(&up.stderr).trim());
        return;
    }
    let pair = Pair(prefix.clone());
    assert!(
        up.status.success(),
        "{}",
        String::from_utf8_lossy(&up.stderr)
    );
    // a second up checks and keeps the pair
    let again = netns(&["up", "--prefix", &prefix]);
    assert!(String::from_utf8_lossy(&again.stdout).contains("exist"));

    // only the pair's subnet is routed from the vehicle
    let routes = netns(&["exec", "vehicle", "--prefix", &prefix, "--", "ip", "route"]);
    let routes = String::from_utf8_lossy(&routes.stdout);
    assert_eq!(routes.lines().count(), 1, "{routes}");
    assert!(routes.starts_with("10.213.0.0/24"), "{routes}");

    assert!(connects(&prefix), "the vehicle reaches the ground");
    assert!(netns(&["cut", "--prefix", &prefix]).status.success());
    assert!(!connects(&prefix), "a cut link carries nothing");
    assert!(netns(&["restore", "--prefix", &prefix]).status.success());
    assert!(connects(&prefix), "the restored link carries again");

    // a bad prefix is refused by name
    let bad = netns(&["up", "--prefix", "Bad_Name"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("Bad_Name"));

    drop(pair);
    let status =
        String::from_utf8_lossy(&netns(&["status", "--prefix", &prefix]).stdout).to_string();
    assert_eq!(status.matches("absent").count(), 2, "{status}");
}

/// A bridge in one namespace with one world's iceoryx2 arguments; its log and summary go to
/// files of that world.
fn bridge(prefix: &str, side: &str, world: &crate::util::TestWorld, args: &[&str]) -> ChildGuard {
    let out = std::fs::File::create(world.dir.path().join("bridge.out")).unwrap();
    let log = std::fs::File::create(world.dir.path().join("bridge.log")).unwrap();
    ChildGuard::spawn(
        &format!("bridge@{side}"),
        Command::new(repo().join("deploy/two-host/netns.sh"))
            .args(["exec", side, "--prefix", prefix, "--"])
            .arg(bin("dualcam-bridge"))
            .args(world.ipc.to_args())
            .args(["--link", prefix])
            .args(args)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(log),
    )
    .unwrap()
}

/// A deployment CA in `dir/ca` made with `dualcam keys init`, and `hosts`' keys with
/// `dualcam keys host`; the function gives a host's key directory.
fn make_keys(dir: &std::path::Path, ca: &str, hosts: &[&str]) -> impl Fn(&str) -> String {
    let ca = dir.join(ca);
    let ok = |c: &mut Command| {
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    ok(Command::new(bin("dualcam")).args(["keys", "init"]).arg(&ca));
    for h in hosts {
        ok(Command::new(bin("dualcam"))
            .args(["keys", "host", h, "--dir"])
            .arg(&ca));
    }
    move |h: &str| ca.join(h).to_str().unwrap().to_string()
}

/// Stops a bridge as a supervisor would (SIGTERM) and asserts it ended by itself, with its
/// summary written, within a supervisor's grace.
fn end_bridge(b: &mut ChildGuard) {
    let name = b.name().to_string();
    let killed = b.stop(Duration::from_secs(10)).is_some_and(|(_, k)| k);
    assert!(
        !killed,
        "{name} had not ended 10 s after SIGTERM (SIGKILLed)"
    );
}

fn summary(world: &crate::util::TestWorld) -> serde_json::Value {
    let text = std::fs::read_to_string(world.dir.path().join("bridge.out")).unwrap_or_default();
    text.lines()
        .rev()
        .find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .unwrap_or_else(|| panic!("no summary; logs:\n{}", world.logs()))
}

#[test]
fn blob_lists_cross_the_link_with_their_stamps_in_the_ground_clock() {
    // timing: not beside the other heavy tests
    let _heavy = crate::util::heavy();
    let Some(pair) = namespaces('b') else {
        return;
    };
    let prefix = pair.0.clone();
    let vehicle = TestWorld::new("bveh");
    let ground = TestWorld::new("bgnd");
    let keys = tempfile::tempdir().unwrap();
    let k = make_keys(keys.path(), "ca", &["ground", "vehicle"]);
    let zenoh_before = zenoh_shm();
    // the vehicle's clock reads 2.5 s ahead of the ground's
    const OFFSET: i64 = 2_500_000_000;
    let mut vb = bridge(
        &prefix,
        "vehicle",
        &vehicle,
        &[
            "--host",
            "vehicle",
            "--peer",
            "ground",
            "--listen",
            "quic/10.213.0.2:7447",
            "--keys",
            &k("vehicle"),
            "--send",
            "blobs:blobs/onboard",
            "--clock-offset-ns",
            &OFFSET.to_string(),
        ],
    );
    let mut gb = bridge(
        &prefix,
        "ground",
        &ground,
        &[
            "--host",
            "ground",
            "--peer",
            "vehicle",
            "--connect",
            "quic/10.213.0.2:7447",
            "--keys",
            &k("ground"),
            "--receive",
            "blobs:blobs/onboard",
            "--link-down-ms",
            "300",
        ],
    );
    let vnode = NodeBuilder::new()
        .config(&vehicle.ipc.config().unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let publisher = dualcam_runtime::open_publisher::<BlobList>(
        &vnode,
        &vehicle.ipc.deployment,
        "blobs/onboard",
        Qos::STREAM,
    )
    .unwrap();
    let gnode = NodeBuilder::new()
        .config(&ground.ipc.config().unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let subscriber = dualcam_runtime::open_subscriber::<BlobList>(
        &gnode,
        &ground.ipc.deployment,
        "blobs/onboard",
        Qos::STREAM,
        None,
    )
    .unwrap();
    // seq → the publish stamp, in this (the ground's) clock
    let mut published = std::collections::BTreeMap::new();
    let mut got: Vec<BlobList> = Vec::new();
    let send = |seq: u64, published: &mut std::collections::BTreeMap<u64, u64>| {
        let mut b = BlobList {
            camera: 1,
            count: 1,
            ..Default::default()
        };
        b.trace = Trace::new(seq, now_ns());
        b.trace.publish_ns = now_ns();
        published.insert(seq, b.trace.publish_ns);
        publisher.send_copy(b).unwrap();
    };
    let period = Duration::from_millis(10);
    let mut seq = 0;
    let mut run_for = |secs: f64, seq: &mut u64, got: &mut Vec<BlobList>| {
        let until = Instant::now() + Duration::from_secs_f64(secs);
        while Instant::now() < until {
            send(*seq, &mut published);
            *seq += 1;
            std::thread::sleep(period);
            subscriber.drain(|b| {
                // nothing older than the bridge's --max-age-ms (200) reaches the world: not
                // the backlog of the cut
                let age = now_ns().saturating_sub(b.trace.publish_ns);
                assert!(
                    age < 300_000_000,
                    "seq {} arrived {age} ns after it was published",
                    b.trace.seq
                );
                got.push(*b)
            });
        }
    };
    // connect, the clock settles, then 2 s of traffic; a 2 s cut; 2 s after it
    run_for(3.0, &mut seq, &mut got);
    let before_cut = got.len();
    let last_before = seq;
    assert!(netns(&["cut", "--prefix", &prefix]).status.success());
    run_for(2.0, &mut seq, &mut got);
    let during_cut = got.len() - before_cut;
    assert!(netns(&["restore", "--prefix", &prefix]).status.success());
    let first_after = seq;
    run_for(3.0, &mut seq, &mut got);
    std::thread::sleep(Duration::from_millis(200));
    subscriber.drain(|b| got.push(*b));
    end_bridge(&mut vb);
    end_bridge(&mut gb);
    let logs = format!("{}{}", vehicle.logs(), ground.logs());
    let left: Vec<String> = zenoh_shm().difference(&zenoh_before).cloned().collect();
    assert!(left.is_empty(), "the bridges left {left:?} in /dev/shm");

    assert!(
        before_cut > 100,
        "{before_cut} delivered before the cut:\n{logs}"
    );
    assert!(
        during_cut <= 5,
        "{during_cut} delivered while the link was cut"
    );
    let after: Vec<_> = got.iter().filter(|b| b.trace.seq >= first_after).collect();
    assert!(
        after.len() > 100,
        "{} delivered after the link came back:\n{logs}",
        after.len()
    );
    // in order, no duplicates
    for w in got.windows(2) {
        assert!(
            w[0].trace.seq < w[1].trace.seq,
            "{} then {}",
            w[0].trace.seq,
            w[1].trace.seq
        );
    }
    // the stamps come back into the ground's clock, within the estimate's uncertainty
    let g = summary(&ground);
    let v = summary(&vehicle);
    // over mutual TLS (QUIC), each end named by its certificate
    for (s, peer) in [(&g, "vehicle"), (&v, "ground")] {
        let sec = &s["security"];
        assert!(
            sec["transport"].as_str().unwrap().starts_with("quic"),
            "{sec}"
        );
        assert_eq!(sec["peer_identities"], serde_json::json!([peer]), "{sec}");
        assert_eq!(sec["wrong_identity"], 0, "{sec}");
    }
    let offset = g["clock"]["offset_ns"].as_f64().unwrap();
    let uncertainty = g["clock"]["uncertainty_ns"].as_f64().unwrap();
    assert!(
        (offset - OFFSET as f64).abs() <= uncertainty.max(1.0) + 1.0,
        "{g}"
    );
    assert!(uncertainty < 1_000_000.0, "{g}");
    // each stamp was converted with the estimate of its time (younger, wider at first): all
    // within 5 ms of the 2.5 s offset (a probe delayed by a loaded machine moves an early
    // estimate by a few ms), the median within the final uncertainty
    let mut errors: Vec<f64> = got
        .iter()
        .map(|b| (b.trace.publish_ns as f64 - published[&b.trace.seq] as f64).abs())
        .collect();
    errors.sort_by(f64::total_cmp);
    let (median, worst) = (errors[errors.len() / 2], errors[errors.len() - 1]);
    assert!(worst < 5_000_000.0, "a stamp {worst} ns off: {g}");
    assert!(
        median <= uncertainty,
        "median error {median} ns, uncertainty {uncertainty}: {g}"
    );
    eprintln!("stamp error: median {median:.0} ns, worst {worst:.0} ns");
    // the counts add up: every number the vehicle sent is delivered, lost or late
    let sent = v["sent"][0]["sent"].as_u64().unwrap();
    let r = &g["received"][0];
    let n = |k: &str| r[k].as_u64().unwrap();
    let (delivered, lost, late) = (n("delivered"), n("lost"), n("late"));
    assert_eq!(n("duplicates"), 0, "{g}");
    assert!(n("downs") >= 1, "the cut was seen: {g}");
    // before the ground listened, the vehicle's first messages went nowhere: counted apart
    let accounted = delivered + lost + late + n("before_first");
    assert!(
        accounted <= sent && accounted + 2 >= sent,
        "sent {sent}, accounted {accounted}: {g}\n{v}"
    );
    // what reached the ground's world is what the bridge delivered less the held and the
    // stale (the test's own subscriber, 4 deep, may drop some of a burst)
    let published_here = delivered - n("no_clock") - n("stale");
    assert!(
        got.len() as u64 <= published_here,
        "{} > {published_here}: {g}",
        got.len()
    );
    assert!(published_here >= sent / 2, "{g}");
    assert!(last_before > 0);
    eprintln!("ground: {g}\nvehicle: {v}");
}

/// The last JSON line of a service's log in a run directory: its summary.
fn service_summary(run: &std::path::Path, service: &str) -> serde_json::Value {
    let path = run.join("logs").join(format!("{service}.log"));
    let text = std::fs::read_to_string(&path).unwrap_or_default();
    text.lines()
        .rev()
        .find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .unwrap_or_else(|| panic!("no summary in {}:\n{text}", path.display()))
}

/// A bridge's accounting of received topic `topic`.
fn received<'a>(bridge: &'a serde_json::Value, topic: &str) -> &'a serde_json::Value {
    bridge["received"]
        .as_array()
        .and_then(|r| r.iter().find(|t| t["topic"] == topic))
        .unwrap_or_else(|| panic!("no received {topic} in {bridge}"))
}

/// Every number the sender sent is delivered, lost, late or was sent before the receiver
/// listened (a stop can take the last one or two in flight).
fn assert_accounted(sent: u64, r: &serde_json::Value, what: &str) {
    let n = |k: &str| r[k].as_u64().unwrap();
    let accounted = n("delivered") + n("lost") + n("late") + n("before_first");
    assert!(
        accounted <= sent && accounted + 3 >= sent,
        "{what}: sent {sent}, accounted {accounted}: {r}"
    );
    assert_eq!(
        n("duplicates") + n("malformed") + n("publish_failed"),
        0,
        "{what}: {r}"
    );
}

#[test]
fn the_split_set_flies_the_hover_through_a_cut_link() {
    let _heavy = crate::util::heavy();
    let Some(pair) = namespaces('h') else {
        return;
    };
    let prefix = pair.0.clone();
    let runs = tempfile::tempdir().unwrap();
    let zenoh_before = zenoh_shm();
    // 24 s of the hover; the link is cut 8 s after the ground's set is up, for 2 s
    let out_path = runs.path().join("run.out");
    let mut script = ChildGuard::spawn(
        "run.sh",
        Command::new(repo().join("deploy/two-host/run.sh"))
            .args(["--duration", "24", "--cut-at", "8", "--cut-for", "2"])
            .args(["--prefix", &prefix, "--runs"])
            .arg(runs.path())
            .env("DUALCAM", bin("dualcam"))
            .current_dir(repo())
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&out_path).unwrap())
            .stderr(Stdio::null()),
    )
    .unwrap();
    let run = |host: &str| {
        std::fs::read_to_string(runs.path().join(host).join("latest"))
            .ok()
            .map(std::path::PathBuf::from)
    };
    crate::util::wait_until(Duration::from_secs(60), "the ground's run", || {
        run("ground").is_some_and(|d| d.join("events.log").is_file())
    });
    let g = run("ground").unwrap();
    wait_event(&g, Duration::from_secs(60), "the ground set ready", |e| {
        matches!(e, Event::SetReady { .. })
    });
    // the ground's status lists both hosts' services, the vehicle's through its supervisor
    let status = |dir: &std::path::Path| {
        crate::util::dualcam_stdout(&["status", "--run", dir.to_str().unwrap()])
    };
    let mut seen = String::new();
    crate::util::wait_until(
        Duration::from_secs(20),
        "the vehicle's services up in the ground's status",
        || {
            seen = status(&g);
            ["camera-onboard", "tracker-onboard", "bridge-vehicle"]
                .iter()
                .all(|n| {
                    seen.lines()
                        .any(|l| l.starts_with("vehicle ") && l.contains(n) && l.contains(" up "))
                })
        },
    );
    assert!(seen.contains("on ground, 3 on other hosts"), "{seen}");
    assert_eq!(
        seen.lines().filter(|l| l.starts_with("ground ")).count(),
        7,
        "{seen}"
    );
    // the vehicle sees the ground's
    let v = run("vehicle").unwrap();
    crate::util::wait_until(
        Duration::from_secs(20),
        "the ground's services in the vehicle's status",
        || {
            status(&v)
                .lines()
                .any(|l| l.starts_with("ground ") && l.contains("estimator") && l.contains(" up "))
        },
    );
    // a restart asked on the ground is carried out by the vehicle's supervisor
    let asked =
        crate::util::dualcam_stdout(&["restart", "tracker-onboard", "--run", g.to_str().unwrap()]);
    assert!(asked.contains("asked vehicle's supervisor"), "{asked}");
    wait_event(
        &v,
        Duration::from_secs(10),
        "the vehicle's remote restart",
        |e| matches!(e, Event::Restart { service, .. } if service == "tracker-onboard"),
    );
    crate::util::wait_until(
        Duration::from_secs(10),
        "the restart in the ground's status",
        || {
            status(&g).lines().any(|l| {
                l.starts_with("vehicle ")
                    && l.contains("tracker-onboard")
                    && l.contains(" up ")
                    && l.split_whitespace().nth(5) == Some("1")
            })
        },
    );
    // during the cut the vehicle's services are unreachable from the ground
    let mut unreachable = false;
    crate::util::wait_until(
        Duration::from_secs(30),
        "the cut seen in the ground's status",
        || {
            unreachable = status(&g)
                .lines()
                .any(|l| l.starts_with("vehicle ") && l.contains("unreachable"));
            unreachable
        },
    );
    let code = script.wait_timeout(Duration::from_secs(90));
    let text = std::fs::read_to_string(&out_path).unwrap_or_default();
    assert!(
        code.is_some_and(|c| c.success()),
        "run.sh: {code:?}\n{text}"
    );
    assert!(text.contains("link restored"), "{text}");
    // heard again after the cut, once each way
    let changes: Vec<bool> = crate::util::events_of(&g)
        .iter()
        .filter_map(|e| match e {
            Event::RemoteHost { host, reachable } if host == "vehicle" => Some(*reachable),
            _ => None,
        })
        .collect();
    // (a loaded machine may add a flap of its own; the cut's is there, and it ends heard)
    assert!(
        changes.first() == Some(&true)
            && changes.last() == Some(&true)
            && changes.windows(2).any(|w| w == [false, true]),
        "the ground's view of the vehicle: {changes:?}"
    );
    crate::util::assert_restarts(&v, &[("tracker-onboard", 1)]);

    // no panic anywhere, nothing restarted
    for dir in [&g, &v] {
        for e in std::fs::read_dir(dir.join("logs")).unwrap().flatten() {
            let log = std::fs::read_to_string(e.path()).unwrap_or_default();
            assert!(!log.contains("panicked"), "{}:\n{log}", e.path().display());
        }
    }
    let gs = run_summary(&g);
    assert!(gs["failed"].is_null(), "{gs}");
    crate::util::assert_restarts(&g, &[]);
    // the vehicle flew the hover, on the ground's estimates, through the cut
    let plant = service_summary(&g, "plant");
    let p = plant["final_position"].as_array().unwrap();
    let e = ((p[0].as_f64().unwrap()).powi(2)
        + (p[1].as_f64().unwrap()).powi(2)
        + (p[2].as_f64().unwrap() - 1.0).powi(2))
    .sqrt();
    assert!(e < 0.05, "ended {e} m from the hover point: {plant}");
    assert!(gs["tracking_error_cm_max"].as_f64().unwrap() < 5.0, "{gs}");
    // the cut: the estimator fell back to the ground camera alone (flagged), about 2 s of
    // frames, then paired again (without the link back, 14 s would have fallen back)
    let est = service_summary(&g, "estimator");
    let (paired, fallback, published) = (
        est["paired"].as_u64().unwrap(),
        est["fallback"].as_u64().unwrap(),
        est["published"].as_u64().unwrap(),
    );
    assert!((30..=150).contains(&fallback), "{est}");
    assert_eq!(paired + fallback, published, "{est}");
    assert_eq!(est["invalid"], 0, "{est}");
    // the counts add up across the link, both ways
    let (gb, vb) = (
        service_summary(&g, "bridge-ground"),
        service_summary(&v, "bridge-vehicle"),
    );
    let sent = |b: &serde_json::Value, topic: &str| {
        b["sent"]
            .as_array()
            .unwrap()
            .iter()
            .find(|t| t["topic"] == topic)
            .unwrap()["sent"]
            .as_u64()
            .unwrap()
    };
    let triggers = received(&vb, "trigger");
    assert_accounted(sent(&gb, "trigger"), triggers, "the trigger");
    let blobs = received(&gb, "blobs/onboard");
    assert_accounted(sent(&vb, "blobs/onboard"), blobs, "the on-board blob lists");
    for r in [triggers, blobs] {
        assert!(r["downs"].as_u64().unwrap() >= 1, "the cut was seen: {r}");
    }
    // what the vehicle's camera rendered is what its bridge delivered fresh; its tracker's
    // lists are what the ground's bridge took
    let cam = service_summary(&v, "camera-onboard");
    let fresh = triggers["delivered"].as_u64().unwrap() - triggers["stale"].as_u64().unwrap();
    let rendered = cam["published"].as_u64().unwrap();
    assert!(
        rendered <= fresh && rendered + 3 >= fresh,
        "{cam}\n{triggers}"
    );
    // the vehicle sends nothing old: at most the lists already in Zenoh's queue when the
    // link was cut arrive after it, late, and are dropped as stale (never flown)
    assert!(
        blobs["stale"].as_u64().unwrap() <= 2,
        "the vehicle sent old lists: {blobs}"
    );
    // the two "hosts" share a clock: the estimate finds no offset, within its uncertainty
    for b in [&gb, &vb] {
        let off = b["clock"]["offset_ns"].as_f64().unwrap();
        let unc = b["clock"]["uncertainty_ns"].as_f64().unwrap();
        assert!(off.abs() <= unc + 1.0 && unc < 1e6, "{}", b["clock"]);
    }
    let left: Vec<String> = zenoh_shm().difference(&zenoh_before).cloned().collect();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
    eprintln!(
        "two-host hover: fallback {fallback}, paired {paired}; ground e2e {}; clock {}",
        gs["latency_us"]["end-to-end"], gb["clock"]
    );
}

#[test]
fn with_the_flight_controller_on_board_a_cut_link_fails_safe_and_the_flight_resumes() {
    let _heavy = crate::util::heavy();
    let Some(pair) = namespaces('f') else {
        return;
    };
    let prefix = pair.0.clone();
    let runs = tempfile::tempdir().unwrap();
    let out_path = runs.path().join("run.out");
    let mut script = ChildGuard::spawn(
        "run.sh",
        Command::new(repo().join("deploy/two-host/run.sh"))
            .args(["--manifest", "deploy/two-host/sim-onboard-fc.toml"])
            .args(["--duration", "60", "--prefix", &prefix, "--runs"])
            .arg(runs.path())
            .env("DUALCAM", bin("dualcam"))
            .current_dir(repo())
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&out_path).unwrap())
            .stderr(Stdio::null()),
    )
    .unwrap();
    let run = |host: &str| {
        std::fs::read_to_string(runs.path().join(host).join("latest"))
            .ok()
            .map(std::path::PathBuf::from)
            .filter(|d| d.join("ipc.json").is_file())
    };
    crate::util::wait_until(Duration::from_secs(60), "both runs", || {
        run("ground").is_some() && run("vehicle").is_some()
    });
    let (g, v) = (run("ground").unwrap(), run("vehicle").unwrap());
    // the plant flies on board, on commands from the ground
    let vipc = crate::util::ipc_of_run(&v);
    crate::util::wait_for_hover(&vipc, Duration::from_secs(60));
    let seen = crate::util::Collector::start(vipc.clone());
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(
        seen.snapshot().failsafe,
        0,
        "no failsafe while the link is up"
    );
    seen.watch.store(true, Ordering::Relaxed);
    // 2 s without the ground: the watchdog holds, then descends
    assert!(netns(&["cut", "--prefix", &prefix]).status.success());
    std::thread::sleep(Duration::from_secs(2));
    assert!(netns(&["restore", "--prefix", &prefix]).status.success());
    let during = seen.snapshot().failsafe;
    assert!(during > 10, "{during} failsafe actuations during the cut");
    // the commands come back: the failsafe ends and the hover is flown again
    crate::util::wait_for_hover(&vipc, Duration::from_secs(30));
    let after = seen.snapshot().failsafe;
    std::thread::sleep(Duration::from_secs(1));
    let s = seen.finish();
    assert_eq!(
        s.failsafe, after,
        "the failsafe ended when the commands came back"
    );
    assert!(
        s.worst < 0.6,
        "{} m from the hover point through the cut",
        s.worst
    );
    // nothing restarted on either host, and the ground still sees the vehicle's services
    let status = crate::util::dualcam_stdout(&["status", "--run", g.to_str().unwrap()]);
    let rows: Vec<&str> = status
        .lines()
        .filter(|l| l.starts_with("vehicle "))
        .collect();
    assert_eq!(rows.len(), 5, "{status}");
    for l in &rows {
        assert!(l.contains(" up "), "{status}");
    }
    // (a restart shown here is explained by the vehicle's own run, once it has ended)
    let restarted_rows = rows
        .iter()
        .any(|l| l.split_whitespace().nth(5) != Some("0"));
    script.signal(libc::SIGTERM);
    let code = script.wait_timeout(Duration::from_secs(30));
    let text = std::fs::read_to_string(&out_path).unwrap_or_default();
    assert!(code.is_some(), "run.sh did not end:\n{text}");
    for dir in [&g, &v] {
        for e in std::fs::read_dir(dir.join("logs")).unwrap().flatten() {
            let log = std::fs::read_to_string(e.path()).unwrap_or_default();
            assert!(!log.contains("panicked"), "{}:\n{log}", e.path().display());
        }
    }
    let tx = service_summary(&v, "transmitter");
    assert!(tx["failsafe_entries"].as_u64().unwrap() >= 1, "{tx}");
    // nothing restarted on either host (a bridge that died in the cut is a fault: its log)
    crate::util::assert_restarts(&v, &[]);
    crate::util::assert_restarts(&g, &[]);
    assert!(
        !restarted_rows,
        "the ground saw a vehicle service restart: {status}"
    );
    // the commands crossed, counted: what the ground sent is what the vehicle accounted for
    let (gb, vb) = (
        service_summary(&g, "bridge-ground"),
        service_summary(&v, "bridge-vehicle"),
    );
    let sent = gb["sent"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["topic"] == "command")
        .unwrap()["sent"]
        .as_u64()
        .unwrap();
    assert_accounted(sent, received(&vb, "command"), "the commands");
}

/// The test pattern of frame `seq`: every row a shade of its own, moved by the seq.
fn frame_byte(seq: u64, i: usize) -> u8 {
    (seq as usize + i / 1280 + (i % 1280) / 160) as u8
}

#[test]
fn frames_cross_only_when_asked_decimated_compressed_and_whole() {
    let _heavy = crate::util::heavy();
    let Some(pair) = namespaces('m') else {
        return;
    };
    let prefix = pair.0.clone();
    let vehicle = TestWorld::new("mveh");
    let ground = TestWorld::new("mgnd");
    let mut vb = bridge(
        &prefix,
        "vehicle",
        &vehicle,
        &[
            "--host",
            "vehicle",
            "--peer",
            "ground",
            "--insecure",
            "--listen",
            "tcp/10.213.0.2:7447",
            "--send",
            "frames:frames/onboard",
            "--frame-every",
            "2",
            "--same-clock",
        ],
    );
    let vnode = NodeBuilder::new()
        .config(&vehicle.ipc.config().unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let publisher = dualcam_runtime::open_publisher::<dualcam_ipc::Frame>(
        &vnode,
        &vehicle.ipc.deployment,
        "frames/onboard",
        Qos::FRAMES,
    )
    .unwrap();
    let mut seq = 0u64;
    let send = |seq: &mut u64| {
        let s = *seq;
        *seq += 1;
        // SAFETY: every field is written below.
        unsafe {
            publisher.send_in_place(|m| {
                dualcam_ipc::FrameHeader::yuyv(
                    dualcam_ipc::CameraId::Onboard,
                    640,
                    480,
                    Trace::new(s, now_ns()),
                )
                .write(m);
                let data = &mut *dualcam_ipc::Frame::pixels_of(m);
                for (i, b) in data.iter_mut().enumerate() {
                    *b = frame_byte(s, i);
                }
            })
        }
        .unwrap();
        std::thread::sleep(Duration::from_millis(33));
    };
    // nobody on the ground asks: nothing is sent
    for _ in 0..30 {
        send(&mut seq);
    }
    let unasked_until = seq;
    let mut gb = bridge(
        &prefix,
        "ground",
        &ground,
        &[
            "--host",
            "ground",
            "--peer",
            "vehicle",
            "--insecure",
            "--connect",
            "tcp/10.213.0.2:7447",
            "--receive",
            "frames:frames/onboard",
            "--same-clock",
        ],
    );
    let gnode = NodeBuilder::new()
        .config(&ground.ipc.config().unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let subscriber = dualcam_runtime::open_subscriber::<dualcam_ipc::Frame>(
        &gnode,
        &ground.ipc.deployment,
        "frames/onboard",
        Qos::FRAMES,
        None,
    )
    .unwrap();
    let mut got: Vec<u64> = Vec::new();
    let mut bad = Vec::new();
    let mut take = |got: &mut Vec<u64>| {
        subscriber.drain(|f| {
            let s = f.trace.seq;
            if f.len != 1280 * 480
                || f.pixels()
                    .iter()
                    .enumerate()
                    .any(|(i, b)| *b != frame_byte(s, i))
            {
                bad.push(s);
            }
            got.push(s);
        })
    };
    let start = Instant::now();
    while got.is_empty() && start.elapsed() < Duration::from_secs(20) {
        send(&mut seq);
        take(&mut got);
    }
    assert!(
        !got.is_empty(),
        "no frame crossed:\n{}{}",
        vehicle.logs(),
        ground.logs()
    );
    for _ in 0..60 {
        send(&mut seq);
        take(&mut got);
    }
    std::thread::sleep(Duration::from_millis(300));
    take(&mut got);
    end_bridge(&mut vb);
    end_bridge(&mut gb);
    assert!(bad.is_empty(), "frames {bad:?} arrived with other pixels");
    // every other frame, in order, none before the ground asked
    assert!(got.iter().all(|s| *s >= unasked_until), "{got:?}");
    assert!(got.windows(2).all(|w| w[1] - w[0] == 2), "{got:?}");
    assert!(
        got.len() >= 25,
        "{} frames of 60 offered at every other",
        got.len()
    );
    let v = summary(&vehicle);
    let g = summary(&ground);
    let sent = &v["sent"][0];
    let n = |x: &serde_json::Value, k: &str| x[k].as_u64().unwrap();
    assert!(n(sent, "unasked") >= 14, "{v}");
    // the frames published before the bridge had subscribed are not offered to it
    let offered = n(sent, "offered");
    assert!(
        offered <= seq && offered + 15 >= seq,
        "{seq} published: {v}"
    );
    assert_eq!(n(sent, "decimated"), offered / 2, "{v}");
    assert_eq!(
        n(sent, "offered"),
        n(sent, "decimated") + n(sent, "unasked") + n(sent, "sent") + n(sent, "failed"),
        "{v}"
    );
    // compressed: the pattern's 614 KB frames travel in a fraction of that
    assert!(n(sent, "bytes") < n(sent, "sent") * 1280 * 480 / 4, "{v}");
    let r = &g["received"][0];
    assert_accounted(n(sent, "sent"), r, "the frames");
    assert!(got.len() as u64 <= n(r, "delivered"), "{g}");
    eprintln!(
        "frames: {} of {seq} offered reached the ground; {v}\n{g}",
        got.len()
    );
}

/// Publishes `PoseEstimate`s into `world`'s `pose` at 100 Hz until `stop`.
fn poses_into(
    world: &TestWorld,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> std::thread::JoinHandle<u64> {
    let ipc = world.ipc.clone();
    std::thread::spawn(move || {
        let node = NodeBuilder::new()
            .config(&ipc.config().unwrap())
            .create::<ipc::Service>()
            .unwrap();
        let publisher = dualcam_runtime::open_publisher::<dualcam_ipc::PoseEstimate>(
            &node,
            &ipc.deployment,
            "pose",
            Qos::STREAM,
        )
        .unwrap();
        let mut n = 0;
        while !stop.load(Ordering::SeqCst) {
            let p = dualcam_ipc::PoseEstimate {
                trace: Trace::new(n, now_ns()),
                ..Default::default()
            };
            let _ = publisher.send_copy(p);
            n += 1;
            std::thread::sleep(Duration::from_millis(10));
        }
        n
    })
}

/// A Zenoh client that trusts the deployment's CA but has no certificate of its own,
/// knocking on the vehicle's listener from the stranger's namespace `tries` times; what it
/// saw.
fn knock_without_certificate(prefix: &str, ca: &str, endpoint: &str, tries: u32) -> String {
    let out = Command::new(repo().join("deploy/two-host/netns.sh"))
        .args(["exec", "stranger", "--prefix", prefix, "--"])
        .arg(python())
        .arg(repo().join("tests/integration/zenoh_peer.py"))
        .args(["knock", ca, endpoint, &tries.to_string()])
        .output()
        .unwrap();
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

#[test]
fn strangers_are_refused_and_the_peer_is_granted_only_its_half() {
    let _heavy = crate::util::heavy();
    let Some(pair) = namespaces('s') else {
        return;
    };
    let prefix = pair.0.clone();
    let up = netns(&["up", "--prefix", &prefix, "--stranger"]);
    assert!(
        up.status.success(),
        "{}",
        String::from_utf8_lossy(&up.stderr)
    );
    let keys = tempfile::tempdir().unwrap();
    let k = make_keys(keys.path(), "ca", &["ground", "vehicle", "intruder"]);
    // another deployment's CA, and in it a host of the very name of the peer
    let other = make_keys(keys.path(), "other", &["ground"]);
    let endpoint = "quic/10.213.0.2:7447";

    let run = |insecure: bool| {
        let tag = if insecure { 'i' } else { 't' };
        let worlds: Vec<TestWorld> = ["veh", "gnd", "oca", "int", "tcp"]
            .iter()
            .map(|w| TestWorld::new(&format!("s{tag}{w}")))
            .collect();
        let (ep, tcp) = (
            if insecure {
                "tcp/10.213.0.2:7447"
            } else {
                endpoint
            },
            "tcp/10.213.0.2:7447",
        );
        let sec = |keys: String| -> Vec<String> {
            if insecure {
                vec!["--insecure".into()]
            } else {
                vec!["--keys".into(), keys]
            }
        };
        let args = |v: Vec<String>, rest: &[&str]| -> Vec<String> {
            v.into_iter()
                .chain(rest.iter().map(|s| s.to_string()))
                .collect()
        };
        let spawn = |side: &str, w: &TestWorld, a: Vec<String>| {
            let a: Vec<&str> = a.iter().map(String::as_str).collect();
            bridge(&prefix, side, w, &a)
        };
        let mut vb = spawn(
            "vehicle",
            &worlds[0],
            args(
                sec(k("vehicle")),
                &[
                    "--host",
                    "vehicle",
                    "--peer",
                    "ground",
                    "--listen",
                    ep,
                    "--send",
                    "blobs:blobs/onboard",
                    "--receive",
                    "pose:pose",
                    "--same-clock",
                ],
            ),
        );
        // the ground: its half, and a subscription to a topic the vehicle does not send it
        let mut gb = spawn(
            "ground",
            &worlds[1],
            args(
                sec(k("ground")),
                &[
                    "--host",
                    "ground",
                    "--peer",
                    "vehicle",
                    "--connect",
                    ep,
                    "--receive",
                    "blobs:blobs/onboard",
                    "--receive",
                    "plant:plant",
                    "--send",
                    "pose:pose",
                    "--same-clock",
                ],
            ),
        );
        // strangers, in the third namespace: a certificate of another CA under the peer's
        // name; a certificate of this CA under another name; plain TCP
        let stranger_args = |host: &str, rest: Vec<String>| {
            args(
                rest,
                &[
                    "--host",
                    host,
                    "--peer",
                    "vehicle",
                    "--receive",
                    "blobs:blobs/onboard",
                    "--send",
                    "pose:pose",
                    "--same-clock",
                ],
            )
        };
        let mut strangers = vec![
            spawn(
                "stranger",
                &worlds[2],
                stranger_args("ground", args(sec(other("ground")), &["--connect", ep])),
            ),
            spawn(
                "stranger",
                &worlds[3],
                stranger_args("intruder", args(sec(k("intruder")), &["--connect", ep])),
            ),
            spawn(
                "stranger",
                &worlds[4],
                stranger_args(
                    "plain",
                    vec!["--insecure".into(), "--connect".into(), tcp.into()],
                ),
            ),
        ];
        // the vehicle's blob lists; poses from the ground and from every stranger
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let pose_threads: Vec<_> = worlds[1..]
            .iter()
            .map(|w| poses_into(w, stop.clone()))
            .collect();
        let vnode = NodeBuilder::new()
            .config(&worlds[0].ipc.config().unwrap())
            .create::<ipc::Service>()
            .unwrap();
        let blobs = dualcam_runtime::open_publisher::<BlobList>(
            &vnode,
            &worlds[0].ipc.deployment,
            "blobs/onboard",
            Qos::STREAM,
        )
        .unwrap();
        let knock = if insecure {
            String::new()
        } else {
            std::thread::sleep(Duration::from_secs(1));
            // a client of no certificate; then a certified ground that puts on a key the
            // vehicle does not grant it (and on its pose, garbage)
            let mut seen =
                knock_without_certificate(&prefix, &format!("{}/ca.pem", k("ground")), endpoint, 3);
            let out = Command::new(repo().join("deploy/two-host/netns.sh"))
                .args(["exec", "stranger", "--prefix", &prefix, "--"])
                .arg(python())
                .arg(repo().join("tests/integration/zenoh_peer.py"))
                .args(["put", &k("ground"), endpoint, "50"])
                .args([
                    format!("dualcam/{prefix}/topic/command"),
                    format!("dualcam/{prefix}/topic/pose"),
                ])
                .output()
                .unwrap();
            seen.push_str(&String::from_utf8_lossy(&out.stdout));
            seen.push_str(&String::from_utf8_lossy(&out.stderr));
            seen
        };
        let until = Instant::now() + Duration::from_secs(6);
        let mut seq = 0;
        while Instant::now() < until {
            let mut b = BlobList {
                camera: 1,
                count: 1,
                ..Default::default()
            };
            b.trace = Trace::new(seq, now_ns());
            blobs.send_copy(b).unwrap();
            seq += 1;
            std::thread::sleep(Duration::from_millis(10));
        }
        stop.store(true, Ordering::SeqCst);
        for t in pose_threads {
            t.join().unwrap();
        }
        for s in &mut strangers {
            end_bridge(s);
        }
        end_bridge(&mut gb);
        end_bridge(&mut vb);
        // a bridge that died has no summary; its log says why
        let s: Vec<serde_json::Value> = worlds
            .iter()
            .map(|w| {
                assert!(
                    !w.logs().contains("memory allocation of"),
                    "a bridge aborted while strangers knocked:\n{}",
                    w.logs()
                );
                summary(w)
            })
            .collect();
        (s, knock)
    };

    // ---- mutual TLS over QUIC, the default ----
    let (s, knock) = run(false);
    let (v, g) = (&s[0], &s[1]);
    let sec = &v["security"];
    eprintln!("vehicle: {v}\nground: {g}\nknock: {knock}");
    // the peer's half flows both ways
    assert!(
        received(g, "blobs/onboard")["delivered"].as_u64().unwrap() > 300,
        "{g}"
    );
    let pose = received(v, "pose");
    assert!(pose["delivered"].as_u64().unwrap() > 300, "{v}");
    // …from the ground alone: one sender session, no other
    assert_eq!(pose["restarts"], 0, "{v}");
    assert_eq!(pose["replayed"], 0, "{v}");
    assert!(
        sec["transport"].as_str().unwrap().starts_with("quic"),
        "{sec}"
    );
    // every stranger read nothing (the plain-TCP one finds no TCP listener at all)
    for (i, name) in [(2, "another CA"), (3, "another name"), (4, "plain TCP")] {
        let got = received(&s[i], "blobs/onboard");
        assert_eq!(
            got["delivered"], 0,
            "the stranger with {name} read: {}",
            s[i]
        );
        assert_eq!(
            got["received"], 0,
            "the stranger with {name} read: {}",
            s[i]
        );
    }
    // refused at the handshake, by cause
    let refused = &sec["refused_connections"];
    let n = |k: &str| refused[k].as_u64().unwrap_or(0);
    assert!(n("certificate of another CA") >= 1, "{sec}");
    assert!(n("no certificate") >= 1, "{sec}\n{knock}");
    assert!(
        knock.contains("refused") && !knock.contains("read: a session opened"),
        "the certificate-less client was not refused: {knock}"
    );
    // the intruder's name got through the handshake, was named, and granted nothing
    assert!(sec["wrong_identity"].as_u64().unwrap() >= 1, "{sec}");
    let ids: Vec<&str> = sec["peer_identities"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|v| v.as_str())
        .collect();
    assert!(
        ids.contains(&"ground") && ids.contains(&"intruder"),
        "{sec}"
    );
    // the subscriptions no one granted (the ground's plant, the intruder's blob lists) were
    // dropped and counted
    assert!(
        sec["acl_dropped"]["rx:declare"].as_u64().unwrap_or(0) >= 2,
        "{sec}"
    );
    assert_eq!(received(g, "plant")["received"], 0, "{g}");
    // the certified peer's samples on a key it may not publish were dropped and counted;
    // those on its own key reached the bridge (and, garbage, were refused as such)
    assert!(knock.contains("put 50"), "{knock}");
    assert!(
        sec["acl_dropped"]["rx:put"].as_u64().unwrap_or(0) >= 50,
        "{sec}"
    );
    assert!(
        sec["refused_samples"]["key not granted (access control)"]
            .as_u64()
            .unwrap_or(0)
            >= 50,
        "{sec}"
    );
    assert!(
        received(v, "pose")["malformed"].as_u64().unwrap() >= 40,
        "{v}"
    );

    // ---- --insecure: the same strangers get in (so the checks above can fail) ----
    let (s, _) = run(true);
    let v = &s[0];
    eprintln!("insecure vehicle: {v}");
    assert!(
        v["security"]["transport"]
            .as_str()
            .unwrap()
            .contains("INSECURE")
    );
    let read: u64 = (2..5)
        .map(|i| {
            received(&s[i], "blobs/onboard")["delivered"]
                .as_u64()
                .unwrap()
        })
        .sum();
    assert!(read > 100, "the strangers read {read} on plain TCP");
    // their poses reached the vehicle beside the ground's: other sessions
    let pose = received(v, "pose");
    let others = pose["restarts"].as_u64().unwrap() + pose["replayed"].as_u64().unwrap();
    assert!(others >= 1, "{v}");
    drop(pair);
}
