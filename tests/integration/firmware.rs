//! Betaflight's own firmware in the loop (`deploy/sim-betaflight.toml`, issue 24): the camera
//! loop flies the hover through the SITL's PID loop and mixer, armed over AUX1 by the
//! transmitter's arm sequence, with the channels the firmware reads (MSP) equal to those sent;
//! and the firmware fails safe when the transmitter is killed. One set, run once: the SITL
//! binds fixed ports (one per machine), and it is heavy.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use dualcam_controller::mission::StepKind;
use dualcam_ipc::{ControllerState, FcStatus, PlantState, names};
use dualcam_runtime::child::ChildGuard;
use dualcam_runtime::{EventSubscriber, IpcArgs, Qos, now_ns, open_subscriber};
use iceoryx2::prelude::*;

use crate::util::{
    dualcam_in, heavy, hover_error, ipc_of_run, pid_of, ready_count, repo, start_set_within,
    wait_for_hover, wait_until,
};

/// The summary line (the last JSON line) of a service's log in run `dir`.
fn summary_of(dir: &std::path::Path, service: &str) -> serde_json::Value {
    let log = std::fs::read_to_string(dir.join(format!("logs/{service}.log"))).unwrap();
    log.lines()
        .rev()
        .find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .unwrap_or_else(|| panic!("no summary in {service}'s log:\n{log}"))
}

/// The ends of the logs that tell why a firmware does not arm.
fn log_tails(dir: &std::path::Path) -> String {
    let mut out = String::new();
    for f in [
        "logs/fc.log",
        "logs/transmitter.log",
        "betaflight/sitl.log",
        "events.log",
    ] {
        let text = std::fs::read_to_string(dir.join(f)).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        out += &format!(
            "--- {f}\n{}\n",
            lines[lines.len().saturating_sub(15)..].join("\n")
        );
    }
    out
}

/// The SITL, built by deploy/betaflight.sh.
fn sitl_present() {
    let sitl = repo().join("target/betaflight/betaflight_SITL.elf");
    assert!(
        sitl.is_file(),
        "{} is missing: build the Betaflight SITL with deploy/betaflight.sh (deploy/setup.sh \
         runs it)",
        sitl.display()
    );
}

/// Starts the shipped `manifest` with a transmitter that stays dead once killed (the set
/// goes on: the firmware's own failsafe is measured); returns the supervisor, the run's
/// directory and the directory of runs (kept when the test fails, removed at its end).
fn start_firmware_set(manifest: &str) -> (ChildGuard, PathBuf, PathBuf) {
    sitl_present();
    let runs = tempfile::tempdir().unwrap().keep();
    eprintln!("firmware test runs in {}", runs.display());
    let shipped = std::fs::read_to_string(repo().join(manifest)).unwrap();
    let text = shipped.replacen(
        "restart = \"always\"",
        "restart = \"never\"\ncritical = false",
        1,
    );
    assert_ne!(
        text, shipped,
        "the transmitter's restart policy was not replaced"
    );
    // the firmware's boot: a SITL whose clock stands still is started again, up to 5 times
    let (up, dir) = start_set_within(&runs, &text, "plant", Duration::from_secs(130));
    (up, dir, runs)
}

/// A node of the run's world and its `fc/status` subscriber (the node first: it must
/// outlive the subscriber).
fn fc_status_of(ipc: &IpcArgs) -> (Node<ipc::Service>, EventSubscriber<FcStatus>) {
    let node = NodeBuilder::new()
        .config(&ipc.config().unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let status =
        open_subscriber::<FcStatus>(&node, &ipc.deployment, names::FC_STATUS, Qos::LATEST, None)
            .unwrap();
    (node, status)
}

/// `dualcam tx --run DIR status`, parsed.
fn tx_status(dir: &Path) -> serde_json::Value {
    let out = crate::util::dualcam_stdout(&["tx", "--run", dir.to_str().unwrap(), "status"]);
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("{e}: {out}"))
}

/// Waits until the firmware reads armed (over AUX1, by the arm sequence), not in failsafe.
fn wait_armed(status: &EventSubscriber<FcStatus>, dir: &Path) -> FcStatus {
    let mut fc = FcStatus::default();
    let t0 = Instant::now();
    while fc.armed == 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(90),
            "the firmware did not arm in 90 s; last status {fc:?}\n{}",
            log_tails(dir)
        );
        std::thread::sleep(Duration::from_millis(20));
        status.drain(|s| fc = *s);
    }
    assert_eq!(fc.failsafe, 0);
    fc
}

/// SIGKILL of the transmitter to the firmware's failsafe and its disarm, read back over MSP
/// (s).
fn kill_transmitter_and_time_the_failsafe(
    dir: &Path,
    status: &EventSubscriber<FcStatus>,
) -> (f64, f64) {
    let tx = pid_of(dir, "transmitter").unwrap();
    let killed_ns = now_ns();
    // SAFETY: kill(2) on a process of the set.
    assert_eq!(unsafe { libc::kill(tx as i32, libc::SIGKILL) }, 0);
    let (mut failsafe_s, mut disarmed_s) = (None, None);
    wait_until(Duration::from_secs(10), "the firmware's failsafe", || {
        status.drain(|s| {
            let after = s.stamp_ns.saturating_sub(killed_ns) as f64 * 1e-9;
            if s.stamp_ns > killed_ns && s.failsafe == 1 && failsafe_s.is_none() {
                failsafe_s = Some(after);
            }
            if s.stamp_ns > killed_ns && s.armed == 0 && disarmed_s.is_none() {
                disarmed_s = Some(after);
            }
        });
        failsafe_s.is_some() && disarmed_s.is_some()
    });
    (failsafe_s.unwrap(), disarmed_s.unwrap())
}

/// The hover's error from (0, 0, 1) over `secs` of truth: (mean, max), m.
fn hover_over(truth: &EventSubscriber<PlantState>, secs: u64) -> (f64, f64) {
    let (mut errors, t0) = (Vec::new(), Instant::now());
    while t0.elapsed() < Duration::from_secs(secs) {
        truth.drain(|s| errors.push(hover_error(s)));
        std::thread::sleep(Duration::from_millis(20));
    }
    // the subscriber's buffer keeps the newest few of the 960 Hz truth between polls
    assert!(
        errors.len() as u64 > 40 * secs,
        "{} truth samples in {secs} s",
        errors.len()
    );
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    (mean, errors.iter().copied().fold(0.0, f64::max))
}

/// Waits for the climb to the hover, then measures it for `secs` against (0, 0, 1): within
/// 10 cm throughout. Returns the truth's subscriber.
fn climb_and_hover(
    node: &Node<ipc::Service>,
    ipc: &IpcArgs,
    dir: &Path,
    secs: u64,
    link: &str,
) -> EventSubscriber<PlantState> {
    wait_for_hover(ipc, Duration::from_secs(90));
    let truth =
        open_subscriber::<PlantState>(node, &ipc.deployment, names::PLANT, Qos::STREAM, None)
            .unwrap();
    let (mean, max) = hover_over(&truth, secs);
    eprintln!(
        "hover through Betaflight over {link}: error mean {:.2} cm, max {:.2} cm",
        mean * 100.0,
        max * 100.0
    );
    assert!(
        max < 0.10,
        "the hover over {link} strayed {max:.3} m from (0, 0, 1)\n{}",
        log_tails(dir)
    );
    truth
}

#[test]
fn the_loop_flies_through_betaflight_and_the_firmware_fails_safe_when_the_transmitter_dies() {
    let _heavy = heavy();
    let (mut up, dir, runs) = start_firmware_set("deploy/sim-betaflight.toml");
    let ipc = ipc_of_run(&dir);
    let (node, status) = fc_status_of(&ipc);
    let mut fc = wait_armed(&status, &dir);
    let read = |fc: &mut FcStatus| status.drain(|s| *fc = *s);

    // the climb through the firmware, then the hover measured for 10 s
    let truth = climb_and_hover(&node, &ipc, &dir, 10, "the RC input");
    read(&mut fc);
    assert_eq!(fc.armed, 1, "the firmware disarmed in the hover");
    // the channels it reads: AUX1 high (armed), AUX2 low (angle), AUX3 low (no failsafe)
    assert_eq!(fc.rc[4..7], [2000, 1000, 1000], "{:?}", fc.rc);
    // `dualcam tx status` shows the firmware beside the transmitter
    let tx = tx_status(&dir);
    let f = &tx["flight_controller"];
    assert_eq!(f["armed"], true, "{tx}");
    assert_eq!(f["failsafe"], false, "{tx}");
    assert_eq!(f["rc"][4], 2000, "{tx}");
    assert_eq!(tx["armed"], true, "{tx}");

    // the transmitter restarted in flight (`dualcam restart`): the firmware rides out the
    // gap, the new transmitter finds it armed and flies on, never a switch-off frame
    let before = ready_count(&dir, "transmitter");
    let (ok, out, err) = dualcam_in(&["restart", "transmitter", "--run", dir.to_str().unwrap()]);
    assert!(ok, "{out}\n{err}");
    wait_until(Duration::from_secs(20), "the transmitter back", || {
        ready_count(&dir, "transmitter") > before
    });
    let (mut worst, t0) = (0.0f64, Instant::now());
    while t0.elapsed() < Duration::from_secs(4) {
        truth.drain(|s| worst = worst.max(hover_error(s)));
        status.drain(|s| {
            assert_eq!(
                s.armed, 1,
                "the firmware disarmed across the restart: {s:?}"
            );
        });
        std::thread::sleep(Duration::from_millis(20));
    }
    eprintln!(
        "transmitter restarted in flight: hover error max {:.2} cm",
        worst * 100.0
    );
    assert!(
        worst < 0.10,
        "the hover strayed {worst:.3} m across the transmitter's restart\n{}",
        log_tails(&dir)
    );

    // the transmitter dies: the firmware's failsafe, read back over MSP
    let (failsafe_s, disarmed_s) = kill_transmitter_and_time_the_failsafe(&dir, &status);
    eprintln!(
        "transmitter SIGKILL → firmware failsafe {:.0} ms, disarmed {:.0} ms (sitl-rc link, \
         read back at 20 Hz)",
        failsafe_s * 1e3,
        disarmed_s * 1e3
    );
    // the SITL's RC input never reports a lost link: the bridge's gate, as a receiver, raises
    // the FAILSAFE switch after 500 ms of silence (what the firmware takes with a receiver
    // that stops: failsafe_delay after its last frame), and the firmware acts at once
    // (STAGE2, DROP); read back every 50 ms. From the kill, not from the last packet: a
    // transmitter that a loaded core held back sent its last one earlier (0.484 s seen)
    assert!(
        (0.4..1.1).contains(&failsafe_s),
        "failsafe after {failsafe_s:.3} s"
    );
    assert!(disarmed_s < 1.2, "disarmed after {disarmed_s:.3} s");

    // the test's own ports go before the set does (it removes its world at the end)
    drop((truth, status, node));
    let (code, killed) = up.stop(Duration::from_secs(30)).unwrap();
    assert!(!killed && code.success(), "dualcam up: {code:?}");
    let s = summary_of(&dir, "fc");
    eprintln!("fc summary: {s}");
    assert_eq!(s["arms"], 1, "{s}");
    // once: the kill's, never a false one in the hover
    assert_eq!(s["failsafe_entries"], 1, "{s}");
    // every read-back of the firmware's channels equals a packet just sent
    assert!(s["rc_readback_matched"].as_u64() > Some(100), "{s}");
    assert_eq!(s["rc_readback_unmatched"], 0, "{s}");
    assert_eq!(s["rc_malformed"], 0, "{s}");
    assert_eq!(s["rc_losses"], 1, "{s}");
    let t = summary_of(&dir, "controller");
    assert!(t["commands"].as_u64() > Some(300), "{t}");
    std::fs::remove_dir_all(&runs).unwrap();
}

/// The MSP link (`deploy/sim-betaflight-msp.toml`): MSP_SET_RAW_RC over the firmware's UART2,
/// its receiver MSP. It arms through the arm sequence, hovers, the firmware reads the channels
/// sent, and it fails safe by itself when the transmitter dies (no gate: the firmware's own
/// 150 ms and failsafe_delay).
#[test]
fn the_msp_link_arms_the_firmware_hovers_and_it_fails_safe_by_itself() {
    let _heavy = heavy();
    let (mut up, dir, runs) = start_firmware_set("deploy/sim-betaflight-msp.toml");
    let ipc = ipc_of_run(&dir);
    let (node, status) = fc_status_of(&ipc);
    wait_armed(&status, &dir);
    // the hover over this link (its frames queued behind the firmware's 100 Hz serial task,
    // 0.6 s late, until dualcam-fc set serial_update_rate_hz: it did not hover then)
    climb_and_hover(&node, &ipc, &dir, 5, "MSP");
    let tx = tx_status(&dir);
    let f = &tx["flight_controller"];
    assert_eq!(f["source"], "msp", "{tx}");
    assert_eq!(f["armed"], true, "{tx}");
    // the channels the firmware reads are the MSP frames': AUX1 high, AUX2 and AUX3 low
    let rc: Vec<u64> = f["rc"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert_eq!(rc[4..7], [2000, 1000, 1000], "{tx}");

    let (failsafe_s, disarmed_s) = kill_transmitter_and_time_the_failsafe(&dir, &status);
    eprintln!(
        "transmitter SIGKILL → firmware failsafe {:.0} ms, disarmed {:.0} ms (MSP link, read \
         back at 20 Hz)",
        failsafe_s * 1e3,
        disarmed_s * 1e3
    );
    // the firmware's own failsafe_delay (0.5 s) after the last frame, read back every 50 ms
    // (before serial_update_rate_hz was set, 0.58 to 2.13 s: the queued frames flew on)
    assert!(
        (0.4..1.1).contains(&failsafe_s),
        "failsafe after {failsafe_s:.3} s"
    );
    assert!(disarmed_s < 1.1, "disarmed after {disarmed_s:.3} s");
    // the test's own ports go before the set does (it removes its world at the end)
    drop((status, node));
    let (code, killed) = up.stop(Duration::from_secs(30)).unwrap();
    assert!(!killed && code.success(), "dualcam up: {code:?}");
    let s = summary_of(&dir, "fc");
    eprintln!("fc summary: {s}");
    assert_eq!(s["arms"], 1, "{s}");
    assert_eq!(s["failsafe_entries"], 1, "{s}");
    // nothing reached the firmware's UDP RC input: its receiver stayed MSP
    assert_eq!(s["rc_forwarded"], 0, "{s}");
    std::fs::remove_dir_all(&runs).unwrap();
}

/// Acro through the firmware (`deploy/sim-betaflight-acro.toml`): the sticks carry body rates
/// (AUX2 high) and the camera loop flies the live set's whole mission through Betaflight's rate
/// loop and mixer: every step in order (none cut short by its timeout), the vehicle near its
/// set-point throughout, landed at the end, with the pose error and the latency in the run's
/// summary.
#[test]
fn acro_set_points_fly_the_whole_mission_through_betaflight() {
    let _heavy = heavy();
    let (mut up, dir, runs) = start_firmware_set("deploy/sim-betaflight-acro.toml");
    let ipc = ipc_of_run(&dir);
    let (node, status) = fc_status_of(&ipc);
    let mut fc = wait_armed(&status, &dir);
    let truth =
        open_subscriber::<PlantState>(&node, &ipc.deployment, names::PLANT, Qos::STREAM, None)
            .unwrap();
    let state = open_subscriber::<ControllerState>(
        &node,
        &ipc.deployment,
        names::CONTROLLER_STATE,
        Qos::LATEST,
        None,
    )
    .unwrap();
    let mission =
        dualcam_controller::mission::Mission::load(&repo().join("deploy/missions/sim.toml"))
            .unwrap();
    let steps = mission.steps.len() as u32;
    // the step flown, the set-point and how far the truth is from it, per step
    let (mut visited, mut worst) = (Vec::<u32>::new(), vec![0.0f64; steps as usize + 1]);
    let (mut sp, mut last) = (None::<ControllerState>, None::<PlantState>);
    let mut acro_seen = false;
    let t0 = Instant::now();
    while visited.last() != Some(&steps) {
        assert!(
            t0.elapsed() < Duration::from_secs(150),
            "the mission did not end in 150 s: steps {visited:?}\n{}",
            log_tails(&dir)
        );
        state.drain(|s| {
            if visited.last() != Some(&s.mission_step) {
                visited.push(s.mission_step);
            }
            sp = Some(*s);
        });
        truth.drain(|s| last = Some(*s));
        if let (Some(c), Some(t)) = (sp, last) {
            let e = ((0..3).map(|i| (t.position[i] - c.setpoint[i]).powi(2))).sum::<f64>();
            // while the firmware flies the law's steps (the take-off's set-point rises
            // before the arming; the landing's aims below the stand; done, nothing flies)
            let k = c.mission_step as usize;
            let flying = fc.armed == 1
                && mission
                    .steps
                    .get(k)
                    .is_some_and(|s| s.kind != StepKind::Land && k > 0);
            if flying {
                worst[k] = worst[k].max(e.sqrt());
            }
        }
        status.drain(|s| {
            fc = *s;
            // AUX2 high while the law flies: acro
            acro_seen |= s.armed == 1 && s.rc[5] == 2000;
        });
        std::thread::sleep(Duration::from_millis(20));
    }
    eprintln!(
        "acro through Betaflight: mission steps {visited:?} in {:.1} s; worst distance from \
         the set-point per step (cm): {:?}",
        t0.elapsed().as_secs_f64(),
        worst
            .iter()
            .map(|w| (w * 1000.0).round() / 10.0)
            .collect::<Vec<_>>()
    );
    assert_eq!(
        visited,
        (0..=steps).collect::<Vec<_>>(),
        "a step was skipped (a move's timeout sends the mission to its landing)\n{}",
        log_tails(&dir)
    );
    assert!(
        acro_seen,
        "the firmware never read AUX2 high (acro): {fc:?}"
    );
    // the hovers held within 10 cm; a move's set-point ramps ahead of the vehicle, which
    // may lag it by the move's length (at most 0.2 m here) but never strays beyond
    for (k, step) in mission.steps.iter().enumerate().skip(1) {
        let bound = match step.kind {
            StepKind::Hover { .. } => 0.10,
            StepKind::Land => continue,
            _ => 0.30,
        };
        assert!(
            worst[k] < bound,
            "step {k} ({:?}): the vehicle strayed {:.3} m from its set-point\n{}",
            step.kind,
            worst[k],
            log_tails(&dir)
        );
    }
    // landed on the stand (0.8 m); done, the law gives no set-point: AUX2 low (angle, level)
    std::thread::sleep(Duration::from_millis(500));
    truth.drain(|s| last = Some(*s));
    let z = last.unwrap().position[2];
    assert!((0.75..0.85).contains(&z), "ended at z = {z:.3} m");
    status.drain(|s| fc = *s);
    assert_eq!((fc.rc[4], fc.rc[5]), (2000, 1000), "{fc:?}");

    // the test's own ports go before the set does (it removes its world at the end)
    drop((truth, state, status, node));
    let (code, killed) = up.stop(Duration::from_secs(30)).unwrap();
    assert!(!killed && code.success(), "dualcam up: {code:?}");
    let summary = crate::util::run_summary(&dir);
    let e2e = &summary["latency_us"]["end-to-end"];
    eprintln!(
        "summary: pose error mean {} cm max {} cm over {} poses; end-to-end latency {e2e}",
        summary["tracking_error_cm_mean"],
        summary["tracking_error_cm_max"],
        summary["poses_compared"]
    );
    assert!(summary["poses_compared"].as_u64() > Some(300), "{summary}");
    assert!(
        summary["tracking_error_cm_max"].as_f64() < Some(2.0),
        "{summary}"
    );
    assert!(e2e["count"].as_u64() > Some(300), "{summary}");
    let s = summary_of(&dir, "fc");
    assert_eq!(s["rc_readback_unmatched"], 0, "{s}");
    assert_eq!(s["failsafe_entries"], 0, "{s}");
    std::fs::remove_dir_all(&runs).unwrap();
}
