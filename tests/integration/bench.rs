//! `dualcam bench pipeline`, short: every mode and rate runs the real set and the report
//! holds what the issue asks for (percentiles, the lower bound, CPU per service, the
//! unthrottled rate, pinned against unpinned).

use crate::util::{bin, repo};

#[test]
fn bench_pipeline_runs_both_modes_and_reports_the_bound_and_the_headroom() {
    let out = tempfile::tempdir().unwrap();
    let run = std::process::Command::new(bin("dualcam"))
        .args([
            "bench",
            "pipeline",
            "--duration",
            "5",
            "--unthrottled-duration",
            "4",
            "--unthrottled-rate",
            "150",
            "--hops",
            "200",
            // SCHED_FIFO services would starve the tests running beside this one; the pinned
            // variant is checked by the unit test of the manifest it runs
            "--modes",
            "unpinned",
            "--out",
            out.path().to_str().unwrap(),
        ])
        .current_dir(repo())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("report.json")).unwrap())
            .unwrap();
    let hop = report["raw_hop_message_us"].as_f64().unwrap();
    assert!(hop > 0.0 && hop < 5000.0, "{report}");
    let runs = report["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2, "{report}");
    // SAFETY: geteuid has no preconditions.
    let root = unsafe { libc::geteuid() } == 0;
    for r in runs {
        let hz = r["camera_hz"].as_f64().unwrap();
        let secs = r["seconds"].as_f64().unwrap();
        let e2e = &r["latency_us"]["end-to-end"];
        let frames = e2e["count"].as_f64().unwrap();
        assert!(
            frames > 0.5 * hz * (secs - 2.0) && frames <= hz * secs + 5.0,
            "{frames} frames in {secs} s at {hz} Hz: {r}"
        );
        for (name, fps) in r["camera_fps"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| (x[0].as_str().unwrap(), x[1].as_f64().unwrap()))
        {
            assert!(
                fps > 0.6 * hz && fps < 1.1 * hz,
                "{name} {fps}/s at {hz} Hz"
            );
        }
        // the bound is built from measured parts and is of the median's order: a sum of
        // per-stage medians, not a strict bound (on a loaded machine it came out at 1.37 ×
        // the end-to-end p50 of a 4 s run; a bound in ns, or summing p99s, would be far off)
        let bound = r["lower_bound_us"].as_f64().unwrap();
        let p50 = e2e["p50"].as_f64().unwrap();
        assert!(
            bound > 4.0 * hop && bound < 4.0 * p50 && bound > 0.2 * p50,
            "bound {bound} p50 {p50}"
        );
        let services = r["services"].as_array().unwrap();
        assert_eq!(services.len(), 8);
        for s in services {
            let name = s["name"].as_str().unwrap();
            assert!(s["cpu_share"].as_f64().unwrap() > 0.0, "{name}: {s}");
            if name != "plant" {
                assert!(s["compute_p50_us"].as_f64().unwrap() > 0.0, "{name}: {s}");
            }
            let pinned = r["mode"] == "pinned";
            assert_eq!(s["core"].as_i64().unwrap() >= 0, pinned, "{name}: {s}");
            if pinned && root {
                assert!(s["priority"].as_i64().unwrap() > 0, "{name}: {s}");
            }
        }
    }
    let md = std::fs::read_to_string(out.path().join("report.md")).unwrap();
    for want in [
        "goals: p99 ≤ 3 ms",
        "goal: ≥ 300 frames/s per camera",
        "| camera-ground |",
    ] {
        assert!(md.contains(want), "{want:?} missing from\n{md}");
    }
}

/// `dualcam bench ring`: three sets in one run (without a ring, with one, without again),
/// each measured from its own latency log; the ring's set reports the recorder's memory and
/// what the ring held. The figures' sizes are the bench's to print, not this test's: it checks
/// that each set was measured and the report is whole.
#[test]
fn bench_ring_measures_the_loop_with_and_without_a_ring_in_one_run() {
    let _heavy = crate::util::heavy();
    let runs = tempfile::tempdir().unwrap();
    let (ok, out, err) = crate::util::dualcam_in(&[
        "bench",
        "ring",
        "--ring",
        "2",
        "--seconds",
        "3",
        "--json",
        "--runs",
        runs.path().to_str().unwrap(),
    ]);
    assert!(ok, "{out}\n{err}");
    let line = out
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .expect("a report");
    let r: serde_json::Value = serde_json::from_str(line).unwrap();
    let phases = r["phases"].as_array().unwrap();
    let names: Vec<&str> = phases.iter().map(|p| p["name"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        ["without ring", "with ring", "without ring again"],
        "{r}"
    );
    for p in phases {
        // 3 s at 30 Hz, whole one-second intervals only
        assert!(p["e2e"]["count"].as_u64().unwrap() >= 30, "{p}");
        assert!(p["e2e"]["p50"].as_f64().unwrap() > 0.0, "{p}");
    }
    // three different runs, and only the second had a recorder
    let dirs: std::collections::BTreeSet<&str> = phases
        .iter()
        .map(|p| p["run_dir"].as_str().unwrap())
        .collect();
    assert_eq!(dirs.len(), 3, "{r}");
    assert!(phases[0]["recorder_rss_mb"].is_null() && phases[2]["recorder_rss_mb"].is_null());
    assert!(phases[1]["recorder_rss_mb"].as_f64().unwrap() > 1.0, "{r}");
    assert!(
        std::path::Path::new(phases[1]["run_dir"].as_str().unwrap())
            .join("ring.json")
            .is_file()
    );
    assert!(r["ring_held_max_mb"].as_f64().unwrap() > 0.0, "{r}");
    assert!(r["ring_missed"].as_u64().is_some(), "{r}");
    for k in ["p50_ratio", "p99_ratio"] {
        assert!(r[k].as_f64().unwrap().is_finite(), "{r}");
    }
    // one pair: its ratio is the report's; the baselines' spread is a ratio of at least 1
    assert_eq!(r["pair_ratios"][0][0], r["p50_ratio"], "{r}");
    for k in 0..2 {
        assert!(r["baseline_spread"][k].as_f64().unwrap() >= 1.0, "{r}");
    }
}

/// The robot guide's commands (docs/robot.md), short: the marsupial flight and its bench fly
/// the robot, land on it and say so. Lock-step (the same figures on any machine); it takes
/// the heavy lock only to leave the live tests their cores.
#[test]
fn the_robot_guides_flight_and_bench_land_on_the_driving_robot() {
    let _heavy = crate::util::heavy();
    let out = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        let r = std::process::Command::new(bin("dualcam"))
            .args(args)
            .current_dir(repo())
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&r.stdout).into_owned();
        assert!(
            r.status.success(),
            "{args:?}: {stdout}\n{}",
            String::from_utf8_lossy(&r.stderr)
        );
        stdout
    };
    let dir = out.path().to_str().unwrap();
    let sim = run(&["sim", "--scenario", "marsupial", "--out", dir]);
    assert!(
        sim.contains("robot: drove") && sim.contains("touched down on the platform"),
        "{sim}"
    );
    assert!(out.path().join("marsupial.csv").exists());
    let report = out.path().join("r.md");
    let bench = run(&[
        "bench",
        "marsupial",
        "--seeds",
        "1",
        "--speeds",
        "0.3",
        "--report",
        report.to_str().unwrap(),
    ]);
    let md = std::fs::read_to_string(&report).unwrap();
    assert_eq!(md, bench, "the report is what was printed");
    for row in ["| still (baseline) |", "| 0.3 m/s |"] {
        let line = md
            .lines()
            .find(|l| l.starts_with(row))
            .unwrap_or_else(|| panic!("{md}"));
        // landed 1, failed 0
        assert!(line.contains("| 1 / 0, "), "{line}");
    }
    assert!(
        md.contains("within 5.0 cm of its centre at 0.3 m/s: met")
            && md.contains("at 0.6 m/s: not flown"),
        "{md}"
    );
}
