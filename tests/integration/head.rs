//! The pan/tilt head as a process: `dualcam-head --sim` drives the simulated EVI-D30 on a
//! pty with the real driver, follows `head/command` and publishes the measured angles.

use std::io::Read;
use std::time::Duration;

use dualcam_ipc::{HeadCommand, HeadState, names};
use dualcam_runtime::{Qos, open_publisher, open_subscriber};
use iceoryx2::prelude::*;

use crate::util::{TestWorld, run_to_end};

/// SIGTERM, a clean exit, and the summary line it printed.
fn summary_at_sigterm(head: &mut dualcam_runtime::child::ChildGuard) -> serde_json::Value {
    let mut pipe = head.inner().unwrap().stdout.take().unwrap();
    head.signal(libc::SIGTERM);
    let st = head.wait_timeout(Duration::from_secs(10));
    assert!(st.is_some_and(|st| st.success()), "{st:?}");
    let mut out = String::new();
    pipe.read_to_string(&mut out).unwrap();
    serde_json::from_str(out.trim().lines().last().unwrap_or("")).unwrap_or_default()
}

#[test]
fn the_head_process_goes_where_it_is_told_and_reports_measured_angles() {
    let w = TestWorld::new("head");
    let mut head = w.spawn("head", "dualcam-head", &["--sim"]);
    w.wait_beating(&["head"], Duration::from_secs(30));
    let node = NodeBuilder::new()
        .config(&w.ipc.config().unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let d = &w.ipc.deployment;
    let cmd = open_publisher::<HeadCommand>(&node, d, names::HEAD_COMMAND, Qos::LATEST).unwrap();
    let state =
        open_subscriber::<HeadState>(&node, d, names::HEAD_STATE, Qos::STREAM, None).unwrap();
    let mut last: Option<HeadState> = None;
    let mut stamps = Vec::new();
    w.wait(
        Duration::from_secs(20),
        "the head at pan 30°, tilt −10°",
        || {
            cmd.send_copy(HeadCommand {
                stamp_ns: dualcam_runtime::now_ns(),
                mode: 0,
                pan: 30.0,
                tilt: -10.0,
            })
            .unwrap();
            state.drain(|s| {
                stamps.push(s.measured_ns);
                last = Some(*s);
            });
            std::thread::sleep(Duration::from_millis(20));
            last.is_some_and(|s| (s.pan_deg - 30.0).abs() < 0.2 && (s.tilt_deg + 10.0).abs() < 0.2)
        },
    );
    let s = last.unwrap();
    assert_eq!(s.link_up, 1);
    assert!(s.replies > 5, "{s:?}");
    // stamped on CLOCK_MONOTONIC, before now, in order
    assert!(
        stamps.windows(2).all(|p| p[0] <= p[1]),
        "stamps out of order"
    );
    assert!(*stamps.last().unwrap() < dualcam_runtime::now_ns());
    let v = summary_at_sigterm(&mut head);
    assert!(v["positions"].as_u64().unwrap() > 5, "{v}");
    assert_eq!(v["unexpected"], 0, "{v}");
    assert!(v["port"].as_str().unwrap().starts_with("/dev/pts/"), "{v}");
}

#[test]
fn the_head_needs_a_port_or_sim_and_a_missing_port_is_named_not_a_crash() {
    let (code, err) = run_to_end("dualcam-head", &[]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--port"), "{err}");
    let (code, err) = run_to_end("dualcam-head", &["--port", "/dev/ttyUSB0", "--sim"]);
    assert_eq!(code, Some(2), "{err}");
    // its ports, as the supervisor's process graph reads them (opening nothing)
    let out = std::process::Command::new(crate::util::bin("dualcam-head"))
        .args(["--sim", "--ports"])
        .output()
        .unwrap();
    let ports: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let topics: Vec<(String, String)> = ports
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["direction"].to_string(), p["topic"].to_string()))
        .collect();
    assert_eq!(
        topics,
        [
            ("\"subscribe\"".to_string(), "\"head/command\"".to_string()),
            ("\"publish\"".to_string(), "\"head/state\"".to_string())
        ],
        "{ports}"
    );
    // a port that is not there: the service runs, the head is never ready, and its summary
    // names the port
    let w = TestWorld::new("headgone");
    let mut head = w.spawn(
        "head",
        "dualcam-head",
        &["--port", "/dev/dualcam-no-such-tty"],
    );
    w.wait_beating(&["head"], Duration::from_secs(30));
    std::thread::sleep(Duration::from_millis(300));
    let v = summary_at_sigterm(&mut head);
    let e = v["port_error"].as_str().unwrap_or_default();
    assert!(
        e.contains("/dev/dualcam-no-such-tty") && e.contains("cannot open"),
        "{v}"
    );
    assert_eq!(v["positions"], 0, "{v}");
}
