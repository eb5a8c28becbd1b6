//! `dualcam bench dropout`: the hover of `deploy/rigs/sim-real.toml` (the realism rig, 20 Hz,
//! backstepping through the rendered cameras, the tracker and the estimator, the commands
//! through the live transmitter's arbiter) flown through the faults vision meets, fused
//! (the IMU and the cameras, `dualcam_estimator::fused`) against vision-only, in the same run
//! and on the same seeds (each seed its own noise, frame drops, calibration errors, gusts and
//! IMU errors). Lock-step: every run is the same on any machine, so the figures are the code's,
//! not the scheduler's.
//!
//! Per fault: failsafe entries, the truth's worst and rms deviation from the hold against the
//! hold's own (its largest deviation from its mean over the 10 s before the fault), the time to
//! re-converge (from the fault's end until the deviation stays within the hold's own), camera
//! poses the filter refused, commands the transmitter refused as stale. For the plain hover:
//! the hold's spread (rms) and steady offset, and the error of the state flown at the instant
//! of each command.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use nalgebra::Vector3;

use dualcam_sim::vision::{Fault, FaultCamera, FaultKind};
use dualcam_sim::{RunResult, Scenario};

/// Arguments of `dualcam bench dropout`.
#[derive(Debug, clap::Args)]
pub struct BenchDropoutArgs {
    /// Seeds per variant.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..=100))]
    pub seeds: u64,
    /// The controller flown.
    #[arg(long, default_value = "backstepping")]
    pub controller: String,
    /// Length of the plain hover, s.
    #[arg(long, default_value_t = 60.0, value_parser = dualcam_runtime::args::finite_in(20.0, 3600.0))]
    pub hover_s: f64,
    /// Write the report here (markdown); printed either way.
    #[arg(long)]
    pub report: Option<PathBuf>,
}

/// When the fault starts, s (the 10 s of hold before it are the hold's own; the 15 s before
/// those let the filters and the hold settle).
pub const FAULT_AT: f64 = 25.0;
/// How long the run goes on after the fault ends, s.
pub const AFTER: f64 = 6.0;

/// The faults of the bench: (label, faults).
pub fn faults() -> Vec<(&'static str, Vec<Fault>)> {
    let freeze = |camera, for_s| Fault {
        camera,
        kind: FaultKind::Freeze,
        at_s: FAULT_AT,
        for_s,
        blob: None,
    };
    vec![
        (
            "ground frozen 0.3 s",
            vec![freeze(FaultCamera::Ground, 0.3)],
        ),
        ("ground frozen 1 s", vec![freeze(FaultCamera::Ground, 1.0)]),
        ("ground frozen 2 s", vec![freeze(FaultCamera::Ground, 2.0)]),
        (
            "on-board frozen 1 s",
            vec![freeze(FaultCamera::Onboard, 1.0)],
        ),
        ("both frozen 0.3 s", vec![freeze(FaultCamera::Both, 0.3)]),
        (
            "arm blob 3 occluded 2 s (ground)",
            vec![Fault {
                camera: FaultCamera::Ground,
                kind: FaultKind::Occlude,
                at_s: FAULT_AT,
                for_s: 2.0,
                blob: Some(3),
            }],
        ),
    ]
}

/// The hover scenario of the bench.
pub fn hover(controller: &str, fused: bool, seed: u64, duration: f64) -> anyhow::Result<Scenario> {
    let text = format!(
        r#"
name = "dropout"
controller = "{controller}"
start = [0.0, 0.0, 1.2]
target = [0.0, 0.0, 1.2]
duration = {duration}
position-rate = 20.0
vision = true
transmitter = true
fusion = {fused}
rig = "deploy/rigs/sim-real.toml"
seed = {seed}
"#
    );
    let mut sc = Scenario::parse(&text, "<bench dropout>")?;
    sc.rig_file = dualcam_sim::scenario_rig("deploy/rigs/sim-real.toml")?;
    sc.vehicle = sc.rig_file.vehicle;
    Ok(sc)
}

/// One run's figures.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Figures {
    /// Failsafe entries from [`SETTLE`] on (the start, its warm-up, is not the fault's).
    pub failsafe_entries: u64,
    /// The hold was lost before the fault (its own deviation over [`LOST_OWN`]).
    pub lost_before: bool,
    /// The hold's own: largest and rms deviation from its mean over [`FAULT_AT`] − 10 s to
    /// [`FAULT_AT`], m; and its mean's distance from the target, m.
    pub own_worst: f64,
    pub own_rms: f64,
    pub offset: f64,
    /// From the fault's start to the run's end: largest and rms deviation from the hold's
    /// mean, m.
    pub worst: f64,
    pub rms: f64,
    /// From the fault's end until the deviation stays within `own_worst`, s (None: never).
    pub reconverge: Option<f64>,
    pub rejected: u64,
    pub stale_capture: u64,
    /// Rms error of the state flown at each command's instant, m.
    pub flown_rms: f64,
    /// The vehicle was lost (farther than 1 m from the target at the end).
    pub lost: bool,
}

/// The figures of `r`, its fault over [`FAULT_AT`], `FAULT_AT + len`.
pub fn figures(r: &RunResult, len: f64) -> Figures {
    let target = Vector3::from(r.scenario.target);
    let own: Vec<Vector3<f64>> = r
        .samples
        .iter()
        .filter(|s| s.t >= FAULT_AT - 10.0 && s.t < FAULT_AT)
        .map(|s| s.position)
        .collect();
    let n = own.len().max(1) as f64;
    let mean = own.iter().fold(Vector3::zeros(), |a, p| a + p) / n;
    let dev = |p: &Vector3<f64>| (p - mean).norm();
    let own_worst = own.iter().map(dev).fold(0.0, f64::max);
    let own_rms = (own.iter().map(|p| dev(p).powi(2)).sum::<f64>() / n).sqrt();
    let after: Vec<(f64, f64)> = r
        .samples
        .iter()
        .filter(|s| s.t >= FAULT_AT)
        .map(|s| (s.t, dev(&s.position)))
        .collect();
    let worst = after.iter().map(|x| x.1).fold(0.0, f64::max);
    let rms = (after.iter().map(|x| x.1 * x.1).sum::<f64>() / after.len().max(1) as f64).sqrt();
    let end = FAULT_AT + len;
    let last_out = after
        .iter()
        .filter(|(t, d)| *t >= end && *d > own_worst)
        .map(|x| x.0)
        .fold(None, |_, t| Some(t));
    let span_end = after.last().map_or(end, |x| x.0);
    let reconverge = match last_out {
        None => Some(0.0),
        Some(t) if t + 0.5 < span_end => Some(t - end),
        Some(_) => None,
    };
    let link = r.link.clone().unwrap_or_default();
    let lost = r
        .samples
        .last()
        .is_none_or(|s| (s.position - target).norm() > 1.0);
    Figures {
        failsafe_entries: link.failsafe_at.iter().filter(|t| **t >= SETTLE).count() as u64,
        lost_before: own_worst > LOST_OWN,
        own_worst,
        own_rms,
        offset: (mean - target).norm(),
        worst,
        rms,
        reconverge,
        rejected: link.fusion.map_or(0, |f| f.filter.rejected()),
        stale_capture: link.stale_capture,
        flown_rms: link.flown_error_rms,
        lost,
    }
}

/// The plain hover's figures: its spread (rms deviation from its mean) and steady offset
/// over [`SETTLE`] to the end, m.
pub fn plain(r: &RunResult) -> (f64, f64) {
    let own: Vec<Vector3<f64>> = r
        .samples
        .iter()
        .filter(|s| s.t >= SETTLE)
        .map(|s| s.position)
        .collect();
    let n = own.len().max(1) as f64;
    let mean = own.iter().fold(Vector3::zeros(), |a, p| a + p) / n;
    let rms = (own.iter().map(|p| (p - mean).norm_squared()).sum::<f64>() / n).sqrt();
    (rms, (mean - Vector3::from(r.scenario.target)).norm())
}

/// When a hover counts as settled, s.
pub const SETTLE: f64 = 15.0;

/// A hold whose own deviation is over this was lost before its fault, m (it is counted, and
/// left out of the means).
pub const LOST_OWN: f64 = 0.5;

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = v.collect();
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// A variant's figures over the seeds, as one markdown row.
fn row(label: &str, all: &[Figures]) -> String {
    let cm = |v: f64| format!("{:.1}", v * 100.0);
    let lost_before = all.iter().filter(|x| x.lost_before).count();
    let f: Vec<Figures> = all.iter().copied().filter(|x| !x.lost_before).collect();
    let f = &f[..];
    let reconv: Vec<f64> = f.iter().filter_map(|x| x.reconverge).collect();
    format!(
        "| {label} | {} | {} | {} / {} | {:.2} | {} | {} | {} |",
        all.iter().map(|x| x.failsafe_entries).sum::<u64>(),
        if lost_before > 0 {
            format!(
                "{} ({lost_before} before the fault)",
                all.iter().filter(|x| x.lost).count()
            )
        } else {
            all.iter().filter(|x| x.lost).count().to_string()
        },
        cm(mean(f.iter().map(|x| x.worst))),
        cm(mean(f.iter().map(|x| x.own_worst))),
        mean(f.iter().map(|x| x.worst / x.own_worst.max(1e-6))),
        if reconv.len() == f.len() {
            format!("{:.1}", mean(reconv.iter().copied()))
        } else {
            format!(
                "{:.1} ({} never)",
                mean(reconv.iter().copied()),
                f.len() - reconv.len()
            )
        },
        f.iter().map(|x| x.rejected).sum::<u64>(),
        f.iter().map(|x| x.stale_capture).sum::<u64>(),
    )
}

pub fn run(a: BenchDropoutArgs) -> anyhow::Result<()> {
    let seeds: Vec<u64> = (1..=a.seeds).collect();
    let faults = faults();
    let mut jobs = Vec::new();
    // (fault index or None for the plain hover, fused, seed)
    let mut keys = Vec::new();
    for fused in [false, true] {
        for &seed in &seeds {
            jobs.push(hover(&a.controller, fused, seed, a.hover_s)?);
            keys.push((None, fused, seed));
            for (i, (_, f)) in faults.iter().enumerate() {
                let len = f.iter().map(|x| x.for_s).fold(0.0, f64::max);
                let mut sc = hover(&a.controller, fused, seed, FAULT_AT + len + AFTER)?;
                sc.faults = f.clone();
                jobs.push(sc);
                keys.push((Some(i), fused, seed));
            }
        }
    }
    let wall = std::time::Instant::now();
    let results = crate::util::run_scenarios(&jobs, "dropout")?;
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Vision dropouts: fused against vision-only\n\nGenerated by `dualcam bench dropout --seeds {}` ({} lock-step runs in {:.0} s on {} threads). The hover of `deploy/rigs/sim-real.toml` at (0, 0, 1.2 m), {} at 20 Hz through the rendered cameras, tracker and estimator, the commands through the transmitter's arbiter (watchdog 100 ms, stale captures over 150 ms refused). Each fault starts at {FAULT_AT} s, after 10 s of hold that are the hold's own. Worst and own are the largest deviations from the hold's mean (cm); ratio is worst over own, per seed then averaged; re-converge is from the fault's end until the deviation stays within the hold's own (s).\n",
        a.seeds,
        jobs.len(),
        wall.elapsed().as_secs_f64(),
        std::thread::available_parallelism().map_or(1, |n| n.get()),
        a.controller
    );
    let _ = writeln!(
        md,
        "Failsafe entries are counted from {SETTLE} s on (the start and the filter's warm-up are not the fault's). A run whose hold was lost before its fault (own deviation over {:.0} cm) is counted in lost and left out of the deviations.\n\n| fault / variant | failsafe entries | lost | worst / own (cm) | ratio | re-converge (s) | poses refused | commands refused stale |\n| --- | --- | --- | --- | --- | --- | --- | --- |",
        LOST_OWN * 100.0
    );
    let pick = |fault: Option<usize>, fused: bool| -> Vec<Figures> {
        keys.iter()
            .zip(&results)
            .filter(|((f, u, _), _)| *f == fault && *u == fused)
            .map(|(_, r)| {
                let len = fault.map_or(0.0, |i| {
                    faults[i].1.iter().map(|x| x.for_s).fold(0.0, f64::max)
                });
                figures(r, len)
            })
            .collect()
    };
    for (i, (label, _)) in faults.iter().enumerate() {
        for fused in [false, true] {
            let v = if fused { "fused" } else { "vision-only" };
            let _ = writeln!(
                md,
                "{}",
                row(&format!("{label}, {v}"), &pick(Some(i), fused))
            );
        }
    }
    let _ = writeln!(
        md,
        "\n## The plain hover ({:.0} s, measured from {SETTLE} s)\n\n| variant | failsafe entries | lost | spread rms (cm) | steady offset (cm) | state flown, rms error at the command (cm) |\n| --- | --- | --- | --- | --- | --- |",
        a.hover_s
    );
    let mut spread = [0.0; 2];
    for fused in [false, true] {
        let runs: Vec<&RunResult> = keys
            .iter()
            .zip(&results)
            .filter(|((f, u, _), _)| f.is_none() && *u == fused)
            .map(|(_, r)| r)
            .collect();
        let f = pick(None, fused);
        let kept: Vec<&RunResult> = runs
            .iter()
            .zip(&f)
            .filter(|(_, x)| !x.lost && !x.lost_before)
            .map(|(r, _)| *r)
            .collect();
        let s = mean(kept.iter().map(|r| plain(r).0));
        spread[usize::from(fused)] = s;
        let _ = writeln!(
            md,
            "| {} | {} | {} of {} | {:.2} | {:.2} | {:.2} |",
            if fused { "fused" } else { "vision-only" },
            f.iter().map(|x| x.failsafe_entries).sum::<u64>(),
            runs.len() - kept.len(),
            runs.len(),
            s * 100.0,
            mean(kept.iter().map(|r| plain(r).1)) * 100.0,
            mean(f.iter().map(|x| x.flown_rms)) * 100.0,
        );
    }
    let _ = writeln!(
        md,
        "\nFused / vision-only spread: {:.2}× (the baseline is the vision-only run of the same seeds in this run).",
        spread[1] / spread[0].max(1e-9)
    );
    print!("{md}");
    if let Some(path) = &a.report {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        std::fs::write(path, &md).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualcam_sim::{LinkCounts, Sample};

    /// A hold at (0, 0, 1.2) wobbling ±1 cm, knocked 6 cm off during a fault of `len` s at
    /// [`FAULT_AT`], back 1 s after it; the transmitter's failsafe at `failsafes`.
    fn run(len: f64, failsafes: Vec<f64>) -> RunResult {
        let sc = hover("backstepping", true, 1, FAULT_AT + len + AFTER).unwrap();
        let samples = (0..((FAULT_AT + len + AFTER) * 100.0) as usize)
            .map(|i| {
                let t = i as f64 / 100.0;
                // calmer after the fault, so that "back within its own" is unambiguous
                let amp = if t < FAULT_AT { 0.01 } else { 0.005 };
                let wobble = amp * (t * 3.0).sin();
                let knock = if t >= FAULT_AT && t < FAULT_AT + len + 1.0 {
                    0.06
                } else {
                    0.0
                };
                Sample {
                    t,
                    position: Vector3::new(wobble + knock, 0.0, 1.2),
                    ypr: [0.0; 3],
                    measured: [0.0; 4],
                    u: [0.0; 4],
                }
            })
            .collect();
        RunResult {
            scenario: sc,
            samples,
            plant_steps: 0,
            wall_s: 1.0,
            max_limit_ratio: 0.0,
            vision: None,
            rover: None,
            link: Some(LinkCounts {
                failsafe_entries: failsafes.len() as u64,
                failsafe_at: failsafes,
                ..LinkCounts::default()
            }),
        }
    }

    #[test]
    fn the_figures_measure_the_fault_against_the_holds_own() {
        let f = figures(&run(1.0, vec![3.0, FAULT_AT + 0.5]), 1.0);
        // the wobble's own largest deviation is 1 cm; the knock 6 cm off (+ the wobble)
        assert!((f.own_worst - 0.01).abs() < 1e-3, "{f:?}");
        assert!((f.worst - 0.065).abs() < 2e-3, "{f:?}");
        // back within the own 1 s after the fault's end
        let r = f.reconverge.unwrap();
        assert!((r - 1.0).abs() < 0.05, "{r}");
        // the failsafe at 3 s (the start) is not the fault's
        assert_eq!(f.failsafe_entries, 1);
        assert!(!f.lost && !f.lost_before);
        let (spread, offset) = plain(&run(1.0, vec![]));
        assert!(
            spread > 0.01 && spread < 0.04 && offset < 0.02,
            "{spread} {offset}"
        );
    }
}
