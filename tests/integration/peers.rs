//! `dualcam bench peers`, short: the synthetic pipeline runs on dualcam's runtime and raw
//! iceoryx2 at the trigger rate and unthrottled, every message of it arrives, the hops add
//! up to less than the whole path, and the CPU of every stage is counted. The dora-rs side
//! runs when `deploy/peers.sh` has installed it (a fresh clone's tests do not build dora).

use crate::util::{bin, dualcam_in, heavy, repo};

/// A short run of `runtimes` (3 s at 50 Hz and 1 s unthrottled, each work), its report.
fn report_of(runtimes: &str, extra: &[&str]) -> serde_json::Value {
    let out = tempfile::tempdir().unwrap();
    let mut all: Vec<&str> = vec!["bench", "peers", "--runtimes", runtimes];
    all.extend_from_slice(&[
        "--duration",
        "3",
        "--unthrottled-duration",
        "1",
        "--rate",
        "50",
        "--rounds",
        "1",
        "--settle",
        "0.5",
    ]);
    all.extend_from_slice(extra);
    all.extend_from_slice(&["--out", out.path().to_str().unwrap()]);
    let (ok, stdout, stderr) = dualcam_in(&all);
    assert!(ok, "dualcam {all:?}:\n{stdout}\n{stderr}");
    assert!(stdout.contains("Ratios to dualcam"), "{stdout}");
    serde_json::from_str(&std::fs::read_to_string(out.path().join("report.json")).unwrap()).unwrap()
}

/// The checks every runtime's row must pass: all messages through, hops below the whole,
/// CPU counted for every stage, the unthrottled loop faster than the trigger.
fn check_rows(report: &serde_json::Value, runtimes: &[&str], rate: f64, secs: f64) {
    let sections = report["sections"].as_array().unwrap();
    assert_eq!(
        sections.len(),
        4,
        "fixed and no work, at the rate and unthrottled: {report}"
    );
    for section in sections {
        let label = section["pace"].as_str().unwrap();
        let work = section["work"].as_str().unwrap();
        let rows = section["rows"].as_array().unwrap();
        let names: Vec<&str> = rows
            .iter()
            .map(|r| r["runtime"].as_str().unwrap())
            .collect();
        assert_eq!(names, runtimes, "{label}");
        for r in rows {
            let what = format!("{label}, work {work}, {}", r["runtime"]);
            let (sent, received) = (r["sent"].as_u64().unwrap(), r["received"].as_u64().unwrap());
            assert_eq!(sent, received, "{what}: messages lost: {r}");
            assert_eq!(r["lost"].as_u64().unwrap(), 0, "{what}: {r}");
            let lat = &r["latency_us"];
            let e2e = &lat["end to end"];
            let count = e2e["count"].as_f64().unwrap();
            let hops: f64 = [
                "camera→tracker",
                "tracker→pose",
                "pose→control",
                "control→actuate",
            ]
            .iter()
            .map(|h| {
                let p50 = lat[h]["p50"].as_f64().unwrap();
                assert!(p50 > 0.0 && p50 < 20_000.0, "{what} {h}: {p50} µs");
                assert_eq!(lat[h]["count"].as_f64().unwrap(), count, "{what} {h}");
                p50
            })
            .sum();
            // end to end also holds the camera's writing and the stages' work (without work,
            // only the stamping: a median of sums against a sum of medians)
            let floor = if work == "fixed" { hops } else { 0.8 * hops };
            assert!(
                e2e["p50"].as_f64().unwrap() > floor,
                "{what}: end to end {} against hops {hops}",
                e2e["p50"]
            );
            for (stage, cpu) in r["cpu_percent"].as_object().unwrap() {
                let cpu = cpu.as_f64().unwrap();
                assert!(cpu > 0.0 && cpu < 150.0, "{what} {stage}: {cpu} %");
            }
            let hz = r["rate_hz"].as_f64().unwrap();
            if label == "unthrottled" {
                assert!(hz > 3.0 * rate, "{what}: only {hz} messages/s unthrottled");
            } else {
                assert!(
                    count > 0.8 * rate * secs - 15.0 && count <= rate * secs + 1.0,
                    "{what}: {count} samples in {secs} s at {rate} Hz"
                );
                assert!((hz - rate).abs() < 0.1 * rate, "{what}: {hz} Hz");
            }
        }
    }
    // the work was done: every message the last stage received carries the checksum of
    // every stage's work, recomputed apart after the run (not judged by its timing, which a
    // busy machine blurs)
    for section in sections {
        for r in section["rows"].as_array().unwrap() {
            let what = format!(
                "{}, work {}, {}",
                section["pace"], section["work"], r["runtime"]
            );
            assert_eq!(r["work_wrong"], 0, "{what}: {r}");
            assert_eq!(r["work_checked"], r["received"], "{what}: {r}");
        }
    }
}

#[test]
fn bench_peers_runs_the_pipeline_on_dualcam_and_raw_iceoryx2() {
    let _heavy = heavy();
    let report = report_of("dualcam,raw", &[]);
    check_rows(&report, &["dualcam", "raw"], 50.0, 3.0);
}

#[test]
fn bench_peers_without_dora_says_how_to_get_it() {
    let (ok, out, err) = dualcam_in(&[
        "bench",
        "peers",
        "--runtimes",
        "dora",
        "--dora",
        "/nonexistent/dora",
    ]);
    assert!(!ok, "{out}");
    assert!(
        err.contains("deploy/peers.sh") && err.contains("/nonexistent/dora"),
        "{err}"
    );
    let (ok, _, err) = dualcam_in(&["bench", "peers", "--cores", "99"]);
    assert!(!ok);
    assert!(err.contains("core 99"), "{err}");
}

#[test]
fn bench_peers_runs_on_dora_when_it_is_installed() {
    let node = bin("dualcam").with_file_name("dualcam-peers-dora");
    let cli = repo().join("target/dora-pyenv/bin/dora");
    if !node.is_file() || !cli.is_file() {
        crate::util::skip(&format!(
            "dora-rs is not installed here ({} or {} missing); deploy/peers.sh installs it",
            node.display(),
            cli.display()
        ));
        return;
    }
    let _heavy = heavy();
    let before = crate::util::zenoh_shm();
    let report = report_of("dualcam,dora", &["--dora", cli.to_str().unwrap()]);
    // dora's Zenoh segments do not outlive its run
    let left: Vec<String> = crate::util::zenoh_shm()
        .difference(&before)
        .cloned()
        .collect();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
    check_rows(&report, &["dualcam", "dora"], 50.0, 3.0);
    let dora_row = &report["sections"][0]["rows"][1];
    assert!(
        dora_row["cpu_percent"]["dora daemon"].as_f64().unwrap() > 0.0,
        "{dora_row}"
    );
}
