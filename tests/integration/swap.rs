//! Hot swap of the flying controller through `dualcam swap`: twenty swaps in a row (PD ↔
//! backstepping ↔ feedback linearisation) during a live sim hover with every pose answered
//! by exactly one transmitted command, and swaps that must abort (no start, no heartbeat,
//! divergence) leaving the old generation flying.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::Duration;

use crate::util::{Collector, assert_consecutive, bin, ipc_of_run, repo, start_set};

/// `dualcam swap … --json --run DIR`: exit code, the report (when printed) and stderr.
pub(crate) fn swap(dir: &Path, args: &[&str]) -> (Option<i32>, serde_json::Value, String) {
    let mut all = vec!["swap"];
    all.extend_from_slice(args);
    all.extend(["--json", "--run", dir.to_str().unwrap()]);
    let out = std::process::Command::new(bin("dualcam"))
        .args(&all)
        .current_dir(repo())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let report = stdout
        .lines()
        .last()
        .and_then(|l| serde_json::from_str(l).ok())
        .unwrap_or(serde_json::Value::Null);
    (
        out.status.code(),
        report,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

pub(crate) fn hover_set() -> String {
    std::fs::read_to_string(repo().join("deploy/sim.toml"))
        .unwrap()
        .replace("deploy/missions/sim.toml", "deploy/missions/hover.toml")
}

/// The bumpless bound: |u_new − u_old| on the switch frame (the same pose), per channel, for
/// a swap between different control laws (u1 m/s², u2..u4 the normalised torques). A swap
/// to the same law must not bump at all.
const BUMPLESS: [f64; 4] = [0.5, 4.0, 4.0, 1.0];

#[test]
fn twenty_swaps_in_flight_answer_every_pose_exactly_once_and_stay_bumpless() {
    let _heavy = crate::util::heavy();
    let runs = tempfile::tempdir().unwrap();
    let (mut up, dir) = start_set(runs.path(), &hover_set(), "plant");
    let collector = Collector::start(ipc_of_run(&dir));
    // climb to the hover first
    crate::util::wait_for_hover(&ipc_of_run(&dir), Duration::from_secs(60));
    collector.watch.store(true, Ordering::Relaxed);
    // the set starts with backstepping; every pair of laws is crossed both ways, and a
    // same-law swap comes in between
    let kinds = [
        "pd",
        "backstepping",
        "feedback-linearising",
        "pd",
        "pd",
        "feedback-linearising",
        "backstepping",
        "backstepping",
    ];
    let mut reports = Vec::new();
    let mut kind_of_gen: BTreeMap<u64, &str> = BTreeMap::new();
    kind_of_gen.insert(1, "backstepping");
    // a new generation that misses a deadline in shadow is aborted, the old one flying on:
    // the swap policy's safety, which a loaded machine can trigger (seen with a core kept
    // busy). Such a swap is tried again, three times in the whole run at most; any other
    // failure fails the test
    let (mut aborted, mut next_gen, mut shadow_misses) = (0u64, 2u64, 0u64);
    let mut i = 0;
    while i < 20 {
        let kind = kinds[i % kinds.len()];
        let (code, r, err) = swap(&dir, &["--controller", kind]);
        let missed_in_shadow = r["ok"] == false
            && r["message"]
                .as_str()
                .is_some_and(|m| m.contains("deadline(s) in shadow") && m.contains("keeps flying"));
        if code != Some(0) && missed_in_shadow && aborted < 3 {
            eprintln!("swap {i} to {kind} aborted (tried again): {}", r["message"]);
            // "… missed N deadline(s) in shadow …"
            shadow_misses += r["message"]
                .as_str()
                .and_then(|m| {
                    m.split(" missed ")
                        .nth(1)?
                        .split(' ')
                        .next()?
                        .parse::<u64>()
                        .ok()
                })
                .unwrap_or_else(|| panic!("no count of misses in {r}"));
            assert_eq!(r["new_generation"], next_gen, "{r}");
            aborted += 1;
            next_gen += 1;
            continue;
        }
        if code != Some(0) {
            let log = |f: &str| std::fs::read_to_string(dir.join(f)).unwrap_or_default();
            let tail = |t: String| t.lines().rev().take(40).collect::<Vec<_>>().join("\n");
            panic!(
                "swap {i} to {kind}: {r}\n{err}\nevents (newest first):\n{}\ntransmitter log (newest first):\n{}",
                tail(log("events.log")),
                tail(log("logs/transmitter.log"))
            );
        }
        assert_eq!(r["ok"], true, "{r}");
        assert_eq!(r["new_generation"], next_gen, "{r}");
        kind_of_gen.insert(next_gen, kind);
        reports.push(r);
        next_gen += 1;
        i += 1;
    }
    std::thread::sleep(Duration::from_secs(1));
    let seen = collector.finish();
    let (st, _) = up.stop(Duration::from_secs(20)).unwrap();
    assert!(st.success());
    let summary = crate::util::run_summary(&dir);

    let first = reports[0]["switch_seq"].as_u64().unwrap();
    let last = reports[19]["switch_seq"].as_u64().unwrap();
    // every valid pose from a second before the first switch to the last switch was
    // answered by exactly one transmitted command, none missing between
    crate::util::assert_flown_once_between(&seen, first, last);
    // nothing transmitted twice anywhere
    for (q, v) in &seen.emitted {
        assert_eq!(v.len(), 1, "seq {q} transmitted {} times", v.len());
    }
    // every switch is exact, and no command of a swap came late (a missed cycle)
    let mut worst_latency_ms: f64 = 0.0;
    let mut worst_jump = [0.0f64; 4];
    for r in &reports {
        let (old, new, s) = (
            r["old_generation"].as_u64().unwrap() as u32,
            r["new_generation"].as_u64().unwrap() as u32,
            r["switch_seq"].as_u64().unwrap(),
        );
        assert_eq!(seen.emitted[&(s - 1)][0].generation, old, "{r}");
        assert_eq!(seen.emitted[&s][0].generation, new, "{r}");
        for q in s - 15..s + 15 {
            if let Some(a) = seen.emitted.get(&q) {
                let ms = (a[0].trace.transmitted_ns - a[0].trace.capture_ns) as f64 * 1e-6;
                worst_latency_ms = worst_latency_ms.max(ms);
            }
        }
        // the bump: on the switch frame, the new law against the old on the same pose
        let (u_old, u_new) = (seen.cmds[&(old, s)], seen.cmds[&(new, s)]);
        let same = kind_of_gen[&u64::from(old)] == kind_of_gen[&u64::from(new)];
        for k in 0..4 {
            let jump = (u_new[k] - u_old[k]).abs();
            if same {
                assert!(
                    jump < 1e-9,
                    "same-law swap {old}→{new} bumps u{} by {jump}",
                    k + 1
                );
            } else {
                worst_jump[k] = worst_jump[k].max(jump);
                assert!(
                    jump <= BUMPLESS[k],
                    "swap {old}→{new} at seq {s}: u{} jumps {jump:.3} > {}",
                    k + 1,
                    BUMPLESS[k]
                );
            }
        }
    }
    eprintln!(
        "20 swaps between seq {first} and {last}: worst switch jump {worst_jump:?}, worst \
         capture→transmitted around a switch {worst_latency_ms:.2} ms, worst hover error {:.3} m",
        seen.worst
    );
    assert!(seen.worst < 0.15, "the vehicle strayed {:.3} m", seen.worst);
    // every pose was transmitted exactly once (above), so no swap dropped a command; a
    // watchdog actuation comes from a >100 ms stall of the whole loop, which a loaded 2-core
    // machine can cause (one busy-core run saw 2): reported, not asserted
    eprintln!("failsafe actuations during the swaps: {}", seen.failsafe);
    // the supervisor's record: 20 swaps done, the last generation flying, no deadline missed
    // by a controller or by the transmitter
    let svc = |name: &str| {
        summary["services"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["name"] == name)
            .unwrap()
            .clone()
    };
    let c = svc("controller");
    assert_eq!(c["swaps"], 20, "{c}");
    assert_eq!(c["swaps_aborted"], aborted, "{c}");
    assert_eq!(c["generation"], next_gen - 1, "{c}");
    // the controllers' own deadline (a pose at least every 100 ms) was never missed: every
    // new generation is checked in shadow (a miss aborts its swap, and all 20 were done),
    // and the last one flew to the end; the transmitter's tick misses depend on the load of
    // the machine (other tests run beside this one), so they are reported, not asserted
    // (an aborted generation's own misses, in shadow, count here too)
    assert!(c["deadline_misses"].as_u64() <= Some(shadow_misses), "{c}");
    eprintln!(
        "transmitter deadline misses over the run: {}",
        svc("transmitter")["deadline_misses"]
    );
    assert_eq!(
        summary["swaps"].as_array().unwrap().len() as u64,
        20 + aborted
    );
}

#[test]
fn swaps_that_cannot_start_or_diverge_abort_and_the_old_controller_keeps_flying() {
    let _heavy = crate::util::heavy();
    let runs = tempfile::tempdir().unwrap();
    let text = hover_set().replace("ready-timeout-ms = 10000", "ready-timeout-ms = 1500");
    let (mut up, dir) = start_set(runs.path(), &text, "plant");
    let collector = Collector::start(ipc_of_run(&dir));
    crate::util::wait_for_hover(&ipc_of_run(&dir), Duration::from_secs(60));
    collector.watch.store(true, Ordering::Relaxed);
    // a binary that exits at once
    let (code, r, err) = swap(&dir, &["--binary", "/bin/true"]);
    assert_eq!(code, Some(1), "{r}");
    assert!(err.contains("aborted") && err.contains("exited"), "{err}");
    assert!(err.contains("generation 1 keeps flying"), "{err}");
    // a binary that never sends a heartbeat
    let sleeper = runs.path().join("sleeper.sh");
    std::fs::write(&sleeper, "#!/bin/sh\nexec sleep 30\n").unwrap();
    std::fs::set_permissions(
        &sleeper,
        std::os::unix::fs::PermissionsExt::from_mode(0o755),
    )
    .unwrap();
    let (code, _, err) = swap(&dir, &["--binary", sleeper.to_str().unwrap()]);
    assert_eq!(code, Some(1));
    assert!(err.contains("sent no heartbeat within 1500 ms"), "{err}");
    // a successor whose commands differ from the active ones beyond the bound
    let (code, r, err) = swap(
        &dir,
        &[
            "--controller",
            "pd",
            "--max-divergence",
            "1e-6,1e-6,1e-6,1e-6",
        ],
    );
    assert_eq!(code, Some(1), "{r}");
    assert!(err.contains("diverged at seq"), "{err}");
    assert_eq!(r["switch_seq"], 0, "no switch happened: {r}");
    // refusals: not a controller, no such service, bad inputs (checked before sending)
    let bad = runs.path().join("bad.toml");
    std::fs::write(&bad, "controller = \"pd\"\n[pd]\nkp = -0.1\n").unwrap();
    let bad = bad.to_str().unwrap();
    let pd = "deploy/controllers/pd.toml";
    for (args, code, says) in [
        (vec!["estimator"], 1, "estimator is not a controller"),
        (vec!["nosuch"], 1, "no service \"nosuch\""),
        (vec!["--config", bad], 1, "bad.toml: pd.kp"),
        (
            vec!["--controller", "backstepping", "--config", pd],
            1,
            "disagree",
        ),
        (
            vec!["--binary", "/no/such/controller"],
            1,
            "/no/such/controller",
        ),
        (vec!["--max-divergence", "1,2,3"], 2, "give four"),
    ] {
        let (got, _, err) = swap(&dir, &args);
        assert_eq!(got, Some(code), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
    }
    // the old generation still flies, and nothing was lost meanwhile
    let out = crate::util::dualcam_stdout(&["status", "--run", dir.to_str().unwrap()]);
    let line = out.lines().find(|l| l.starts_with("controller ")).unwrap();
    assert!(line.split_whitespace().nth(2) == Some("1"), "{out}");
    // then a good swap from a config file: generation numbers are never reused
    let (code, r, err) = swap(&dir, &["--config", "deploy/controllers/pd.toml"]);
    assert_eq!(code, Some(0), "{r}\n{err}");
    assert_eq!(r["new_generation"], 5, "{r}");
    std::thread::sleep(Duration::from_millis(500));
    let seen = collector.finish();
    let (st, _) = up.stop(Duration::from_secs(20)).unwrap();
    assert!(st.success());
    let switch = r["switch_seq"].as_u64().unwrap();
    let sent: Vec<u64> = seen.emitted.keys().copied().filter(|q| *q > 60).collect();
    // the refused and aborted swaps took at least the sleeper's 1.5 s ready timeout and the
    // good one its 30 shadow frames: every frame of that span was transmitted
    assert!(sent.len() > 100, "{} commands", sent.len());
    assert_consecutive(&sent, "");
    for (q, a) in &seen.emitted {
        assert_eq!(a.len(), 1, "seq {q}");
        let want = if *q < switch { 1 } else { 5 };
        assert_eq!(a[0].generation, want, "seq {q} (switch at {switch})");
    }
    assert!(seen.worst < 0.15, "the vehicle strayed {:.3} m", seen.worst);
    let events = crate::util::events_of(&dir);
    let aborted = events
        .iter()
        .filter(|e| {
            matches!(
                e,
                dualcam_supervisor::events::Event::Swap {
                    phase: dualcam_supervisor::events::SwapPhase::Aborted,
                    ..
                }
            )
        })
        .count();
    assert_eq!(aborted, 3, "{events:?}");
}
