//! `dualcam bench marsupial`: the paper's §6 plan measured. The built-in `marsupial` scenario
//! (the ground camera on a robot that drives a racetrack, `deploy/rigs/sim-marsupial.toml`
//! with its realism, backstepping on the fused estimate in the robot's frame) over seeds at
//! each robot speed, and with the robot standing still as the baseline, in the same run.
//! Lock-step: the figures are the code's, the same on any machine.
//!
//! Per speed: the relative hold while following (rms and worst), the landing's distance
//! from the platform's centre, the touchdown's vertical speed, landings completed, aborts
//! (abort-and-climb: not a failure) and failed landings, and the time from the land-on step
//! to touchdown; each against the still robot's as a ratio.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Context;

use dualcam_sim::marsupial::RoverCounts;
use dualcam_sim::{RunResult, Scenario};

/// Arguments of `dualcam bench marsupial`.
#[derive(Debug, clap::Args)]
pub struct BenchMarsupialArgs {
    /// Seeds per speed.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=100))]
    pub seeds: u64,
    /// The robot's speeds, m/s (the still robot is flown besides, as the baseline).
    #[arg(long, value_delimiter = ',', default_value = "0.3,0.6",
          value_parser = dualcam_runtime::args::finite_in(0.01, 2.0))]
    pub speeds: Vec<f64>,
    /// Write the report here (markdown); printed either way.
    #[arg(long)]
    pub report: Option<PathBuf>,
}

/// The targets of the issue: a landing within this of the platform's centre at 0.3 m/s, m …
pub const LANDING_TARGET_M: f64 = 0.05;
/// … a touchdown slower than this, m/s …
pub const TOUCHDOWN_TARGET_M_S: f64 = 0.3;
/// … and a following error rms at most this at 0.6 m/s, m.
pub const FOLLOW_TARGET_M: f64 = 0.05;

/// The built-in marsupial flight with the robot at `speed` (0: standing) and `seed`.
pub fn scenario(speed: f64, seed: u64) -> anyhow::Result<Scenario> {
    let mut sc = dualcam_sim::builtin("marsupial")?;
    sc.rover_speed = Some(speed);
    sc.seed = seed;
    sc.name = format!("marsupial {speed} m/s seed {seed}");
    if let Some(path) = &sc.rig {
        sc.rig_file = dualcam_sim::scenario_rig(path)?;
        sc.vehicle = sc.rig_file.vehicle;
    }
    Ok(sc)
}

/// One speed's figures over its seeds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Figures {
    pub speed: f64,
    pub runs: usize,
    pub follow_rms_m: f64,
    pub follow_worst_m: f64,
    pub landed: usize,
    pub aborts: u32,
    pub failed: usize,
    pub offset_mean_m: f64,
    pub offset_worst_m: f64,
    pub touchdown_mean_m_s: f64,
    pub touchdown_worst_m_s: f64,
    pub landing_time_s: f64,
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// The figures of one speed's runs.
pub fn figures(speed: f64, counts: &[&RoverCounts]) -> Figures {
    let landed: Vec<&&RoverCounts> = counts.iter().filter(|c| c.landed()).collect();
    let offsets: Vec<f64> = landed
        .iter()
        .filter_map(|c| c.touchdown.map(|t| t.offset_m))
        .collect();
    let speeds: Vec<f64> = landed
        .iter()
        .filter_map(|c| c.touchdown.map(|t| t.speed_m_s))
        .collect();
    let times: Vec<f64> = landed.iter().filter_map(|c| c.landing_time_s()).collect();
    Figures {
        speed,
        runs: counts.len(),
        // the rms over every run's samples: the mean of the squares, weighted by samples
        follow_rms_m: {
            let n: u64 = counts.iter().map(|c| c.follow_samples).sum();
            let sq: f64 = counts
                .iter()
                .map(|c| c.follow_rms_m.powi(2) * c.follow_samples as f64)
                .sum();
            (sq / n.max(1) as f64).sqrt()
        },
        follow_worst_m: counts.iter().map(|c| c.follow_max_m).fold(0.0, f64::max),
        landed: landed.len(),
        aborts: counts.iter().map(|c| c.aborts).sum(),
        failed: counts.len() - landed.len(),
        offset_mean_m: mean(&offsets),
        offset_worst_m: offsets.iter().copied().fold(0.0, f64::max),
        touchdown_mean_m_s: mean(&speeds),
        touchdown_worst_m_s: speeds.iter().copied().fold(0.0, f64::max),
        landing_time_s: mean(&times),
    }
}

/// The report: one row per speed, the ratios against the still robot, the targets.
pub fn markdown(rows: &[Figures], seeds: u64) -> String {
    let cm = |v: f64| format!("{:.1}", v * 100.0);
    let base = rows.iter().find(|r| r.speed == 0.0);
    let ratio = |v: f64, b: Option<f64>| match b {
        Some(b) if b > 0.0 && v.is_finite() => format!("{:.2}", v / b),
        _ => "-".into(),
    };
    let mut md = String::new();
    let _ = writeln!(
        md,
        "| robot speed | following rms / worst, cm (× still) | landed / failed, aborts | on the platform: mean / worst from centre, cm (× still) | touchdown mean / worst, m/s | land step to touchdown, s (× still) |\n| --- | --- | --- | --- | --- | --- |"
    );
    for r in rows {
        let label = if r.speed == 0.0 {
            "still (baseline)".to_string()
        } else {
            format!("{:.1} m/s", r.speed)
        };
        let _ = writeln!(
            md,
            "| {label} | {} / {} ({}) | {} / {}, {} | {} / {} ({}) | {:.2} / {:.2} | {:.1} ({}) |",
            cm(r.follow_rms_m),
            cm(r.follow_worst_m),
            ratio(r.follow_rms_m, base.map(|b| b.follow_rms_m)),
            r.landed,
            r.failed,
            r.aborts,
            cm(r.offset_mean_m),
            cm(r.offset_worst_m),
            ratio(r.offset_mean_m, base.map(|b| b.offset_mean_m)),
            r.touchdown_mean_m_s,
            r.touchdown_worst_m_s,
            r.landing_time_s,
            ratio(r.landing_time_s, base.map(|b| b.landing_time_s)),
        );
    }
    let _ = writeln!(md, "\n{seeds} seeds per speed. Targets:");
    let at = |v: f64| rows.iter().find(|r| (r.speed - v).abs() < 1e-9);
    let verdict = |ok: Option<bool>| match ok {
        Some(true) => "met",
        Some(false) => "**not met**",
        None => "not flown",
    };
    let _ = writeln!(
        md,
        "- every landing on the platform within {} cm of its centre at 0.3 m/s: {}",
        cm(LANDING_TARGET_M),
        verdict(at(0.3).map(|r| r.failed == 0 && r.offset_worst_m <= LANDING_TARGET_M))
    );
    let _ = writeln!(
        md,
        "- every touchdown slower than {TOUCHDOWN_TARGET_M_S} m/s: {}",
        verdict(Some(
            rows.iter()
                .all(|r| r.touchdown_worst_m_s < TOUCHDOWN_TARGET_M_S)
        ))
    );
    let _ = writeln!(
        md,
        "- no failed landing (an abort-and-climb is not one): {}",
        verdict(Some(rows.iter().all(|r| r.failed == 0)))
    );
    let _ = writeln!(
        md,
        "- following rms at most {} cm at 0.6 m/s: {}",
        cm(FOLLOW_TARGET_M),
        verdict(at(0.6).map(|r| r.follow_rms_m <= FOLLOW_TARGET_M))
    );
    md
}

/// `dualcam bench marsupial`.
pub fn run(a: BenchMarsupialArgs) -> anyhow::Result<()> {
    let mut speeds = vec![0.0];
    speeds.extend(a.speeds.iter().copied().filter(|v| *v > 0.0));
    let mut jobs = Vec::new();
    for &v in &speeds {
        for seed in 1..=a.seeds {
            jobs.push(scenario(v, seed)?);
        }
    }
    let results: Vec<RunResult> = crate::util::run_scenarios(&jobs, "marsupial")?;
    let rows: Vec<Figures> = speeds
        .iter()
        .enumerate()
        .map(|(i, &v)| {
            let counts: Vec<&RoverCounts> = results
                [i * a.seeds as usize..(i + 1) * a.seeds as usize]
                .iter()
                .filter_map(|r| r.rover.as_ref())
                .collect();
            figures(v, &counts)
        })
        .collect();
    let mut md = String::from(
        "# The quadrotor follows the robot that carries the ground camera, and lands on it\n\n\
         Generated by `dualcam bench marsupial`; do not edit by hand. The built-in `marsupial` \
         scenario (`dualcam sim --scenario marsupial`): the robot of `deploy/rigs/sim-marsupial.toml` \
         (its wheels slipping, its odometry drifting) stands 6 s, then drives the racetrack of \
         `deploy/routes/marsupial.toml` at each speed; the vehicle takes off from its platform, \
         follows it 0.6 m above the platform for 25 s and lands on it while it drives \
         (`deploy/missions/marsupial.toml`), backstepping (k = 2.5) on the fused estimate of 30 Hz \
         vision in the robot's frame, through the rendered cameras with the realism of the rig. The hold is \
         measured from 3 s into the follow step, against the truth in the robot's frame; a \
         landing is on the platform when the vehicle comes to rest on it and never touched the \
         floor.\n\n",
    );
    md.push_str(&markdown(&rows, a.seeds));
    let _ = writeln!(
        md,
        "\n{}\n\n`{}`",
        crate::util::machine_description(),
        crate::util::command_line()
    );
    print!("{md}");
    if let Some(path) = &a.report {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        std::fs::write(path, &md).with_context(|| format!("writing {}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualcam_sim::marsupial::Touchdown;

    fn landed(offset: f64, speed: f64, aborts: u32) -> RoverCounts {
        RoverCounts {
            follow_rms_m: 0.02,
            follow_max_m: 0.05,
            follow_samples: 100,
            touchdown: Some(Touchdown {
                t_s: 40.0,
                offset_m: offset,
                speed_m_s: speed,
                on_platform: true,
            }),
            aborts,
            land_started_s: Some(35.0),
            rested: true,
            ..RoverCounts::default()
        }
    }

    #[test]
    fn the_figures_count_a_landing_beside_the_platform_as_failed_and_the_targets_say_so() {
        let good = landed(0.02, 0.15, 1);
        let mut beside = landed(0.4, 0.2, 0);
        beside.touchdown.as_mut().unwrap().on_platform = false;
        // touched the platform, climbed off and never came to rest: not a landing
        let mut airborne = landed(0.01, 0.1, 4);
        airborne.rested = false;
        airborne.gave_up = true;
        let f = figures(0.3, &[&good, &beside, &airborne]);
        assert_eq!((f.landed, f.failed, f.aborts), (1, 2, 5));
        assert_eq!(f.offset_worst_m, 0.02);
        assert!((f.landing_time_s - 5.0).abs() < 1e-12);
        let still = figures(0.0, &[&good]);
        let md = markdown(&[still, f], 2);
        assert!(md.contains("| still (baseline) |"), "{md}");
        assert!(
            md.contains("| 0.3 m/s | 2.0 / 5.0 (1.00) | 1 / 2, 5 |"),
            "{md}"
        );
        assert!(
            md.contains("within 5.0 cm of its centre at 0.3 m/s: **not met**"),
            "{md}"
        );
        assert!(md.contains("at 0.6 m/s: not flown"), "{md}");
    }
}
