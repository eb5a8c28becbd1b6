//! `dualcam sim --compare`: the controllers, and the pose methods, flown through the cameras
//! under the same realism (`deploy/rigs/sim-real.toml`), over many seeds each: settling
//! time and hover error with 95 % confidence intervals, beside the paper's claim (§3.5:
//! "considering the settling time, and the ability to perform with noisy or delayed data,
//! the backstepping controllers are much better than the PD controllers").
//!
//! Each seed draws its own sensor noise, frame drops and jitter, calibration errors and
//! gusts; the same seeds are used for every variant, so that the variants meet the same
//! worlds.

use std::fmt::Write as _;
use std::sync::atomic::{AtomicUsize, Ordering};

use nalgebra::Vector3;

use crate::{RunResult, Scenario, run_any};

/// The band about its own steady position a run must enter and stay in to have settled, m.
pub const SETTLE_BAND: f64 = 0.05;

/// A run that ends farther than this from its target, m, was lost (it flew away or out of
/// the cameras' view).
pub const LOST_BEYOND: f64 = 1.0;

/// The step every variant flies: from (10, −10, 120) cm and 15° of yaw to a hold at 1.5 m.
pub const STEP: &str = r#"
name = "step"
description = "a step from (10, -10, 120) cm, yaw 15 deg, to a hold at (0, 0, 150) cm, through the cameras of deploy/rigs/sim-real.toml at 20 Hz"
controller = "backstepping"
start = [0.10, -0.10, 1.20]
start-yaw-deg = 15.0
target = [0.0, 0.0, 1.5]
duration = 20.0
position-rate = 20.0
vision = true
rig = "deploy/rigs/sim-real.toml"
"#;

/// One run's figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trial {
    /// The vehicle held: it ended within [`LOST_BEYOND`] of the target.
    pub held: bool,
    /// First time after which the position stays within [`SETTLE_BAND`] of its mean over
    /// the second half (its own steady state: a calibration bias is not a slow settling);
    /// None when it never did or was lost.
    pub settling: Option<f64>,
    /// Rms of the position error against the target over the second half, m.
    pub hover_rms: f64,
    /// Share of the triggers that gave no valid pose.
    pub invalid: f64,
}

impl Trial {
    /// The figures of a run.
    pub fn of(r: &RunResult) -> Self {
        let target = Vector3::from(r.scenario.target);
        let half = &r.samples[r.samples.len() / 2..];
        let n = half.len().max(1) as f64;
        let ms = half
            .iter()
            .map(|s| (s.position - target).norm_squared())
            .sum::<f64>()
            / n;
        let steady = half.iter().map(|s| s.position).sum::<Vector3<f64>>() / n;
        let held = r.final_error() < LOST_BEYOND;
        let settling = held
            .then(|| {
                let last_out = r
                    .samples
                    .iter()
                    .rposition(|s| (s.position - steady).norm() >= SETTLE_BAND);
                match last_out {
                    None => Some(0.0),
                    Some(i) if i + 1 < r.samples.len() / 2 => Some(r.samples[i + 1].t),
                    Some(_) => None,
                }
            })
            .flatten();
        let invalid = r
            .vision
            .map_or(0.0, |c| 1.0 - c.valid as f64 / (c.triggers.max(1)) as f64);
        Self {
            held,
            settling,
            hover_rms: ms.sqrt(),
            invalid,
        }
    }
}

/// Student's t at 97.5 % for `df` degrees of freedom (a table to 30, then the normal's).
pub fn t975(df: usize) -> f64 {
    const T: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::NAN,
        d if d <= 30 => T[d - 1],
        _ => 1.96,
    }
}

/// Mean and the half-width of its 95 % confidence interval.
pub fn mean_ci(v: &[f64]) -> (f64, f64) {
    let n = v.len();
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let m = v.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return (m, f64::NAN);
    }
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64;
    (m, t975(n - 1) * (var / n as f64).sqrt())
}

/// A variant's figures over the seeds.
#[derive(Debug, Clone)]
pub struct Row {
    pub label: String,
    pub trials: Vec<Trial>,
}

impl Row {
    /// Runs that settled.
    pub fn settled(&self) -> usize {
        self.trials.iter().filter(|t| t.settling.is_some()).count()
    }

    /// Settling time over the runs that settled: mean and CI.
    pub fn settling(&self) -> (f64, f64) {
        let v: Vec<f64> = self.trials.iter().filter_map(|t| t.settling).collect();
        mean_ci(&v)
    }

    /// Runs that held.
    pub fn held(&self) -> usize {
        self.trials.iter().filter(|t| t.held).count()
    }

    /// Hover error over the runs that held: mean and CI.
    pub fn hover(&self) -> (f64, f64) {
        mean_ci(
            &self
                .trials
                .iter()
                .filter(|t| t.held)
                .map(|t| t.hover_rms)
                .collect::<Vec<_>>(),
        )
    }

    /// Share of invalid poses: mean.
    pub fn invalid(&self) -> f64 {
        mean_ci(&self.trials.iter().map(|t| t.invalid).collect::<Vec<_>>()).0
    }
}

/// What a long sweep tells as it goes: `(runs done, runs in all)` after each run, from any
/// of its threads (a progress bar, or nothing).
pub type Progress<'a> = &'a (dyn Fn(u64, u64) + Sync);

/// Runs every (label, scenario) with each of `seeds`, on all cores.
pub fn sweep(
    variants: &[(String, Scenario)],
    seeds: &[u64],
    progress: Progress,
) -> anyhow::Result<Vec<Row>> {
    let jobs: Vec<(usize, Scenario)> = variants
        .iter()
        .enumerate()
        .flat_map(|(i, (_, sc))| {
            seeds.iter().map(move |&seed| {
                let mut s = sc.clone();
                s.seed = seed;
                (i, s)
            })
        })
        .collect();
    let next = AtomicUsize::new(0);
    let workers = std::thread::available_parallelism().map_or(1, |n| n.get());
    let done = AtomicUsize::new(0);
    let total = jobs.len() as u64;
    let results: Vec<anyhow::Result<Vec<(usize, usize, Trial)>>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..workers)
            .map(|_| {
                scope.spawn(|| {
                    let mut out = Vec::new();
                    loop {
                        let k = next.fetch_add(1, Ordering::Relaxed);
                        let Some((i, sc)) = jobs.get(k) else {
                            break;
                        };
                        out.push((*i, k, Trial::of(&run_any(sc)?)));
                        progress(done.fetch_add(1, Ordering::Relaxed) as u64 + 1, total);
                    }
                    Ok(out)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(anyhow::anyhow!("a simulation thread panicked")))
            })
            .collect()
    });
    let mut all = Vec::new();
    for r in results {
        all.extend(r?);
    }
    all.sort_by_key(|(_, k, _)| *k);
    Ok(variants
        .iter()
        .enumerate()
        .map(|(i, (label, _))| Row {
            label: label.clone(),
            trials: all
                .iter()
                .filter(|(j, _, _)| *j == i)
                .map(|t| t.2)
                .collect(),
        })
        .collect())
}

/// The step scenario on `rig` (None: the scenario's own, `deploy/rigs/sim-real.toml`).
pub fn step(rig: Option<&dualcam_model::rig::RigFile>) -> anyhow::Result<Scenario> {
    let mut sc = Scenario::parse(STEP, "<built-in step>")?;
    sc.rig_file = match rig {
        Some(r) => r.clone(),
        None => crate::scenario_rig(sc.rig.as_deref().unwrap_or_default())?,
    };
    sc.vehicle = sc.rig_file.vehicle;
    Ok(sc)
}

/// The comparisons: the controllers on the two-camera method at the paper's 20 Hz and at
/// the live set's 30 Hz, and the pose methods under backstepping; every variant flown
/// `fused` (the fusing estimator's state, the commands through the transmitter's arbiter)
/// when asked.
pub fn compare_with(
    rig: Option<&dualcam_model::rig::RigFile>,
    seeds: usize,
    fused: bool,
    progress: Progress,
) -> anyhow::Result<(Vec<Row>, Vec<Row>)> {
    let mut base = step(rig)?;
    base.fusion = fused;
    base.transmitter = fused;
    let seeds: Vec<u64> = (1..=seeds as u64).collect();
    let controllers: Vec<(String, Scenario)> = [20.0, 30.0]
        .iter()
        .flat_map(|&hz| {
            let base = &base;
            ["pd", "backstepping", "feedback-linearising"]
                .iter()
                .map(move |c| {
                    let mut s = base.clone();
                    s.controller = (*c).into();
                    s.position_rate = hz;
                    (format!("{c} at {hz:.0} Hz"), s)
                })
        })
        .collect();
    let methods: Vec<(String, Scenario)> = ["two-camera", "joint", "direct"]
        .iter()
        .map(|m| {
            let mut s = base.clone();
            s.method = (*m).into();
            ((*m).to_string(), s)
        })
        .collect();
    Ok((
        sweep(&controllers, &seeds, progress)?,
        sweep(&methods, &seeds, progress)?,
    ))
}

fn cm_ci((m, ci): (f64, f64)) -> String {
    if m.is_nan() {
        "-".into()
    } else {
        format!("{:.2} ± {:.2} cm", m * 100.0, ci * 100.0)
    }
}

fn s_ci((m, ci): (f64, f64)) -> String {
    if m.is_nan() {
        "-".into()
    } else if ci.is_nan() {
        format!("{m:.2} s")
    } else {
        format!("{m:.2} ± {ci:.2} s")
    }
}

/// The comparison tables, in Markdown.
pub fn markdown(controllers: &[Row], methods: &[Row]) -> String {
    let n = controllers.first().map_or(0, |r| r.trials.len());
    let mut md = String::new();
    let _ = writeln!(
        md,
        "## Controllers and pose methods through the cameras\n\n\
         Generated by `dualcam sim --all` (alone: `dualcam sim --compare --seeds {n}`). Each \
         variant flies the same step (from (10, −10, 120) cm and 15° of yaw to a hold at \
         1.5 m) through the rendered cameras (tracked at 20 Hz; the controllers also at 30 Hz), the tracker and the \
         estimator with the realism of `deploy/rigs/sim-real.toml`, over {n} seeds (each its \
         own noise, drops, calibration errors and gusts; the same seeds for every variant). \
         Held: the vehicle ended within {:.0} m of the target (else it flew away or out of \
         the cameras' view). Settled: its position stays within {:.0} cm of its own steady \
         position (the mean over the last 10 s; a calibration bias is not slow settling); the \
         mean settling time is over the runs that settled. Hover error: rms of the position \
         error against the target over the last 10 s, over the runs that held. ± is the 95 % \
         confidence interval of the mean (Student's t).\n",
        LOST_BEYOND,
        SETTLE_BAND * 100.0
    );
    let table = |md: &mut String, what: &str, rows: &[Row]| {
        let n = rows.first().map_or(0, |r| r.trials.len());
        let _ = writeln!(
            md,
            "| {what} | held | settled | settling time | hover error | poses lost |\n| --- | --- | --- | --- | --- | --- |"
        );
        for r in rows {
            let _ = writeln!(
                md,
                "| {} | {} of {n} | {} of {n} | {} | {} | {:.1} % |",
                r.label,
                r.held(),
                r.settled(),
                s_ci(r.settling()),
                cm_ci(r.hover()),
                r.invalid() * 100.0
            );
        }
        md.push('\n');
    };
    table(&mut md, "controller (two-camera poses)", controllers);
    for hz in ["20 Hz", "30 Hz"] {
        let rows: Vec<Row> = controllers
            .iter()
            .filter(|r| r.label.ends_with(hz))
            .cloned()
            .collect();
        let _ = writeln!(md, "At {hz}: {}\n", verdict(&rows));
    }
    table(&mut md, "pose method (backstepping)", methods);
    md.push_str(
        "The live set's hold (`dualcam up deploy/sim-real.toml`, measured with `dualcam \
         inspect`), with each pose method: `docs/sim-real-live.md`.\n",
    );
    md
}

/// What the controller rows say about the paper's claim.
pub fn verdict(rows: &[Row]) -> String {
    let find = |l: &str| rows.iter().find(|r| r.label.starts_with(l));
    let (Some(pd), Some(bs)) = (find("pd"), find("backstepping")) else {
        return String::new();
    };
    if pd.held() != bs.held() {
        let (more, less) = if bs.held() > pd.held() {
            (bs, pd)
        } else {
            (pd, bs)
        };
        return format!(
            "the paper (§3.5) says backstepping is much better than PD with noisy or delayed \
             data, considering the settling time. Here: {} held in {} of {} worlds, {} in {}.",
            more.label,
            more.held(),
            more.trials.len(),
            less.label,
            less.held()
        );
    }
    let ((pm, pc), (bm, bc)) = (pd.hover(), bs.hover());
    let ((ps, psc), (bss, bsc)) = (pd.settling(), bs.settling());
    let hover = if bm + bc < pm - pc {
        "backstepping holds closer than PD (the intervals do not overlap)"
    } else if pm + pc < bm - bc {
        "PD holds closer than backstepping (the intervals do not overlap)"
    } else {
        "their hover errors cannot be told apart at 95 %"
    };
    let settle = if bs.settled() > pd.settled() || (bss + bsc < ps - psc) {
        "backstepping settles sooner or more often"
    } else if pd.settled() > bs.settled() || (ps + psc < bss - bsc) {
        "PD settles sooner or more often"
    } else {
        "their settling cannot be told apart"
    };
    format!(
        "the paper (§3.5) says backstepping is much better than PD with noisy or delayed data, \
         considering the settling time. Here: {hover}; {settle}."
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn confidence_intervals_follow_students_t() {
        let (m, ci) = mean_ci(&[1.0, 2.0, 3.0, 4.0]);
        // sd = 1.29, n = 4: 3.182 · 1.29 / 2
        assert!((m - 2.5).abs() < 1e-12);
        assert!((ci - 3.182 * (5.0f64 / 3.0).sqrt() / 2.0).abs() < 1e-9);
        assert!(mean_ci(&[]).0.is_nan() && mean_ci(&[1.0]).1.is_nan());
        assert_eq!(t975(19), 2.093);
        assert_eq!(t975(100), 1.96);
    }

    #[test]
    fn the_verdict_reads_the_intervals() {
        let trial = |s: f64, h: f64| Trial {
            held: true,
            settling: Some(s),
            hover_rms: h,
            invalid: 0.0,
        };
        let row = |l: &str, v: &[(f64, f64)]| Row {
            label: l.into(),
            trials: v.iter().map(|&(s, h)| trial(s, h)).collect(),
        };
        let pd = row("pd", &[(5.0, 0.10), (5.5, 0.11), (6.0, 0.12)]);
        let bs = row("backstepping", &[(3.0, 0.02), (3.2, 0.021), (3.1, 0.022)]);
        let v = verdict(&[pd.clone(), bs.clone()]);
        assert!(v.contains("backstepping holds closer"), "{v}");
        let same = row("backstepping", &[(5.0, 0.10), (5.5, 0.11), (6.0, 0.12)]);
        let v = verdict(&[pd.clone(), same]);
        assert!(v.contains("cannot be told apart"), "{v}");
        let mut lost = bs.clone();
        lost.trials[0].held = false;
        let v = verdict(&[pd, lost]);
        assert!(
            v.contains("pd held in 3 of 3 worlds, backstepping in 2"),
            "{v}"
        );
    }
}
