//! `dualcam bench ring`: what the flight recorder's ring costs the loop, and its memory.
//!
//! Sets of the same hover manifest, one after the other in this run, alternating: without a
//! ring, with `--ring SECONDS`, without, … (`--pairs N` ring sets, each between two without:
//! 2N + 1 sets). Each flies, settles (every set as long as a ring takes to fill, SECONDS and
//! two more: each is measured as far into the same flight), then is measured for `--seconds`: the loop's end-to-end p50/p99 from the run's own
//! latency log (the supervisor's per-second HdrHistogram intervals wholly inside the
//! window), and for a ring's set the recorder's resident memory and what its ring held. Each
//! ring set's figure is a ratio against the mean of its two neighbours without a ring; the
//! report gives the median of those ratios and their spread, and the spread of the sets
//! without a ring among themselves: the resolution the run has (a ratio inside that spread
//! is no measured cost).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use dualcam_runtime::latency::{Percentiles, read_log_between};
use dualcam_supervisor::manifest;
use serde::Serialize;

use crate::set::{rss_kb, unix_now};
use dualcam_client::run::RunArg;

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
    /// Ring sets, each between two sets without a ring (2N + 1 sets in all).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=10))]
    pub pairs: u32,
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
    /// `without ring`, `with ring`, `without ring again`, then `… 2`, `… 3` for more pairs.
    pub name: String,
    /// A ring's set.
    pub ring: bool,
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
    /// p50 with the ring / p50 without (the mean of the sets before and after): the median
    /// over the pairs.
    pub p50_ratio: f64,
    /// Likewise for p99.
    pub p99_ratio: f64,
    /// Each pair's p50 and p99 ratio.
    pub pair_ratios: Vec<[f64; 2]>,
    /// The sets without a ring among themselves: their largest p50 over their smallest, and
    /// likewise p99 (1 + the run's resolution).
    pub baseline_spread: [f64; 2],
    /// The most the ring held, MB (its `ring.json`).
    pub ring_held_max_mb: Option<f64>,
    /// Messages the ring's queue missed, all topics (its `ring.json`).
    pub ring_missed: Option<u64>,
}

/// Runs `dualcam bench ring`.
pub fn run(a: BenchRingArgs) -> anyhow::Result<()> {
    let bin = manifest::binary_dir().context("locating the service binaries")?;
    let hover = crate::set::hover_manifest(&a.manifest, &a.runs)?;
    let workdir = std::env::current_dir()?;
    let mut known: Vec<PathBuf> = Vec::new();
    let mut phases = Vec::new();
    for (name, ring) in sets(a.pairs, a.ring) {
        let mut m = manifest::load(&hover.path, &bin)?;
        if let Some(s) = ring {
            let rec = manifest::Record {
                frames: a.frames,
                compress: dualcam_record::policy::Compress::Lz4,
            };
            dualcam_client::set::with_recorder(
                &mut m,
                Some(rec),
                &["--ring".into(), s.to_string()],
                &workdir,
                &bin,
            )?;
        }
        // every set settles as long as a ring's takes to fill: the sets are measured at the
        // same time into the same flight
        let settle = Duration::from_secs_f64(a.ring + 2.0);
        let window = Duration::from_secs_f64(a.seconds);
        let ((from, to, rss), info) = dualcam_client::set::in_process(
            m,
            &a.runs,
            &known,
            settle + window + Duration::from_secs(150),
            "bench ring",
            |info| measure(&a.runs, &info.dir, settle, window, ring.is_some()),
        )?;
        known.push(info.dir.clone());
        let hlog = info.dir.join("latency.hlog");
        let h = read_log_between(&hlog, from, to)?;
        let e2e = h
            .get("end-to-end")
            .map(Percentiles::of)
            .with_context(|| format!("{}: no end-to-end samples in {name}", hlog.display()))?;
        phases.push(Phase {
            name,
            ring: ring.is_some(),
            e2e,
            recorder_rss_mb: rss,
            run_dir: info.dir,
        });
    }
    // the ring's figures from the first ring set
    let ring_json: Option<serde_json::Value> =
        std::fs::read_to_string(phases[1].run_dir.join("ring.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
    let (pair_ratios, baseline_spread) = ratios(&phases);
    let median = |k: usize| median(pair_ratios.iter().map(|r| r[k]).collect());
    let r = Report {
        ring_s: a.ring,
        p50_ratio: median(0),
        p99_ratio: median(1),
        pair_ratios,
        baseline_spread,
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
        "with the ring / without (its neighbours; median of {} pairs): p50 ×{:.3}, p99 ×{:.3}",
        r.pair_ratios.len(),
        r.p50_ratio,
        r.p99_ratio
    );
    if r.pair_ratios.len() > 1 {
        let each: Vec<String> = r
            .pair_ratios
            .iter()
            .map(|p| format!("×{:.3}/×{:.3}", p[0], p[1]))
            .collect();
        println!("  each pair (p50/p99): {}", each.join(", "));
    }
    println!(
        "the sets without a ring among themselves: p50 ×{:.3}, p99 ×{:.3} (a cost inside that is not resolved)",
        r.baseline_spread[0], r.baseline_spread[1]
    );
    if let Some(mb) = r.ring_held_max_mb {
        println!(
            "the ring held at most {mb:.0} MB; its queue missed {} messages",
            r.ring_missed.unwrap_or(0)
        );
    }
    Ok(())
}

/// The median (the mean of the middle two of an even count).
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

/// The sets of `pairs` pairs: without, with, without, … (2 pairs + 1), named.
pub fn sets(pairs: u32, ring: f64) -> Vec<(String, Option<f64>)> {
    let nth = |base: &str, i: u32| {
        if i == 0 {
            base.to_string()
        } else {
            format!("{base} {}", i + 1)
        }
    };
    let mut out = vec![("without ring".to_string(), None)];
    for i in 0..pairs {
        out.push((nth("with ring", i), Some(ring)));
        out.push((nth("without ring again", i), None));
    }
    out
}

/// Each ring set's p50 and p99 against the mean of its neighbours (the sets alternate, a
/// ring's set at every odd place), and the baseline sets' largest over smallest.
pub fn ratios(phases: &[Phase]) -> (Vec<[f64; 2]>, [f64; 2]) {
    let pick = |p: &Phase, k: usize| if k == 0 { p.e2e.p50 } else { p.e2e.p99 };
    let pairs = (1..phases.len().saturating_sub(1))
        .step_by(2)
        .map(|i| {
            [0, 1].map(|k| {
                let base = (pick(&phases[i - 1], k) + pick(&phases[i + 1], k)) / 2.0;
                pick(&phases[i], k) / base.max(1e-9)
            })
        })
        .collect();
    let spread = [0, 1].map(|k| {
        let v: Vec<f64> = phases
            .iter()
            .filter(|p| !p.ring)
            .map(|p| pick(p, k))
            .collect();
        let (lo, hi) = v.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &x| {
            (lo.min(x), hi.max(x))
        });
        if lo > 0.0 { hi / lo } else { f64::NAN }
    });
    (pairs, spread)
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
    dualcam_client::run::wait_for_set(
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
        let pid = crate::set::newest_pid(dir, "recorder")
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

#[cfg(test)]
mod tests {
    use super::*;

    fn phase(name: &str, ring: bool, p50: f64, p99: f64) -> Phase {
        Phase {
            name: name.into(),
            ring,
            e2e: Percentiles {
                p50,
                p99,
                ..Default::default()
            },
            recorder_rss_mb: None,
            run_dir: PathBuf::new(),
        }
    }

    #[test]
    fn sets_alternate_and_each_ring_set_is_judged_by_its_neighbours() {
        let s = sets(2, 5.0);
        let names: Vec<&str> = s.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(
            names,
            [
                "without ring",
                "with ring",
                "without ring again",
                "with ring 2",
                "without ring again 2"
            ]
        );
        assert_eq!(
            s.iter().map(|(_, r)| r.is_some()).collect::<Vec<_>>(),
            [false, true, false, true, false]
        );
        let p = [
            phase("a", false, 100.0, 200.0),
            phase("b", true, 110.0, 200.0),
            phase("c", false, 100.0, 200.0),
            phase("d", true, 90.0, 300.0),
            phase("e", false, 80.0, 200.0),
        ];
        let (pairs, spread) = ratios(&p);
        assert_eq!(pairs.len(), 2);
        assert!((pairs[0][0] - 1.1).abs() < 1e-12 && (pairs[0][1] - 1.0).abs() < 1e-12);
        assert!((pairs[1][0] - 1.0).abs() < 1e-12 && (pairs[1][1] - 1.5).abs() < 1e-12);
        // the baselines 100, 100, 80: a spread of 1.25 at p50, none at p99
        assert!((spread[0] - 1.25).abs() < 1e-12 && (spread[1] - 1.0).abs() < 1e-12);
        // two pairs: the middle two's mean, never the larger
        assert!((median(vec![1.5, 1.0]) - 1.25).abs() < 1e-12);
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
    }
}
