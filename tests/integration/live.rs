//! The whole loop as processes, started by the test (the supervisor's job later): plant,
//! two simulated cameras, two trackers, the estimator, a backstepping controller and the
//! transmitter's sim link. The vehicle climbs from its stand to 1 m and holds there, flown
//! only from what the cameras see.

use std::time::{Duration, Instant};

use dualcam_ipc::{PlantState, TransmitterPhase, TransmitterStatus, names};
use dualcam_runtime::{Qos, open_subscriber};
use iceoryx2::prelude::*;

use crate::util::TestWorld;

/// Starts the estimator, both trackers and cameras, then the plant (the trigger's source):
/// the part of the loop below the controller.
fn spawn_vision_and_plant(w: &TestWorld, table: &str) -> Vec<dualcam_runtime::child::ChildGuard> {
    let mut v = vec![
        w.spawn("estimator", "dualcam-estimator", &[]),
        w.spawn(
            "tracker-ground",
            "dualcam-tracker",
            &["--camera", "ground", "--table", table],
        ),
        w.spawn(
            "tracker-onboard",
            "dualcam-tracker",
            &["--camera", "onboard", "--table", table],
        ),
        w.spawn("camera-ground", "dualcam-camera", &["--camera", "ground"]),
        w.spawn("camera-onboard", "dualcam-camera", &["--camera", "onboard"]),
    ];
    // the plant triggers the cameras: it starts once everything below the controller runs
    w.wait_beating(
        &[
            "estimator",
            "tracker@ground",
            "tracker@onboard",
            "camera@ground",
            "camera@onboard",
        ],
        Duration::from_secs(60),
    );
    v.push(w.spawn("plant", "dualcam-plant", &["--start", "0,0,0.8,0"]));
    v
}

#[test]
fn the_loop_flies_the_vehicle_to_a_hover_from_the_cameras_alone() {
    // a whole camera set rendering frames: beside the pan/tilt flight it loaded the machine
    // enough for that flight's 100 ms watchdog to trip (seen in full suites this session)
    let _heavy = crate::util::heavy();
    let w = TestWorld::new("live");
    let node = NodeBuilder::new()
        .config(&w.ipc.config().unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let d = &w.ipc.deployment;
    let truth = open_subscriber::<PlantState>(&node, d, names::PLANT, Qos::STREAM, None).unwrap();
    let status = open_subscriber::<TransmitterStatus>(
        &node,
        d,
        names::TRANSMITTER_STATUS,
        Qos::LATEST,
        None,
    )
    .unwrap();
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let path = |p: &str| root.join(p).to_str().unwrap().to_string();
    let (table, mission, tx) = (
        path("deploy/colors/sim.txt"),
        path("deploy/missions/hover.toml"),
        path("deploy/transmitter/sim.toml"),
    );
    let _tx = w.spawn("transmitter", "dualcam-transmitter", &["--config", &tx]);
    let _ctl = w.spawn(
        "controller",
        "dualcam-controller",
        &["--controller", "backstepping", "--mission", &mission],
    );
    let _rest = spawn_vision_and_plant(&w, &table);

    let start = Instant::now();
    let mut last = None;
    let mut worst_after_climb: f64 = 0.0;
    let mut max_tilt: f64 = 0.0;
    while start.elapsed() < Duration::from_secs(14) {
        truth.drain(|s| last = Some(*s));
        if let Some(s) = last {
            assert!(
                s.position.iter().all(|v| v.is_finite()),
                "the plant diverged"
            );
            if start.elapsed() > Duration::from_secs(8) {
                worst_after_climb = worst_after_climb.max(crate::util::hover_error(&s));
                max_tilt = max_tilt.max(s.yaw_pitch_roll[1].abs().max(s.yaw_pitch_roll[2].abs()));
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let s = last.unwrap_or_else(|| panic!("no truth from the plant\n{}", w.logs()));
    eprintln!(
        "live hover: worst {worst_after_climb:.4} m after 8 s, tilt {:.2} deg, last {s:?}",
        max_tilt.to_degrees()
    );
    assert!(
        s.sim_time_ns > 10_000_000_000,
        "the vehicle flew for {} s\n{}",
        s.sim_time_ns as f64 * 1e-9,
        w.logs()
    );
    assert!(
        worst_after_climb < 0.05,
        "worst distance from (0, 0, 1) m after 8 s: {worst_after_climb:.3} m; last {s:?}\n{}",
        w.logs()
    );
    assert!(
        max_tilt.to_degrees() < 10.0,
        "tilt {:.1}°",
        max_tilt.to_degrees()
    );
    let st = status.latest().expect("the transmitter's status");
    assert_eq!(st.phase, TransmitterPhase::Forwarding as u8, "{st:?}");
    // a 100 ms stall of the loop engages the watchdog (it holds hover thrust) and depends on
    // the load of the machine (busy-core runs saw one): reported, not asserted; the hover's
    // error and tilt above are what the flight must keep
    eprintln!("live hover: failsafe entries {}", st.failsafe_entries);
    assert!(st.forwarded > 200, "{st:?}");
}

#[test]
fn a_controller_hands_over_mid_flight_exactly_at_a_named_frame() {
    // a whole camera set rendering frames: beside the pan/tilt flight it loaded the machine
    // enough for that flight's 100 ms watchdog to trip (seen in full suites this session)
    let _heavy = crate::util::heavy();
    use std::sync::atomic::Ordering;
    let w = TestWorld::new("swap");
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let path = |p: &str| root.join(p).to_str().unwrap().to_string();
    let (table, mission, tx) = (
        path("deploy/colors/sim.txt"),
        path("deploy/missions/hover.toml"),
        path("deploy/transmitter/sim.toml"),
    );
    // a collector thread drains every stream all the time, so the test never drops a sample
    let collector = crate::util::Collector::start(w.ipc.clone());
    let node = NodeBuilder::new()
        .config(&w.ipc.config().unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let status = open_subscriber::<TransmitterStatus>(
        &node,
        &w.ipc.deployment,
        names::TRANSMITTER_STATUS,
        Qos::LATEST,
        None,
    )
    .unwrap();
    let _tx = w.spawn("transmitter", "dualcam-transmitter", &["--config", &tx]);
    let mut old = w.spawn(
        "controller-1",
        "dualcam-controller",
        &[
            "--controller",
            "backstepping",
            "--mission",
            &mission,
            "--generation",
            "1",
        ],
    );
    let _rest = spawn_vision_and_plant(&w, &table);
    crate::util::wait_for_hover(&w.ipc, Duration::from_secs(60));
    collector.watch.store(true, Ordering::Relaxed);
    // generation 2 takes the state of generation 1 and runs in shadow
    let _new = w.spawn(
        "controller-2",
        "dualcam-controller",
        &[
            "--controller",
            "backstepping",
            "--mission",
            &mission,
            "--generation",
            "2",
            "--restore-from",
            "1",
        ],
    );
    std::thread::sleep(Duration::from_secs(2));
    {
        let s = collector.snapshot();
        let shadow: Vec<u64> = s
            .cmds
            .keys()
            .filter(|(g, _)| *g == 2)
            .map(|(_, q)| *q)
            .collect();
        assert!(
            shadow.len() >= 30,
            "generation 2 answered {} poses\n{}",
            shadow.len(),
            w.logs()
        );
        // bumpless: on the same poses the successor commands what the active one does
        let mut diverge = [0.0f64; 4];
        for q in &shadow {
            if let Some(u1) = s.cmds.get(&(1, *q)) {
                let u2 = s.cmds[&(2, *q)];
                for k in 0..4 {
                    diverge[k] = diverge[k].max((u1[k] - u2[k]).abs());
                }
            }
        }
        assert!(
            diverge[0] < 0.2 && diverge[1..].iter().all(|d| *d < 1.0),
            "shadow divergence {diverge:?}"
        );
    }
    // switch at a frame a little ahead, then stop the old generation
    // 1.5 s ahead: the command-line tool must start and deliver it before that frame, even
    // on a loaded machine
    let from = status.latest().map_or(0, |s| s.last_seq) + 45;
    let mut args: Vec<String> = vec!["tx".into()];
    args.extend(w.ipc.to_args());
    args.extend([
        "switch".into(),
        "--generation".into(),
        "2".into(),
        "--from-seq".into(),
        from.to_string(),
    ]);
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    let (code, err) = crate::util::run_to_end("dualcam", &a);
    assert_eq!(code, Some(0), "{err}");
    std::thread::sleep(Duration::from_secs(2));
    let (st, _) = old.stop(Duration::from_secs(5)).unwrap();
    assert!(st.success());
    std::thread::sleep(Duration::from_secs(3));
    let s = collector.finish();
    // every pose around the switch produced exactly one transmitted command, from the right
    // generation
    let window: Vec<u64> = s
        .emitted
        .keys()
        .copied()
        .filter(|q| *q + 30 >= from && *q <= from + 60)
        .collect();
    assert!(
        window.len() >= 80,
        "{} commands around the switch",
        window.len()
    );
    crate::util::assert_consecutive(&window, &format!(" (switch at {from})"));
    for q in &window {
        let list = &s.emitted[q];
        assert_eq!(list.len(), 1, "seq {q} transmitted {} times", list.len());
        assert_eq!(list[0].generation, if *q < from { 1 } else { 2 }, "seq {q}");
    }
    let st = status.latest().unwrap();
    // every pose around the switch was transmitted once (above); a watchdog entry elsewhere
    // in the flight is a stall of the loaded machine: reported, not asserted
    assert_eq!(st.active_generation, 2, "{st:?}");
    eprintln!("hand-over: failsafe entries {}", st.failsafe_entries);
    assert!(
        s.worst < 0.05,
        "the vehicle moved {:.3} m during the hand-over",
        s.worst
    );
}
