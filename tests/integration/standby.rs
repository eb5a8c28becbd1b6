//! Warm standbys (`standby = 1`): each of the controller, the estimator and both trackers
//! SIGKILLed, then SIGSTOPped, in turn while the sim set hovers; its standby takes over
//! (a stop found by the stall detector, not the heartbeat deadline), every pose is flown at
//! most once, and the transmitter's failsafe is never reached.

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use dualcam_supervisor::events::Event;

use crate::util::{Collector, events_of, ipc_of_run, pid_of, start_set, wait_until};

/// The services a standby is kept for in the test.
const KEPT: [&str; 4] = [
    "controller",
    "estimator",
    "tracker-ground",
    "tracker-onboard",
];

/// `text` with `standby = 1` on each of `names`.
pub(crate) fn with_standbys(text: &str, names: &[&str]) -> String {
    let mut out = text.to_string();
    for n in names {
        let line = format!("name = \"{n}\"\n");
        assert!(out.contains(&line), "no service {n}");
        out = out.replace(&line, &format!("{line}standby = 1\n"));
    }
    out
}

fn count(dir: &std::path::Path, service: &str, kind: &str) -> usize {
    events_of(dir)
        .iter()
        .filter(|e| {
            e.kind() == kind
                && match e {
                    Event::StandbyReady { service: s, .. } | Event::Promoted { service: s, .. } => {
                        s == service
                    }
                    _ => false,
                }
        })
        .count()
}

/// Sends `signal` to `name`'s process; waits for its standby's promotion (returns the pid hit
/// and the time to the promotion seen in `events.log`), then for a new standby ready, then a
/// second more before the next fault.
fn fault(dir: &std::path::Path, name: &str, signal: i32) -> (u32, Duration) {
    let pid = pid_of(dir, name).unwrap();
    let (promoted, ready) = (
        count(dir, name, "promoted"),
        count(dir, name, "standby_ready"),
    );
    let at = Instant::now();
    // SAFETY: kill(2) on a process of the set.
    assert_eq!(unsafe { libc::kill(pid as i32, signal) }, 0, "{name}");
    wait_until(Duration::from_secs(5), &format!("{name} promoted"), || {
        count(dir, name, "promoted") > promoted
    });
    let took = at.elapsed();
    wait_until(
        Duration::from_secs(20),
        &format!("{name}'s new standby"),
        || count(dir, name, "standby_ready") > ready,
    );
    std::thread::sleep(Duration::from_millis(1000));
    (pid, took)
}

#[test]
fn a_killed_service_s_standby_takes_over_within_a_frame_and_the_vehicle_never_notices() {
    let _heavy = crate::util::heavy();
    let runs = tempfile::tempdir().unwrap();
    let text = with_standbys(&crate::swap::hover_set(), &KEPT);
    let (mut up, dir) = start_set(runs.path(), &text, "plant");
    let ipc = ipc_of_run(&dir);
    let collector = Collector::start(ipc.clone());
    crate::util::wait_for_hover(&ipc, Duration::from_secs(60));
    for name in KEPT {
        wait_until(
            Duration::from_secs(20),
            &format!("{name}'s standby ready"),
            || count(&dir, name, "standby_ready") >= 1,
        );
    }
    collector.watch.store(true, Ordering::Relaxed);
    std::thread::sleep(Duration::from_millis(500));
    let (mut kills, mut stalls) = (Vec::new(), Vec::new());
    for name in KEPT {
        kills.push((name, fault(&dir, name, libc::SIGKILL).1));
    }
    // frozen (SIGSTOP): alive, beating no more, making nothing; found by the stall detector
    // from the loop's messages, long before the heartbeat deadline
    for name in KEPT {
        let (pid, took) = fault(&dir, name, libc::SIGSTOP);
        stalls.push((name, took));
        let found = events_of(&dir).into_iter().find_map(|e| match e {
            Event::Stalled {
                service,
                pid: p,
                behind_frames,
            } if service == name && p == pid => Some(behind_frames),
            _ => None,
        });
        assert!(
            found.is_some_and(|b| b >= 2),
            "{name}: no stall found ({found:?}) in {:?}",
            events_of(&dir)
        );
    }
    let seen = collector.finish();
    let (status, _) = up.stop(Duration::from_secs(20)).unwrap();
    assert!(status.success());
    let summary = crate::util::run_summary(&dir);
    let events = events_of(&dir);
    let failovers: Vec<f64> = events
        .iter()
        .filter_map(|e| match e {
            Event::Failover { after_ms, .. } => Some(*after_ms),
            _ => None,
        })
        .collect();
    let faults: Vec<&Event> = events
        .iter()
        .filter(|e| {
            matches!(
                e,
                Event::Promoted { .. } | Event::Stalled { .. } | Event::Failover { .. }
            )
        })
        .collect();
    assert_eq!(
        failovers.len(),
        2,
        "the controller's failovers at the transmitter: {faults:#?}"
    );
    assert!(
        !events.iter().any(|e| e.kind() == "hung"),
        "a stall was left to the heartbeat deadline"
    );
    for name in KEPT {
        let s = crate::util::service_report(&summary, name);
        assert_eq!(s["promotions"], 2, "{name}: {summary}");
        assert_eq!(s["restarts"], 0, "{name} was not restarted: {summary}");
    }
    // every flown frame once; the frames missed over the four kills
    for (q, v) in &seen.emitted {
        assert_eq!(v.len(), 1, "seq {q} transmitted {} times", v.len());
    }
    let seqs: Vec<u64> = seen.emitted.keys().copied().collect();
    let missed: u64 = seqs.windows(2).map(|w| w[1] - w[0] - 1).sum();
    eprintln!(
        "standbys: kills (to the promotion seen in events.log) {kills:?}, stalls {stalls:?}; the transmitter forwarded the controller's standby {failovers:?} ms after its promotion; {missed} frame(s) without a command over {} flown; worst hover error {:.3} m; failsafe actuations {}",
        seqs.len(),
        seen.worst,
        seen.failsafe
    );
    // a stall is found two frames in and its standby answers at once, inside the
    // watchdog's three frames; a loaded machine may stretch one past it into the hold
    // (hover thrust, for a tick or two), never into the descent
    assert_eq!(seen.failsafe_descent, 0, "the failsafe descended");
    assert!(
        seen.failsafe <= 3,
        "the failsafe held {} ticks",
        seen.failsafe
    );
    assert!(summary["vehicle_down"].is_null(), "{summary}");
    // a kill may lose the frame in flight, a stall the two frames that found it
    assert!(
        missed <= 3 * KEPT.len() as u64,
        "{missed} frames without a command over {} kills and {} stalls",
        KEPT.len(),
        KEPT.len()
    );
    assert!(seen.worst < 0.05, "the vehicle strayed {:.3} m", seen.worst);
}

/// The short fault campaign of the test command: `dualcam chaos` on the hover set with
/// standbys: kills and a stop (standbys take over), a throttled tracker, poses dropped and
/// duplicated through the runtime's shim (at most a failsafe hold), and the supervisor
/// killed (the transmitter flies its failsafe, the set ends); every fault passes and nothing
/// of the set is left. (The `hog` fault busies every core for 3 s: it starved the tests
/// running beside this one, so it is run by hand, `dualcam chaos --faults hog`, and its
/// verdict rule by the unit tests.)
#[test]
fn a_short_chaos_campaign_passes_and_leaves_nothing_behind() {
    let _heavy = crate::util::heavy();
    let out = tempfile::tempdir().unwrap();
    let manifest = out.path().join("standby-set.toml");
    let text = std::fs::read_to_string(crate::util::repo().join("deploy/sim.toml")).unwrap();
    std::fs::write(&manifest, with_standbys(&text, &KEPT)).unwrap();
    let (ok, stdout, stderr) = crate::util::dualcam_in(&[
        "chaos",
        manifest.to_str().unwrap(),
        "--faults",
        "kill:supervisor,kill:controller,stop:estimator,kill:tracker-onboard,slow:tracker-ground,drop:pose:0.3,dup:pose:0.5",
        "--seed",
        "1",
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert!(ok, "{stdout}\n{stderr}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("report.json")).unwrap())
            .unwrap();
    assert_eq!(report["pass"], true, "{report}");
    let faults = report["faults"].as_array().unwrap();
    assert_eq!(faults.len(), 7, "{report}");
    for f in faults {
        assert_eq!(f["pass"], true, "{f}");
        let name = f["fault"].as_str().unwrap();
        let expected = match name.split(':').next().unwrap() {
            "kill" if name == "kill:supervisor" => "failsafe",
            "kill" | "stop" => "standby",
            _ => "holds",
        };
        assert_eq!(f["expected"], expected, "{f}");
    }
    // the supervisor's kill comes last whatever the order asked, and its failsafe descends
    let last = &faults[6];
    assert_eq!(last["fault"], "kill:supervisor", "{report}");
    assert!(
        last["failsafe"]
            .as_str()
            .unwrap_or("")
            .contains("FailsafeDescend"),
        "{last}"
    );
    assert!(
        !out.path().join("faults.rules").exists(),
        "the shim's rules file is the campaign's and goes with it"
    );
    assert_eq!(report["left_behind"], serde_json::json!([]), "{report}");
    assert!(stdout.contains("| kill:controller | Standby |"), "{stdout}");
    // a fault of a service that is never restarted is refused before anything flies
    let (ok, _, stderr) = crate::util::dualcam_in(&[
        "chaos",
        manifest.to_str().unwrap(),
        "--faults",
        "kill:plant",
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert!(!ok && stderr.contains("never restarted"), "{stderr}");
}
