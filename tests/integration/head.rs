//! The pan/tilt head as a process: `dualcam-head --sim` drives the simulated EVI-D30 on a
//! pty with the real driver, follows `head/command` and publishes the measured angles; and
//! the pan/tilt set (`deploy/sim-pantilt.toml`) flying a square beyond a fixed camera's
//! field of view, with the head following and with it fixed.

use std::io::Read;
use std::time::Duration;

use dualcam_ipc::{HeadCommand, HeadState, names};
use dualcam_runtime::{Qos, open_publisher, open_subscriber};
use iceoryx2::prelude::*;

use crate::util::{TestWorld, dualcam_in, heavy, repo, run_to_end, start_set};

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

/// The pan/tilt set's mission (a 2 m × 2 m square at 1.5 m, its corners some 43° off the
/// ground camera's axis) flown twice by `dualcam bench pantilt`: with the head following,
/// the mission completes from the cameras alone and the failsafe never takes over; with the
/// head fixed at home, the vehicle leaves the field of view on the first leg, no pose can be
/// made, and the transmitter's failsafe takes over.
#[test]
fn the_square_flies_with_the_head_following_and_fails_safe_with_it_fixed() {
    let _h = heavy();
    let runs = tempfile::tempdir().unwrap();
    let (ok, out, err) = dualcam_in(&[
        "bench",
        "pantilt",
        "--json",
        "--runs",
        runs.path().to_str().unwrap(),
    ]);
    assert!(ok, "dualcam bench pantilt:\n{out}\n{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim().lines().last().unwrap_or(""))
        .unwrap_or_else(|e| panic!("not JSON ({e}): {out}"));
    let (follow, fixed) = (&v[0], &v[1]);
    assert_eq!(
        (follow["head"].as_str(), fixed["head"].as_str()),
        (Some("follow"), Some("fixed"))
    );
    let n = |x: &serde_json::Value| x.as_f64().unwrap_or_else(|| panic!("not a number: {x}"));

    // following: the whole mission, no failsafe, every pose from the cameras good
    assert_eq!(follow["mission_done"], true, "{follow:#}");
    assert!(follow["failsafe_at_s"].is_null(), "{follow:#}");
    let valid = n(&follow["valid_poses"]);
    assert!(n(&follow["invalid_poses"]) <= 0.01 * valid, "{follow:#}");
    for class in ["still", "moving"] {
        let e = &follow[class];
        assert!(n(&e["poses"]) > 100.0, "{class}: {follow:#}");
        assert!(n(&e["position_cm_mean"]) < 2.0, "{class}: {follow:#}");
        assert!(n(&e["yaw_deg_max"]) < 3.0, "{class}: {follow:#}");
    }
    let head = &follow["head_summary"];
    assert!(n(&head["follow_drives"]) > 20.0, "the head moved: {head:#}");
    assert_eq!(n(&head["lost"]), 0.0, "{head:#}");
    let t = &head["tracking"];
    assert_eq!(
        n(&t["missing"]),
        0.0,
        "the ground camera never lost the vehicle: {t:#}"
    );
    assert!(n(&t["within_travel"]["p50"]) < 60.0, "{t:#}");
    // the frames carried the head's angles, near where it truly pointed (the VISCA units
    // are 0.11° of pan and 0.08° of tilt), measured or carried on, never unknown
    let pointing = &follow["head_pointing_error_deg"];
    for class in ["still", "moving"] {
        assert!(n(&pointing[class]["count"]) > 100.0, "{pointing:#}");
        assert!(n(&pointing[class]["mean"]) < 0.3, "{class}: {pointing:#}");
    }
    let angles = &follow["head_angles"];
    let known = n(&angles["measured"]) + n(&angles["extrapolated"]);
    assert!(n(&angles["unknown"]) <= 0.01 * known, "{angles:#}");

    // fixed: the vehicle lost on the way out, the failsafe in charge
    assert_eq!(fixed["mission_done"], false, "{fixed:#}");
    assert!(
        n(&fixed["mission_step"]) < n(&fixed["mission_steps"]),
        "{fixed:#}"
    );
    assert!(n(&fixed["failsafe_at_s"]) > 0.0, "{fixed:#}");
    assert!(n(&fixed["invalid_poses"]) > 0.0, "{fixed:#}");
    assert_eq!(
        n(&fixed["moving"]["poses"]),
        0.0,
        "a fixed head never moves: {fixed:#}"
    );
    assert!(fixed["head_summary"]["tracking"].is_null(), "{fixed:#}");
}

/// `dualcam head goto` points a running set's head by hand; the ground camera's frames then
/// carry the angles the head measured, not the ones it was told.
#[test]
fn dualcam_head_points_the_head_and_the_frames_carry_its_measured_angles() {
    let _h = heavy();
    let runs = tempfile::tempdir().unwrap();
    // the manual command holds the follower off for the whole test (3 s by default: on a
    // loaded host the follower came back before the frames were read)
    let shipped = std::fs::read_to_string(repo().join("deploy/sim-pantilt.toml")).unwrap();
    let text = shipped.replace(
        "\"--follow\",",
        "\"--follow\", \"--manual-hold-s\", \"600\",",
    );
    assert_ne!(text, shipped, "the head's arguments were not found");
    let (_up, dir) = start_set(runs.path(), &text, "plant");
    let run = dir.to_str().unwrap();
    let (ok, out, err) = dualcam_in(&["head", "--run", run, "goto", "--pan", "-20", "--tilt", "5"]);
    assert!(ok, "{out}\n{err}");
    let s: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert!(
        (s["pan_deg"].as_f64().unwrap() + 20.0).abs() < 0.5
            && (s["tilt_deg"].as_f64().unwrap() - 5.0).abs() < 0.5
            && s["link_up"] == 1,
        "{s}"
    );
    // a frame just after the arrival may still carry the last motion on (its angles are
    // extrapolated from the newest two replies, which a loaded host delivers late): the
    // frames settle with the head's replies
    let mut f = serde_json::Value::Null;
    for _ in 0..10 {
        let (ok, out, err) = dualcam_in(&[
            "topic",
            "echo",
            "frames/ground",
            "--run",
            run,
            "--count",
            "1",
            "--json",
        ]);
        assert!(ok, "{out}\n{err}");
        f = serde_json::from_str(out.trim().lines().last().unwrap()).unwrap();
        let h = &f["head"];
        if (h["pan_deg"].as_f64().unwrap() + 20.0).abs() < 0.5
            && (h["tilt_deg"].as_f64().unwrap() - 5.0).abs() < 0.5
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(300));
    }
    let h = &f["head"];
    assert_eq!(h["status"], 2, "carried on from the newest replies: {f}");
    assert!(
        (h["pan_deg"].as_f64().unwrap() + 20.0).abs() < 0.5
            && (h["tilt_deg"].as_f64().unwrap() - 5.0).abs() < 0.5,
        "the frames never carried the head's settled angles: {f}"
    );
    // a nonsense angle is refused before anything is sent
    let (ok, _, err) = dualcam_in(&["head", "--run", run, "goto", "--pan", "NaN", "--tilt", "0"]);
    assert!(!ok && err.contains("--pan"), "{err}");
}
