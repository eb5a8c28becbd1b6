//! The fusing estimator in the live realism set (`deploy/sim-real.toml`): a camera frozen in
//! the hover is flown through on the IMU, and a stalled camera's backlog is never acted on as
//! current, fused or not.

use std::time::{Duration, Instant};

use dualcam_ipc::{Actuation, PlantState, TransmitterPhase, names};
use dualcam_runtime::{Qos, open_subscriber};
use iceoryx2::prelude::*;
use nalgebra::Vector3;

use crate::util::{heavy, ipc_of_run, pid_of, repo, service_summary, start_set_within, wait_until};

/// What a freeze of the ground camera did to the hover.
struct Freeze {
    /// Largest deviation from the hold's mean before the freeze (its own) and from it on, m.
    own: f64,
    worst: f64,
    /// Forwarded commands and the oldest capture among them at transmission, ms.
    forwarded: usize,
    oldest_ms: f64,
    /// Actuations in a failsafe phase while measured (the summary's count also holds the
    /// stop's: the controllers stop before the transmitter).
    failsafe: usize,
    run: std::path::PathBuf,
    /// The run's parent, removed on drop.
    _runs: tempfile::TempDir,
}

/// The realism set (fused, or with the estimator's `--fuse` taken out), the fig16 hold
/// reached, 4 s of it measured, the ground camera frozen `freeze`, 4 s more.
fn hover_through_a_frozen_ground_camera(fused: bool, freeze: Duration) -> Freeze {
    let mut manifest = std::fs::read_to_string(repo().join("deploy/sim-real.toml")).unwrap();
    assert!(manifest.contains(r#""--fuse", "--frame-rate", "20""#));
    if !fused {
        manifest = manifest.replace(r#", "--fuse", "--frame-rate", "20""#, "");
    }
    let runs = tempfile::tempdir().unwrap();
    let (mut up, dir) = start_set_within(runs.path(), &manifest, "plant", Duration::from_secs(60));
    let ipc = ipc_of_run(&dir);
    let node = NodeBuilder::new()
        .config(&ipc.config().unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let d = &ipc.deployment;
    let truth = open_subscriber::<PlantState>(&node, d, names::PLANT, Qos::STREAM, None).unwrap();
    let sent =
        open_subscriber::<Actuation>(&node, d, names::TRANSMITTED, Qos::STREAM, None).unwrap();
    let target = Vector3::new(0.0, 0.0, 1.2);
    // the climb from the stand (0.8 m) to the hold
    let mut near_since: Option<Instant> = None;
    wait_until(Duration::from_secs(40), "the hold at 1.2 m", || {
        truth.drain(|s| {
            if (Vector3::from(s.position) - target).norm() < 0.35 {
                near_since.get_or_insert_with(Instant::now);
            } else {
                near_since = None;
            }
        });
        sent.drain(|_| {});
        near_since.is_some_and(|t| t.elapsed() > Duration::from_secs(6))
    });
    let (mut forwarded, mut oldest_ms, mut failsafe) = (0usize, 0.0f64, 0usize);
    let mut collect = |secs: f64, out: &mut Vec<Vector3<f64>>| {
        let t0 = Instant::now();
        while t0.elapsed().as_secs_f64() < secs {
            truth.drain(|s| out.push(Vector3::from(s.position)));
            sent.drain(|a| {
                if [
                    TransmitterPhase::FailsafeHold,
                    TransmitterPhase::FailsafeDescend,
                    TransmitterPhase::FailsafeCut,
                ]
                .iter()
                .any(|p| *p as u8 == a.phase)
                {
                    failsafe += 1;
                }
                if a.phase == TransmitterPhase::Forwarding as u8 && a.trace.capture_ns > 0 {
                    forwarded += 1;
                    let age = a.trace.transmitted_ns.saturating_sub(a.trace.capture_ns);
                    oldest_ms = oldest_ms.max(age as f64 / 1e6);
                }
            });
            std::thread::sleep(Duration::from_millis(10));
        }
    };
    let mut before = Vec::new();
    collect(4.0, &mut before);
    let cam = pid_of(&dir, "camera-ground").expect("the ground camera's pid");
    // SAFETY: signals to a process of the set this test started.
    assert_eq!(unsafe { libc::kill(cam as i32, libc::SIGSTOP) }, 0);
    let mut after = Vec::new();
    collect(freeze.as_secs_f64(), &mut after);
    // SAFETY: as above.
    assert_eq!(unsafe { libc::kill(cam as i32, libc::SIGCONT) }, 0);
    collect(4.0, &mut after);
    // the test's own ports go before the set does (it removes its world at the end)
    drop((truth, sent, node));
    up.stop(Duration::from_secs(15)).expect("the set stops");
    let mean = before.iter().fold(Vector3::zeros(), |a, p| a + p) / before.len() as f64;
    let dev = |p: &Vector3<f64>| (p - mean).norm();
    let own = before.iter().map(dev).fold(0.0, f64::max);
    let worst = after.iter().map(dev).fold(0.0, f64::max);
    eprintln!(
        "{} hover, ground camera frozen {freeze:?}: own {:.1} cm, worst {:.1} cm, oldest capture flown {oldest_ms:.0} ms over {forwarded} commands",
        if fused { "fused" } else { "vision-only" },
        own * 100.0,
        worst * 100.0
    );
    Freeze {
        own,
        worst,
        forwarded,
        oldest_ms,
        failsafe,
        run: dir,
        _runs: runs,
    }
}

#[test]
fn a_ground_camera_frozen_for_a_second_is_flown_through_on_the_imu() {
    let _heavy = heavy();
    // 0.9 s: just under the set's 1 s heartbeat deadline, past which the supervisor would
    // restart the camera (another test's business)
    let f = hover_through_a_frozen_ground_camera(true, Duration::from_millis(900));
    let tx = service_summary(&f.run, "transmitter");
    let est = service_summary(&f.run, "estimator");
    assert_eq!(f.failsafe, 0, "failsafe frames while measured\n{tx}\n{est}");
    // the vehicle coasted on the prediction through the freeze (20 frame periods and more)
    let fusion = &est["fusion"];
    assert!(fusion["coasted"].as_u64().unwrap() >= 12, "{est}");
    // on the IMU alone for over a second: drifting, but nowhere near lost (vision-only, the
    // watchdog's failsafe sinks it)
    assert!(
        f.worst < 3.5 * f.own + 0.02,
        "worst {:.3} m against the hold's own {:.3} m",
        f.worst,
        f.own
    );
    assert!(
        f.forwarded > 100 && f.oldest_ms < 150.0,
        "{} {}",
        f.forwarded,
        f.oldest_ms
    );
}

#[test]
fn a_stalled_cameras_backlog_is_never_acted_on_as_current() {
    let _heavy = heavy();
    // vision alone: the camera wakes with half a second of frames queued; the set computes
    // commands from them, and the transmitter refuses every one older than 150 ms
    let f = hover_through_a_frozen_ground_camera(false, Duration::from_millis(500));
    let tx = service_summary(&f.run, "transmitter");
    assert!(tx["stale_capture"].as_u64().unwrap() >= 1, "{tx}");
    assert!(f.forwarded > 100, "{}", f.forwarded);
    assert!(
        f.oldest_ms < 150.0,
        "a command from a capture {:.0} ms old was flown",
        f.oldest_ms
    );
}
