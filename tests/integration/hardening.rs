//! Faults that used to lose the vehicle (issue 23), on one live set: a transmitter killed
//! after a hot swap comes back flying the new generation, and a frame source that restarts
//! (its seq from 0 again) does not lock the controller out, and commands published by a
//! process the supervisor did not start are refused.

use std::time::Duration;

use dualcam_ipc::{ControlCommand, Trace, names};
use dualcam_runtime::{Qos, now_ns, open_publisher};
use dualcam_supervisor::events::Event;
use iceoryx2::prelude::*;

use crate::swap::{hover_set, swap};
use crate::util::{Beats, events_of, pid_of, ready_count, start_set, wait_for_hover, wait_until};

#[test]
fn a_killed_transmitter_resumes_the_swapped_generation_a_restarted_frame_source_keeps_commands_flowing_and_forged_commands_are_refused()
 {
    let runs = tempfile::tempdir().unwrap();
    // the plant (the frame source of the sim set) restarts like any other service here
    let text = hover_set().replace(
        "after = [\"camera-ground\", \"camera-onboard\"]\nrestart = \"never\"",
        "after = [\"camera-ground\", \"camera-onboard\"]\nrestart = \"always\"",
    );
    assert_ne!(
        text,
        hover_set(),
        "the plant's restart policy was not replaced"
    );
    let (mut up, dir) = start_set(runs.path(), &text, "plant");
    let ipc = crate::util::ipc_of_run(&dir);
    wait_for_hover(&ipc, Duration::from_secs(60));
    // generation 2 flies
    let (code, r, err) = swap(&dir, &["--controller", "backstepping"]);
    assert_eq!(code, Some(0), "{r}\n{err}");
    assert_eq!(r["new_generation"], 2, "{r}");
    let mut beats = Beats::of_run(&dir);
    // the transmitter dies in flight
    let before = ready_count(&dir, "transmitter");
    let old_tx = pid_of(&dir, "transmitter").unwrap();
    // SAFETY: kill(2) on a process of the set.
    assert_eq!(unsafe { libc::kill(old_tx as i32, libc::SIGKILL) }, 0);
    wait_until(Duration::from_secs(20), "the transmitter back", || {
        ready_count(&dir, "transmitter") > before
    });
    let tx = pid_of(&dir, "transmitter").unwrap();
    assert_ne!(tx, old_tx);
    // it forwards generation 2's commands (before: it came back at generation 1 and
    // forwarded nothing, and its watchdog never engaged)
    beats.wait_produced("transmitter", Some(tx), 45, Duration::from_secs(20));
    let log = std::fs::read_to_string(dir.join("logs/transmitter.log")).unwrap();
    assert!(log.contains("resuming a flight"), "{log}");
    // the frame source restarts: seq from 0 again
    let before = ready_count(&dir, "plant");
    let plant = pid_of(&dir, "plant").unwrap();
    // SAFETY: kill(2) on a process of the set.
    assert_eq!(unsafe { libc::kill(plant as i32, libc::SIGKILL) }, 0);
    wait_until(Duration::from_secs(20), "the plant back", || {
        ready_count(&dir, "plant") > before
    });
    // the same transmitter goes on forwarding: 45 more commands after the plant's restart
    // (before: every later command was `stale` and the vehicle was cut)
    let mut now = 0;
    wait_until(Duration::from_secs(5), "a transmitter heartbeat", || {
        now = beats.produced("transmitter", tx);
        now > 0
    });
    beats.wait_produced("transmitter", Some(tx), now + 45, Duration::from_secs(20));
    // a process the supervisor did not start (this test) publishes commands of the active
    // generation, with a far seq and a capture stamp of now: refused, and the real ones flow
    {
        let node = NodeBuilder::new()
            .config(&ipc.config().unwrap())
            .create::<ipc::Service>()
            .unwrap();
        let forger =
            open_publisher::<ControlCommand>(&node, &ipc.deployment, names::COMMAND, Qos::MULTI)
                .unwrap();
        for _ in 0..20 {
            let forged = ControlCommand {
                trace: Trace::new(1_000_000_000_000, now_ns()),
                generation: 2,
                valid: 1,
                u: [0.0, 0.0, 0.0, 0.0],
                ..Default::default()
            };
            forger.send_copy(forged).unwrap();
            std::thread::sleep(Duration::from_millis(10));
        }
        let now = beats.produced("transmitter", tx);
        beats.wait_produced("transmitter", Some(tx), now + 30, Duration::from_secs(20));
    }
    drop(beats);
    let (st, _) = up.stop(Duration::from_secs(30)).unwrap();
    assert!(st.success());
    let events = events_of(&dir);
    assert!(
        !events.iter().any(|e| matches!(e, Event::Hung { .. })),
        "{events:?}"
    );
    let summary = crate::util::run_summary(&dir);
    assert_eq!(summary["failed"], serde_json::Value::Null, "{summary}");
    let log = std::fs::read_to_string(dir.join("logs/transmitter.log")).unwrap();
    let last: serde_json::Value = log
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
        .unwrap();
    assert_eq!(last["active_generation"], 2, "{last}");
    // the frames in flight when the plant died may be stale once, no more
    assert!(last["stale"].as_u64().unwrap() < 10, "{last}");
    assert_eq!(last["refused_senders"], 20, "{last}");
}

#[test]
fn out_of_range_durations_are_refused_clearly_and_a_waiting_controller_ends_on_sigterm() {
    for args in [
        vec!["up", "--duration", "1e300", "--dry-run"],
        vec!["tx", "--timeout-s", "1e300", "status"],
        vec!["swap", "--timeout-s", "1e300"],
        vec!["up", "--duration", "NaN", "--dry-run"],
    ] {
        let (code, err) = crate::util::run_to_end("dualcam", &args);
        assert_eq!(code, Some(2), "{args:?}: {err}");
        assert!(err.contains("give a number of seconds"), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
    let (code, err) = crate::util::run_to_end(
        "dualcam-controller",
        &[
            "--restore-from",
            "1",
            "--restore-timeout-ms",
            "18446744073709551615",
        ],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("restore-timeout-ms"), "{err}");
    // a successor waiting for a state that never comes ends at SIGTERM, saying so
    let w = crate::util::TestWorld::new("restorewait");
    let mut c = w.spawn(
        "controller",
        "dualcam-controller",
        &[
            "--generation",
            "2",
            "--restore-from",
            "1",
            "--restore-timeout-ms",
            "600000",
            "--mission",
            crate::util::repo()
                .join("deploy/missions/hover.toml")
                .to_str()
                .unwrap(),
        ],
    );
    // its node is up (iceoryx2 handles SIGTERM from here): then it waits for the state
    w.wait(Duration::from_secs(30), "the controller's node", || {
        w.logs().contains("actor ready")
    });
    c.signal(libc::SIGTERM);
    let status = c
        .wait_timeout(Duration::from_secs(10))
        .expect("the waiting controller ends on SIGTERM");
    assert!(!status.success());
    assert!(
        w.logs()
            .contains("terminated while waiting for generation 1"),
        "{}",
        w.logs()
    );
}

#[test]
fn a_frozen_plant_whose_policy_is_never_is_not_respawned_and_the_set_stops_as_failed() {
    let runs = tempfile::tempdir().unwrap();
    let text = hover_set().replace(
        "heartbeat-deadline-ms = 1000",
        "heartbeat-deadline-ms = 400",
    );
    let (mut up, dir) = start_set(runs.path(), &text, "plant");
    let plant = pid_of(&dir, "plant").unwrap();
    // SAFETY: SIGSTOP to a process of the set: it stops beating
    assert_eq!(unsafe { libc::kill(plant as i32, libc::SIGSTOP) }, 0);
    let status = up
        .wait_timeout(Duration::from_secs(60))
        .expect("the set stops by itself");
    assert_eq!(status.code(), Some(1), "a failure");
    let events = events_of(&dir);
    assert!(
        events
            .iter()
            .any(|e| matches!(e, Event::Hung { service, .. } if service == "plant")),
        "{events:?}"
    );
    assert!(
        !events
            .iter()
            .any(|e| matches!(e, Event::Restart { service, .. } if service == "plant")),
        "restart = never, yet the plant was restarted: {events:?}"
    );
    let summary = crate::util::run_summary(&dir);
    assert!(
        summary["failed"]
            .as_str()
            .is_some_and(|f| f.contains("plant is down: it hung")),
        "{summary}"
    );
    assert_eq!(summary["stopped_by"], "failure");
    // the controllers went first and the transmitter's failsafe ran before the rest stopped
    assert!(
        events.iter().any(|e| matches!(e, Event::Failsafe { .. })),
        "{events:?}"
    );
}
