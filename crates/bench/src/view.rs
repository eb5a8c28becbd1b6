//! `dualcam bench view`: what a Foxglove client attached to the live view costs the loop.
//!
//! One run of the sim set with the viewer, in three phases of `--seconds` each: no client,
//! a client subscribed to every channel (images included), no client again. The loop's
//! end-to-end p50/p99 of each phase come from the run's own latency log (the supervisor's
//! per-second HdrHistogram intervals that lie wholly inside the phase), and the client's
//! phase also gives each channel's rate. The figures are ratios against the phases without
//! a client of the same run.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use dualcam_runtime::latency::{Percentiles, read_log_between};
use dualcam_supervisor::manifest;
use serde::Serialize;

use crate::set::unix_now;
use dualcam_client::run::RunArg;
use dualcam_client::view::{Client, ProbeReport};

/// Arguments of `dualcam bench view`.
#[derive(Debug, Args)]
pub struct BenchViewArgs {
    /// The manifest of the set.
    #[arg(long, default_value = "deploy/sim.toml")]
    pub manifest: PathBuf,
    /// Seconds per phase.
    #[arg(long, default_value_t = 10.0, value_parser = dualcam_runtime::args::finite_in(3.0, 600.0))]
    pub seconds: f64,
    /// Parent of the run directory.
    #[arg(long, default_value = "runs")]
    pub runs: PathBuf,
    /// Print one JSON object (the report) instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// One phase's end-to-end latency.
#[derive(Debug, Clone, Serialize)]
pub struct Phase {
    /// `without client`, `with client`, `without client again`.
    pub name: String,
    /// End to end over the phase, µs.
    pub e2e: Percentiles,
}

/// The report.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// The three phases.
    pub phases: Vec<Phase>,
    /// p50 with the client / p50 without (mean of the phases before and after).
    pub p50_ratio: f64,
    /// Likewise for p99.
    pub p99_ratio: f64,
    /// What the client saw.
    pub probe: ProbeReport,
    /// The run directory.
    pub run_dir: PathBuf,
}

/// Runs `dualcam bench view`.
pub fn run(a: BenchViewArgs) -> anyhow::Result<()> {
    let bin = manifest::binary_dir().context("locating the service binaries")?;
    let mut m = manifest::load(&a.manifest, &bin)?;
    let workdir = std::env::current_dir()?;
    dualcam_client::set::with_viewer(&mut m, Some(&("127.0.0.1".into(), 0)), &workdir, &bin)?;
    let phase = Duration::from_secs_f64(a.seconds);
    let ((windows, probe), info) = dualcam_client::set::in_process(
        m,
        &a.runs,
        &[],
        phase * 3 + Duration::from_secs(120),
        "bench view",
        |info| measure(&a, &info.dir, phase),
    )?;
    let dir = info.dir;
    let hlog = dir.join("latency.hlog");
    let mut out = Vec::new();
    for (name, (from, to)) in ["without client", "with client", "without client again"]
        .iter()
        .zip(windows)
    {
        let h = read_log_between(&hlog, from, to)?;
        let e2e = h.get("end-to-end").map(Percentiles::of).with_context(|| {
            format!(
                "{}: no end-to-end samples in the phase {name}",
                hlog.display()
            )
        })?;
        out.push(Phase {
            name: name.to_string(),
            e2e,
        });
    }
    let base = |f: fn(&Percentiles) -> f64| (f(&out[0].e2e) + f(&out[2].e2e)) / 2.0;
    let r = Report {
        p50_ratio: out[1].e2e.p50 / base(|p| p.p50).max(1e-9),
        p99_ratio: out[1].e2e.p99 / base(|p| p.p99).max(1e-9),
        phases: out,
        probe,
        run_dir: dir,
    };
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
        return Ok(());
    }
    println!("end to end, µs, {:.0} s per phase, same run:", a.seconds);
    for p in &r.phases {
        println!(
            "  {:<22} p50 {:>7.0}  p99 {:>7.0}  max {:>7.0}  ({} samples)",
            p.name, p.e2e.p50, p.e2e.p99, p.e2e.max, p.e2e.count
        );
    }
    println!(
        "with a client / without: p50 ×{:.3}, p99 ×{:.3}",
        r.p50_ratio, r.p99_ratio
    );
    println!("the client received (Hz):");
    for c in r.probe.channels.values() {
        println!(
            "  {:<28} {:>6.1} Hz {:>9.1} kB/s  {}",
            c.topic,
            c.hz,
            c.bytes as f64 / 1e3 / r.probe.seconds.max(1e-9),
            c.schema_name
        );
    }
    println!("run directory: {}", r.run_dir.display());
    Ok(())
}

type Windows = [(f64, f64); 3];

/// Waits for the run and its view, lets the set settle, then runs the three phases.
/// Waits for the view and a flying set, then the three phases.
fn measure(
    a: &BenchViewArgs,
    dir: &std::path::Path,
    phase: Duration,
) -> anyhow::Result<(Windows, ProbeReport)> {
    let start = Instant::now();
    let addr = dualcam_client::view::wait_for_address(dir, Duration::from_secs(60))?;
    // flying: every service up and the loop's latency measured
    let run = RunArg {
        run: Some(dir.to_path_buf()),
        runs: a.runs.clone(),
    };
    dualcam_client::run::wait_for_set(
        &run,
        start + Duration::from_secs(90),
        Duration::from_millis(200),
        "flying within 90 s",
        |r| r.e2e_p50_us > 0.0,
    )?;
    // settle (the first seconds hold the take-off and the caches warming)
    std::thread::sleep(Duration::from_secs(2));
    let t0 = unix_now();
    std::thread::sleep(phase);
    let t1 = unix_now();
    let mut client = Client::connect(&addr, Duration::from_secs(10))?;
    client.subscribe_all()?;
    // the first second holds the subscription's start-up: count after it
    client.count_for(Duration::from_secs(1))?;
    let t2 = unix_now();
    client.count_for(phase)?;
    let t3 = unix_now();
    let probe = client.report().clone();
    client.close();
    let t4 = unix_now();
    std::thread::sleep(phase);
    let t5 = unix_now();
    Ok(([(t0, t1), (t2, t3), (t4, t5)], probe))
}
