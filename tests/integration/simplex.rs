//! Swaps that can be undone (Simplex), under the realism rig (`deploy/sim-real.toml`, the
//! Fig. 16 hold at 1.2 m): a controller that passes the shadow gate but cannot fly (PD whose
//! attitude loop hardly acts: its commands match the hover's, then the vehicle drifts away)
//! is switched back to the old generation, warm in shadow, before the vehicle leaves its
//! envelope; a good swap (backstepping with other
//! gains) keeps its probation and is never rolled back.

use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use dualcam_ipc::{PlantState, names};
use dualcam_runtime::{Qos, open_subscriber};
use dualcam_supervisor::events::{Event, SwapPhase};
use iceoryx2::prelude::*;

use crate::util::{events_of, ipc_of_run, repo, start_set, wait_until};

/// The truth's worst tilt (deg), distance from where the vehicle held before the swap (m;
/// the realism's calibration errors put the hold itself some centimetres off the mission's
/// point) and lowest altitude (m), on a thread of its own.
#[derive(Default, Clone, Copy, Debug)]
struct Worst {
    tilt_deg: f64,
    error_m: f64,
    lowest_z: f64,
}

/// What the truth thread does: 0 nothing, 1 average the hold, 2 measure the worst.
const AVERAGE: u8 = 1;
const MEASURE: u8 = 2;

fn phase_count(dir: &std::path::Path, phase: SwapPhase, contains: &str) -> usize {
    events_of(dir)
        .iter()
        .filter(|e| matches!(e, Event::Swap { phase: p, message, .. } if *p == phase && message.contains(contains)))
        .count()
}

#[test]
fn a_swap_that_cannot_fly_is_rolled_back_within_its_envelope_and_a_good_one_is_kept() {
    let _heavy = crate::util::heavy();
    let runs = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(repo().join("deploy/sim-real.toml")).unwrap();
    let (mut up, dir) = start_set(runs.path(), &text, "plant");
    let ipc = ipc_of_run(&dir);
    let worst = Arc::new(Mutex::new(Worst {
        lowest_z: f64::INFINITY,
        ..Default::default()
    }));
    let (watch, done) = (Arc::new(AtomicU8::new(0)), Arc::new(AtomicBool::new(false)));
    let truth = {
        let (worst, watch, done, ipc) = (worst.clone(), watch.clone(), done.clone(), ipc.clone());
        std::thread::spawn(move || {
            let node = NodeBuilder::new()
                .config(&ipc.config().unwrap())
                .create::<ipc::Service>()
                .unwrap();
            let sub = open_subscriber::<PlantState>(
                &node,
                &ipc.deployment,
                names::PLANT,
                Qos::STREAM,
                None,
            )
            .unwrap();
            let (mut sum, mut n) = ([0.0f64; 3], 0.0);
            while !done.load(Ordering::Relaxed) {
                sub.drain(|s| {
                    match watch.load(Ordering::Relaxed) {
                        AVERAGE => {
                            (0..3).for_each(|k| sum[k] += s.position[k]);
                            n += 1.0;
                            return;
                        }
                        MEASURE if n > 0.0 => {}
                        _ => return,
                    }
                    let [_, pitch, roll] = s.yaw_pitch_roll;
                    let mut w = worst.lock().unwrap();
                    w.tilt_deg = w.tilt_deg.max(roll.abs().max(pitch.abs()).to_degrees());
                    let e = (0..3)
                        .map(|k| (s.position[k] - sum[k] / n).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    w.error_m = w.error_m.max(e);
                    w.lowest_z = w.lowest_z.min(s.position[2]);
                });
                std::thread::sleep(Duration::from_millis(5));
            }
        })
    };
    // the take-off to the hold, settled
    std::thread::sleep(Duration::from_secs(12));
    watch.store(AVERAGE, Ordering::Relaxed);
    std::thread::sleep(Duration::from_secs(2));
    watch.store(MEASURE, Ordering::Relaxed);
    let wild = runs.path().join("wild.toml");
    std::fs::write(
        &wild,
        "controller = \"pd\"\n[pd]\nkp-tilt = 0.01\nkd-tilt = 0.01\n",
    )
    .unwrap();
    let (code, r, err) = crate::swap::swap(&dir, &["--config", wild.to_str().unwrap()]);
    assert_eq!(code, Some(0), "the shadow gate lets it through: {r}\n{err}");
    let switched = Instant::now();
    wait_until(Duration::from_secs(10), "the rollback", || {
        phase_count(&dir, SwapPhase::RolledBack, "rolled back to generation 1") == 1
    });
    let rolled_after = switched.elapsed();
    // the vehicle after the rollback, flown by the old generation again
    std::thread::sleep(Duration::from_secs(3));
    let bad = *worst.lock().unwrap();
    // then a good swap: kept through its probation
    *worst.lock().unwrap() = Worst {
        lowest_z: f64::INFINITY,
        ..Default::default()
    };
    let (code, r, err) = crate::swap::swap(
        &dir,
        &["--config", "deploy/controllers/backstepping-fast.toml"],
    );
    assert_eq!(code, Some(0), "{r}\n{err}");
    wait_until(Duration::from_secs(15), "the good swap's probation", || {
        phase_count(
            &dir,
            SwapPhase::Done,
            "kept the envelope through its probation",
        ) == 1
    });
    let good = *worst.lock().unwrap();
    done.store(true, Ordering::Relaxed);
    truth.join().unwrap();
    let (status, _) = up.stop(Duration::from_secs(20)).unwrap();
    assert!(status.success());
    let summary = crate::util::run_summary(&dir);
    eprintln!(
        "simplex: the wild PD rolled back {rolled_after:?} after its switch; the vehicle's worst then {bad:?}; through the good swap's probation {good:?}"
    );
    let swaps = summary["swaps"].as_array().unwrap();
    assert_eq!(swaps.len(), 2, "{summary}");
    assert_eq!(swaps[0]["rolled_back"], true, "{summary}");
    assert_eq!(swaps[0]["done"], false, "{summary}");
    assert_eq!(swaps[1]["rolled_back"], false, "{summary}");
    assert_eq!(swaps[1]["done"], true, "{summary}");
    assert_eq!(
        phase_count(&dir, SwapPhase::RolledBack, ""),
        1,
        "the good swap was never rolled back"
    );
    let controller = crate::util::service_report(&summary, "controller");
    assert_eq!(controller["swaps"], 1, "{controller}");
    assert_eq!(controller["swaps_aborted"], 1, "{controller}");
    // the swap that cannot fly: rolled back within 15° and 15 cm of its set-point as the
    // poses saw it; the truth moves further than the estimate (the realism's calibration
    // errors scale the estimate: 12 cm seen was 19-26 cm true in these runs, and the good
    // swap's own hold wanders some 12 cm), and the vehicle never nears the ground
    let est_error = swaps[0]["probation_worst_error_m"].as_f64().unwrap();
    let est_tilt = swaps[0]["probation_worst_tilt_deg"].as_f64().unwrap();
    assert!(est_error <= 0.15 && est_tilt <= 15.0, "{}", swaps[0]);
    assert!(bad.tilt_deg <= 15.0, "worst tilt {:.1}°", bad.tilt_deg);
    assert!(bad.error_m <= 0.35, "worst error {:.3} m", bad.error_m);
    assert!(bad.lowest_z > 0.9, "near the ground: {:.2} m", bad.lowest_z);
    assert!(good.tilt_deg <= 10.0 && good.error_m <= 0.2, "{good:?}");
    let kept = swaps[1]["probation_worst_error_m"].as_f64().unwrap();
    assert!(kept < 0.12, "{}", swaps[1]);
}
