//! The foundation's two-process test: a 30 Hz YUYV frame source and an event-woken sink on
//! the harness.

use std::collections::HashMap;
use std::io::Read;
use std::time::Duration;

use dualcam_ipc::{Heartbeat, names};
use dualcam_relay::SinkSummary;
use dualcam_runtime::{Qos, open_subscriber};
use iceoryx2::prelude::*;

use crate::util::{TestWorld, run_to_end, wait_until};

/// Latest heartbeat per instance name.
fn collect(
    sub: &dualcam_runtime::EventSubscriber<Heartbeat>,
    seen: &mut HashMap<String, Heartbeat>,
) {
    sub.drain(|hb| {
        seen.insert(hb.instance_name(), *hb);
    });
}

#[test]
fn every_frame_arrives_once_in_order_and_sigterm_ends_both_cleanly() {
    let w = TestWorld::new("relay");
    let node = NodeBuilder::new()
        .config(&w.ipc.config().unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let hb = open_subscriber::<Heartbeat>(
        &node,
        &w.ipc.deployment,
        names::HEARTBEAT,
        Qos::HEARTBEAT,
        None,
    )
    .unwrap();
    let mut seen = HashMap::new();

    let mut sink = w.spawn("sink", "dualcam-relay-sink", &[]);
    wait_until(
        Duration::from_secs(10),
        "the sink's first heartbeat",
        || {
            collect(&hb, &mut seen);
            seen.contains_key("relay-sink")
        },
    );
    let mut sink_out = sink.inner().unwrap().stdout.take().unwrap();
    let mut source = w.spawn("source", "dualcam-relay-source", &["--rate", "30"]);

    // a few hundred frames: wait until the sink has received 300
    wait_until(Duration::from_secs(30), "300 frames at the sink", || {
        collect(&hb, &mut seen);
        seen.get("relay-sink").is_some_and(|h| h.produced >= 300)
    });
    let logs = w.logs();
    assert_eq!(seen["relay-source"].pid, source.pid(), "{logs}");
    assert_eq!(seen["relay-sink"].pid, sink.pid(), "{logs}");

    // SIGTERM ends the source cleanly; its final heartbeat carries the frames it published
    let (status, killed) = source.stop(Duration::from_secs(5)).expect("source reaped");
    assert!(
        status.success() && !killed,
        "source: {status}, killed {killed}\n{}",
        w.logs()
    );
    wait_until(
        Duration::from_secs(5),
        "the source's final heartbeat and the last frame",
        || {
            collect(&hb, &mut seen);
            let published = seen["relay-source"].produced;
            seen["relay-sink"].produced == published
        },
    );
    let published = seen["relay-source"].produced;

    let (status, killed) = sink.stop(Duration::from_secs(5)).expect("sink reaped");
    assert!(
        status.success() && !killed,
        "sink: {status}, killed {killed}\n{}",
        w.logs()
    );
    let mut out = String::new();
    sink_out.read_to_string(&mut out).unwrap();
    let s: SinkSummary =
        serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out:?}"));

    assert!(published >= 300);
    assert_eq!(
        s.received, published,
        "every published frame arrives: {s:?}"
    );
    assert_eq!(s.first_seq, Some(0), "{s:?}");
    assert_eq!(s.last_seq, Some(published - 1), "{s:?}");
    assert_eq!(s.missing, 0, "{s:?}");
    assert_eq!(s.duplicated_or_reordered, 0, "{s:?}");
    assert_eq!(s.corrupt, 0, "{s:?}");
    let line: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(line["exit"], "terminated", "{line}");

    // after both ends: only the per-prefix management segment survives the processes, the
    // owner's cleanup removes it, and the root holds no file
    drop(hb);
    drop(node);
    let left = w.shm();
    assert!(
        left.iter().all(|f| f.ends_with(".global_mgmt")),
        "only the management segment may outlive the processes: {left:?}"
    );
    let report = dualcam_runtime::cleanup::remove_deployment_files(&w.ipc);
    assert!(w.shm().is_empty(), "left in /dev/shm: {:?}", w.shm());
    assert!(
        report.removed_root.is_empty(),
        "services or nodes left in the root: {:?}",
        report.removed_root
    );
    assert!(!w.ipc.iox_root.exists(), "the root directory remains");
}

#[test]
fn bad_arguments_are_refused_with_the_value_and_range() {
    let cases: [(&[&str], &str); 5] = [
        (&["--core", "9999"], "core 9999 does not exist"),
        (&["--priority", "0"], "1..=99"),
        (&["--priority", "100"], "1..=99"),
        (&["--iox-prefix", "a/b"], "A-Z a-z 0-9"),
        (&["--no-such-flag"], "--no-such-flag"),
    ];
    for (args, expect) in cases {
        let (code, err) = run_to_end("dualcam-relay-source", args);
        assert_ne!(code, Some(0), "{args:?} must fail");
        assert!(
            err.contains(expect),
            "{args:?}: expected {expect:?} in {err:?}"
        );
    }
    let (code, err) = run_to_end("dualcam-relay-sink", &["--iox-root", "relative/dir"]);
    assert_ne!(code, Some(0));
    assert!(err.contains("not an absolute path"), "{err}");
}
