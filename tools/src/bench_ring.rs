//! `dualcam bench ring`: what the flight recorder's ring costs the loop, and its memory.
//!
//! Three sets of the same hover manifest, one after the other in this run: without a
//! ring, with `--ring SECONDS`, without again. Each flies, settles (the ring's set until its
//! ring is full, SECONDS and two more), then is measured for `--seconds`: the loop's
//! end-to-end p50/p99 from the run's own latency log (the supervisor's per-second
//! HdrHistogram intervals wholly inside the window), and for the ring's set the recorder's
//! resident memory and what its ring held. The figures are ratios against the mean of the
//! two sets without a ring.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use dualcam_runtime::latency::{Percentiles, read_log_between};
use dualcam_supervisor::manifest;
use serde::Serialize;

use crate::bench_set::{rss_kb, unix_now};
use crate::control::RunArg;

/// Arguments of `dualcam bench ring`.
#[derive(Debug, Args)]
pub struct BenchRingArgs {
    /// The manifest of the set (flown on the hover mission).
    #[arg(long, default_value = "deploy/sim.toml")]
    pub manifest: PathBuf,
    /// The ring's span, seconds.
    #[arg(long, default_value_t = 30.0, value_parser = dualcam_runtime::args::finite_in(1.0, 600.0))]
    pub ring: f64,
    /// Which frames' images the ring keeps: all, every:N, none.
    #[arg(long, default_value = "every:3")]
    pub frames: dualcam_record::policy::FramePolicy,
    /// Seconds measured per set.
    #[arg(long, default_value_t = 15.0, value_parser = dualcam_runtime::args::finite_in(3.0, 600.0))]
    pub seconds: f64,
    /// Parent of the run directories.
    #[arg(long, default_value = "runs")]
    pub runs: PathBuf,
    /// Print one JSON object (the report) instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// One set's figures.
#[derive(Debug, Clone, Serialize)]
pub struct Phase {
    /// `without ring`, `with ring`, `without ring again`.
    pub name: String,
    /// End to end over the measured window, µs.
    pub e2e: Percentiles,
    /// The recorder's resident memory at the window's end, MB (the ring's set only).
    pub recorder_rss_mb: Option<f64>,
    /// The run directory.
    pub run_dir: PathBuf,
}

/// The report.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub ring_s: f64,
    pub phases: Vec<Phase>,
    /// p50 with the ring / p50 without (mean of the sets before and after).
    pub p50_ratio: f64,
    /// Likewise for p99.
    pub p99_ratio: f64,
    /// The most the ring held, MB (its `ring.json`).
    pub ring_held_max_mb: Option<f64>,
    /// Messages the ring's queue missed, all topics (its `ring.json`).
    pub ring_missed: Option<u64>,
}

/// Runs `dualcam bench ring`.
pub fn run(a: BenchRingArgs) -> anyhow::Result<()> {
    let bin = manifest::binary_dir().context("locating the service binaries")?;
    let hover = crate::bench_set::hover_manifest(&a.manifest, &a.runs)?;
    let workdir = std::env::current_dir()?;
    let mut known: Vec<PathBuf> = Vec::new();
    let mut phases = Vec::new();
    for (name, ring) in [
        ("without ring", None),
        ("with ring", Some(a.ring)),
        ("without ring again", None),
    ] {
        let mut m = manifest::load(&hover.path, &bin).map_err(anyhow::Error::msg)?;
        if let Some(s) = ring {
            let rec = manifest::Record {
                frames: a.frames,
                compress: dualcam_record::policy::Compress::Lz4,
            };
            crate::up::with_recorder(
                &mut m,
                Some(rec),
                &["--ring".into(), s.to_string()],
                &workdir,
                &bin,
            )?;
        }
        let settle = Duration::from_secs_f64(ring.unwrap_or(0.0) + 2.0);
        let window = Duration::from_secs_f64(a.seconds);
        let ((from, to, rss), info) = crate::up::in_process(
            m,
            &a.runs,
            &known,
            settle + window + Duration::from_secs(150),
            "bench ring",
            |info| measure(&a.runs, &info.dir, settle, window, ring.is_some()),
        )?;
        known.push(info.dir.clone());
        let hlog = info.dir.join("latency.hlog");
        let h = read_log_between(&hlog, from, to).map_err(anyhow::Error::msg)?;
        let e2e = h
            .get("end-to-end")
            .map(Percentiles::of)
            .with_context(|| format!("{}: no end-to-end samples in {name}", hlog.display()))?;
        phases.push(Phase {
            name: name.to_string(),
            e2e,
            recorder_rss_mb: rss,
            run_dir: info.dir,
        });
    }
    let ring_json: Option<serde_json::Value> =
        std::fs::read_to_string(phases[1].run_dir.join("ring.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
    let base = |f: fn(&Percentiles) -> f64| (f(&phases[0].e2e) + f(&phases[2].e2e)) / 2.0;
    let r = Report {
        ring_s: a.ring,
        p50_ratio: phases[1].e2e.p50 / base(|p| p.p50).max(1e-9),
        p99_ratio: phases[1].e2e.p99 / base(|p| p.p99).max(1e-9),
        ring_held_max_mb: ring_json
            .as_ref()
            .and_then(|v| v["ring"]["held_max_mb"].as_f64()),
        ring_missed: ring_json.as_ref().and_then(|v| v["missed_total"].as_u64()),
        phases,
    };
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
        return Ok(());
    }
    println!(
        "end to end, µs, {:.0} s measured per set, a {:.0} s ring (images {}) in the second:",
        a.seconds, a.ring, a.frames
    );
    for p in &r.phases {
        let rss = p
            .recorder_rss_mb
            .map_or(String::new(), |m| format!("  recorder RSS {m:.0} MB"));
        println!(
            "  {:<20} p50 {:>7.0}  p99 {:>7.0}  max {:>7.0}  ({} samples){rss}",
            p.name, p.e2e.p50, p.e2e.p99, p.e2e.max, p.e2e.count
        );
    }
    println!(
        "with the ring / without: p50 ×{:.3}, p99 ×{:.3}",
        r.p50_ratio, r.p99_ratio
    );
    if let Some(mb) = r.ring_held_max_mb {
        println!(
            "the ring held at most {mb:.0} MB; its queue missed {} messages",
            r.ring_missed.unwrap_or(0)
        );
    }
    Ok(())
}

/// Waits for the set to fly, settles, measures `window`; the window's unix times and, for
/// a ring's set, the recorder's memory at its end.
fn measure(
    runs: &Path,
    dir: &Path,
    settle: Duration,
    window: Duration,
    ring: bool,
) -> anyhow::Result<(f64, f64, Option<f64>)> {
    let run = RunArg {
        run: Some(dir.to_path_buf()),
        runs: runs.to_path_buf(),
    };
    crate::control::wait_for_set(
        &run,
        Instant::now() + Duration::from_secs(90),
        Duration::from_millis(200),
        "flying within 90 s",
        |r| r.e2e_p50_us > 0.0,
    )?;
    std::thread::sleep(settle);
    let t0 = unix_now();
    std::thread::sleep(window);
    let t1 = unix_now();
    let rss = if ring {
        let pid = crate::bench_set::newest_pid(dir, "recorder")
            .context("the ring's set has no recorder in its events")?;
        Some(
            rss_kb(pid).with_context(|| format!("reading the recorder's (pid {pid}) memory"))?
                as f64
                / 1e3,
        )
    } else {
        None
    };
    Ok((t0, t1, rss))
}
