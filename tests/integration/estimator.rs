//! The estimator process behind real camera and tracker processes: poses of the two-camera
//! method match the truth of each trigger; with the on-board tracker gone it falls back to
//! the ground camera and says so; when the tracker returns, the pairs return.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use dualcam_camera::model::body_pose;
use dualcam_ipc::{PoseEstimate, PoseMethod, Trigger, names};
use dualcam_runtime::{EventPublisher, EventSubscriber, Qos, open_publisher, open_subscriber};
use iceoryx2::prelude::*;
use nalgebra::Matrix3;

use crate::util::{TestWorld, circling_pose, sim_table};

struct Rig {
    trig: EventPublisher<Trigger>,
    poses: EventSubscriber<PoseEstimate>,
    sent: BTreeMap<u64, Trigger>,
    seq: u64,
}

impl Rig {
    /// Triggers at 30 Hz for `d`, returning the estimates received.
    fn run(&mut self, d: Duration) -> Vec<PoseEstimate> {
        let mut got = Vec::new();
        let start = Instant::now();
        let mut next = Instant::now();
        while start.elapsed() < d {
            if Instant::now() >= next {
                let (p, ypr) = circling_pose(self.seq);
                let tr = Trigger {
                    seq: self.seq,
                    capture_ns: dualcam_runtime::now_ns(),
                    sim_time_ns: 0,
                    position: p,
                    yaw_pitch_roll: ypr,
                    ..Trigger::default()
                };
                self.trig.send_copy(tr).unwrap();
                self.sent.insert(self.seq, tr);
                self.seq += 1;
                next += Duration::from_millis(33);
            }
            self.poses.drain(|e| got.push(*e));
            std::thread::sleep(Duration::from_millis(2));
        }
        got
    }

    /// Triggers until a paired, valid estimate arrives, or panics after `timeout` naming `what`.
    fn wait_paired(&mut self, timeout: Duration, what: &str, w: &TestWorld) {
        let start = Instant::now();
        while !self
            .run(Duration::from_millis(200))
            .iter()
            .any(|e| e.valid == 1 && e.fallback == 0)
        {
            assert!(start.elapsed() < timeout, "{what}\n{}", w.logs());
        }
    }

    /// (angle °, position cm) of an estimate against its trigger's truth.
    fn error(&self, e: &PoseEstimate) -> (f64, f64) {
        let tr = self.sent[&e.trace.seq];
        let truth = body_pose(tr.position, tr.yaw_pitch_roll);
        let r = Matrix3::from_row_slice(&e.rotation);
        let ang = dualcam_plant::frames::rotation_angle_between(&truth.rotation, &r).to_degrees();
        let pos = (nalgebra::Vector3::from(e.position) - truth.translation).norm() * 100.0;
        (ang, pos)
    }
}

#[test]
fn the_estimator_follows_the_truth_and_falls_back_when_the_onboard_stream_stops() {
    let w = TestWorld::new("est");
    let node = NodeBuilder::new()
        .config(&w.ipc.config().unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let d = &w.ipc.deployment;
    let mut rig = Rig {
        trig: open_publisher(&node, d, names::TRIGGER, Qos::TRIGGER).unwrap(),
        poses: open_subscriber(&node, d, names::POSE, Qos::STREAM, None).unwrap(),
        sent: BTreeMap::new(),
        seq: 0,
    };
    let table = sim_table();
    let t = table.to_str().unwrap();
    // the ground tracker's table lists its classes in another order (cyan first, red last):
    // blobs are matched to the rig's layout by colour name, so nothing changes
    let text = std::fs::read_to_string(&table).unwrap();
    let (head, classes): (Vec<&str>, Vec<&str>) =
        text.lines().partition(|l| !l.starts_with("class "));
    let mut reordered: Vec<&str> = head;
    reordered.extend(classes.iter().rev());
    let shuffled = w.dir.path().join("reordered.txt");
    std::fs::write(&shuffled, reordered.join("\n") + "\n").unwrap();
    let rig_file = crate::util::repo().join("deploy/rigs/sim.toml");
    let _est = w.spawn(
        "estimator",
        "dualcam-estimator",
        &["--rig", rig_file.to_str().unwrap()],
    );
    let _tg = w.spawn(
        "tracker-ground",
        "dualcam-tracker",
        &["--camera", "ground", "--table", shuffled.to_str().unwrap()],
    );
    let mut to = w.spawn(
        "tracker-onboard",
        "dualcam-tracker",
        &["--camera", "onboard", "--table", t],
    );
    let _cg = w.spawn("camera-ground", "dualcam-camera", &["--camera", "ground"]);
    let _co = w.spawn("camera-onboard", "dualcam-camera", &["--camera", "onboard"]);

    // warm up until paired estimates flow, then measure 3 s of them
    rig.wait_paired(Duration::from_secs(20), "no paired estimate", &w);
    let paired = rig.run(Duration::from_secs(3));
    let good: Vec<&PoseEstimate> = paired
        .iter()
        .filter(|e| e.valid == 1 && e.fallback == 0)
        .collect();
    assert!(
        good.len() >= 80,
        "{} paired estimates of {}\n{}",
        good.len(),
        paired.len(),
        w.logs()
    );
    let mut worst = (0.0f64, 0.0f64);
    for e in &good {
        assert_eq!(e.method, PoseMethod::TwoCamera as u8);
        assert!(
            e.trace.estimated_ns >= e.trace.tracked_ns && e.trace.tracked_ns >= e.trace.capture_ns
        );
        let (a, p) = rig.error(e);
        worst = (worst.0.max(a), worst.1.max(p));
    }
    assert!(
        worst.0 < 2.0 && worst.1 < 2.0,
        "worst error {worst:?} (deg, cm)"
    );
    // the velocity follows the circle (about 0.1 m/s·(1/30 s⁻¹)… a few mm/s to cm/s), finite
    assert!(
        good.iter()
            .all(|e| e.velocity.iter().all(|v| v.is_finite() && v.abs() < 1.0))
    );

    // the on-board tracker stops: estimates go on from the ground camera, flagged
    let (status, _) = to.stop(Duration::from_secs(5)).unwrap();
    assert!(status.success());
    rig.run(Duration::from_millis(300));
    let alone = rig.run(Duration::from_secs(2));
    assert!(
        alone.len() >= 40,
        "{} estimates without the on-board camera",
        alone.len()
    );
    assert!(
        alone.iter().all(|e| e.fallback == 1),
        "every estimate says it fell back"
    );
    let valid: Vec<&PoseEstimate> = alone.iter().filter(|e| e.valid == 1).collect();
    assert!(
        valid.len() * 10 >= alone.len() * 9,
        "{} of {} valid",
        valid.len(),
        alone.len()
    );
    for e in &valid {
        let (a, p) = rig.error(e);
        assert!(a < 5.0 && p < 5.0, "ground-only error {a:.2}° {p:.2} cm");
    }
    for e in alone.iter().filter(|e| e.valid == 0) {
        assert!(
            e.position == [0.0; 3] && e.rotation == [0.0; 9],
            "an invalid estimate carries zeros"
        );
    }

    // the tracker returns: pairs return
    let _to2 = w.spawn(
        "tracker-onboard-2",
        "dualcam-tracker",
        &["--camera", "onboard", "--table", t],
    );
    rig.wait_paired(Duration::from_secs(10), "pairs did not return", &w);
}

#[test]
fn bad_estimator_arguments_are_refused() {
    let w = TestWorld::new("estbad");
    let mut args: Vec<String> = w.ipc.to_args();
    args.extend(["--method".into(), "stereo".into()]);
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    let (code, err) = crate::util::run_to_end("dualcam-estimator", &a);
    assert_eq!(code, Some(1));
    assert!(err.contains("second ground camera"), "{err}");
    let mut args: Vec<String> = w.ipc.to_args();
    args.extend(["--stale-ms".into(), "0".into()]);
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    let (code, err) = crate::util::run_to_end("dualcam-estimator", &a);
    assert_ne!(code, Some(0));
    assert!(err.contains("stale"), "{err}");
}
