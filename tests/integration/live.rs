//! The whole loop as processes, started by the test (the supervisor's job later): plant,
//! two simulated cameras, two trackers, the estimator, a backstepping controller and the
//! transmitter's sim link. The vehicle climbs from its stand to 1 m and holds there, flown
//! only from what the cameras see.

use std::time::{Duration, Instant};

use dualcam_ipc::{PlantState, TransmitterPhase, TransmitterStatus, names};
use dualcam_runtime::{Qos, open_subscriber};
use iceoryx2::prelude::*;

use crate::util::TestWorld;

#[test]
fn the_loop_flies_the_vehicle_to_a_hover_from_the_cameras_alone() {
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
    let _est = w.spawn("estimator", "dualcam-estimator", &[]);
    let _tg = w.spawn(
        "tracker-ground",
        "dualcam-tracker",
        &["--camera", "ground", "--table", &table],
    );
    let _to = w.spawn(
        "tracker-onboard",
        "dualcam-tracker",
        &["--camera", "onboard", "--table", &table],
    );
    let _cg = w.spawn("camera-ground", "dualcam-camera", &["--camera", "ground"]);
    let _co = w.spawn("camera-onboard", "dualcam-camera", &["--camera", "onboard"]);
    std::thread::sleep(Duration::from_millis(500));
    let _plant = w.spawn("plant", "dualcam-plant", &["--start", "0,0,0.8,0"]);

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
                let e = ((s.position[0]).powi(2)
                    + (s.position[1]).powi(2)
                    + (s.position[2] - 1.0).powi(2))
                .sqrt();
                worst_after_climb = worst_after_climb.max(e);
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
    assert_eq!(st.failsafe_entries, 0, "{st:?}");
    assert!(st.forwarded > 200, "{st:?}");
}
