//! `dualcam latency [RUN_DIR]`: reads a run's HdrHistogram interval log (`latency.hlog`,
//! written by `dualcam up`), prints p50, p90, p99, p99.9 and max per stage and end to end,
//! and writes a percentile plot (`latency.png`) beside it.

use std::path::PathBuf;

use clap::Args;
use dualcam_runtime::latency::{Percentiles, STAGES, read_log};

use crate::plot::{percentile_plot, percentile_x};

/// Arguments of `dualcam latency`.
#[derive(Debug, Args)]
pub struct LatencyArgs {
    /// The run directory (default: the latest under --runs).
    pub run: Option<PathBuf>,
    /// Parent of the run directories.
    #[arg(long, default_value = "runs")]
    pub runs: PathBuf,
}

/// Runs `dualcam latency`.
pub fn run(a: LatencyArgs) -> anyhow::Result<()> {
    let dir = dualcam_client::run::run_dir(a.run.as_deref(), &a.runs)?;
    let hists = read_log(&dir.join("latency.hlog"))?;
    println!(
        "{:<24} {:>8} {:>10} {:>10} {:>10} {:>10} {:>10}",
        "stage (µs)", "count", "p50", "p90", "p99", "p99.9", "max"
    );
    let mut series = Vec::new();
    for stage in STAGES {
        let Some(h) = hists.get(stage) else { continue };
        let p = Percentiles::of(h);
        println!(
            "{:<24} {:>8} {:>10.1} {:>10.1} {:>10.1} {:>10.1} {:>10.1}",
            stage, p.count, p.p50, p.p90, p.p99, p.p999, p.max
        );
        // the percentile curve, on the plot's percentile axis
        let pts: Vec<(f64, f64)> = [0.5, 0.75, 0.9, 0.95, 0.99, 0.995, 0.999, 0.9995, 0.9999]
            .iter()
            .map(|&q| (percentile_x(q), h.value_at_quantile(q) as f64 / 1e3))
            .collect();
        series.push((stage, pts));
    }
    if series.is_empty() {
        anyhow::bail!(
            "{} holds no latency samples yet",
            dir.join("latency.hlog").display()
        );
    }
    let png = dir.join("latency.png");
    percentile_plot(&png, "latency by percentile, per stage", &series)?;
    println!("wrote {}", png.display());
    Ok(())
}
