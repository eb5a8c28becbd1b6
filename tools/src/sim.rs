//! `dualcam sim`: the lock-step simulator (`dualcam_sim`) from the command line: a named
//! scenario per figure of the paper, `--all` regenerating every one with the table of our
//! figures beside the paper's in `docs/`, `--compare`, and a mission flown on the truth.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use dualcam_model::vehicle::QuadParams;
use dualcam_plant::{Plant, State};
use dualcam_sim::{
    BUILTIN, Noise, RunResult, Sample, Scenario, builtin, default_coast, default_method, run_any,
    scenario_rig,
};

pub fn write_outputs(r: &RunResult, dir: &Path) -> anyhow::Result<(PathBuf, PathBuf)> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let csv = dir.join(format!("{}.csv", r.scenario.name));
    let mut out = String::from(
        "t_s,x_m,y_m,z_m,yaw_rad,pitch_rad,roll_rad,meas_x_m,meas_y_m,meas_z_m,meas_yaw_rad,u1,u2,u3,u4\n",
    );
    for s in &r.samples {
        let _ = writeln!(
            out,
            "{:.3},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.5},{:.5},{:.5},{:.5}",
            s.t,
            s.position.x,
            s.position.y,
            s.position.z,
            s.ypr[0],
            s.ypr[1],
            s.ypr[2],
            s.measured[0],
            s.measured[1],
            s.measured[2],
            s.measured[3],
            s.u[0],
            s.u[1],
            s.u[2],
            s.u[3]
        );
    }
    std::fs::write(&csv, out).with_context(|| format!("writing {}", csv.display()))?;
    let png = dir.join(format!("{}.png", r.scenario.name));
    let series =
        |f: &dyn Fn(&Sample) -> f64| r.samples.iter().map(|s| (s.t, f(s))).collect::<Vec<_>>();
    crate::plot::panels(
        &png,
        &format!("{}: {}", r.scenario.name, r.scenario.description),
        "t (s)",
        &[
            crate::plot::Panel {
                y_label: "position (cm)",
                series: vec![
                    ("x", series(&|s| s.position.x * 100.0)),
                    ("y", series(&|s| s.position.y * 100.0)),
                    ("z", series(&|s| s.position.z * 100.0)),
                ],
            },
            crate::plot::Panel {
                y_label: "angles (deg)",
                series: vec![
                    ("yaw", series(&|s| s.ypr[0].to_degrees())),
                    ("pitch", series(&|s| s.ypr[1].to_degrees())),
                    ("roll", series(&|s| s.ypr[2].to_degrees())),
                ],
            },
            crate::plot::Panel {
                y_label: "inputs u1..u4",
                series: vec![
                    ("u1 (m/s2)", series(&|s| s.u[0])),
                    ("u2", series(&|s| s.u[1])),
                    ("u3", series(&|s| s.u[2])),
                    ("u4", series(&|s| s.u[3])),
                ],
            },
        ],
    )?;
    Ok((csv, png))
}

/// Arguments of `dualcam sim`.
#[derive(Debug, clap::Args)]
pub struct SimArgs {
    /// A built-in scenario (fig3, fig5, fig7, fig8, fig16, fl-drift, marsupial).
    #[arg(long, conflicts_with_all = ["file", "all"])]
    pub scenario: Option<String>,
    /// A scenario TOML file.
    #[arg(long, conflicts_with = "all")]
    pub file: Option<PathBuf>,
    /// Fly a mission TOML file (modes and waypoints, §3.1) from the ground, with --controller.
    #[arg(long, conflicts_with_all = ["scenario", "file", "all"])]
    pub mission: Option<PathBuf>,
    /// Controller for --mission: pd, backstepping or feedback-linearising.
    #[arg(long, default_value = "backstepping")]
    pub controller: String,
    /// Every built-in scenario and the comparison of controllers and pose methods, and the
    /// tables in docs/sim-results.md.
    #[arg(long)]
    pub all: bool,
    /// Compare the controllers and the pose methods through the cameras over --seeds seeds
    /// (printed; --all also writes them).
    #[arg(long, conflicts_with_all = ["scenario", "file", "mission", "all"])]
    pub compare: bool,
    /// With --compare: fly every variant on the fusing estimator's state (the rig's IMU fused
    /// with the cameras) through the transmitter's arbiter.
    #[arg(long, requires = "compare")]
    pub fusion: bool,
    /// Seeds per variant of the comparison.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(2..=1000))]
    pub seeds: u64,
    /// Directory for CSV and PNG outputs.
    #[arg(long, default_value = "runs/sim")]
    pub out: PathBuf,
    /// Directory of the generated comparison table (with --all).
    #[arg(long, default_value = "docs")]
    pub docs: PathBuf,
    /// The vehicle's parameters come from the rig's `[vehicle]`.
    #[command(flatten)]
    pub rig: dualcam_model::rig::RigArg,
}

fn cm(v: f64) -> String {
    format!("{:.2} cm", v * 100.0)
}

fn settle(r: &RunResult) -> String {
    r.settling_time(0.02)
        .map_or("never (2 cm band)".into(), |t| format!("{t:.2} s"))
}

/// The lines of the comparison table for one scenario: (what, ours, paper).
fn table_rows(r: &RunResult, all: &[RunResult]) -> Vec<(String, String, String)> {
    let mut v = Vec::new();
    let name = r.scenario.name.as_str();
    let limits = format!("{:.2} of the limit", r.max_limit_ratio);
    match name {
        "fig7" => {
            let (zm, zs) = r.steady(|s| s.position.z);
            let (ym, ys) = r.steady(|s| s.ypr[0].to_degrees());
            v.push((
                "z steady-state mean / std".into(),
                format!("{:.1} / {:.2} cm", zm * 100.0, zs * 100.0),
                "150 / 1.7 cm".into(),
            ));
            v.push((
                "yaw steady-state mean / std".into(),
                format!("{ym:.2} / {ys:.2} deg"),
                "2.4 / 10.1 deg".into(),
            ));
        }
        "fig8" => {
            let cont = all.iter().find(|o| o.scenario.name == "fig5");
            v.push((
                "settling time, 15 Hz sampling".into(),
                settle(r),
                "longer than continuous (figure only)".into(),
            ));
            if let Some(c) = cont {
                v.push((
                    "settling time, continuous (fig5)".into(),
                    settle(c),
                    "(figure only)".into(),
                ));
            }
            v.push((
                "final position error".into(),
                cm(r.final_error()),
                "converges".into(),
            ));
        }
        "fig16" => {
            let ms = |f: &dyn Fn(&Sample) -> f64| r.steady(f);
            let (zm, zs) = ms(&|s| s.position.z * 100.0);
            let (xm, xs) = ms(&|s| s.position.x * 100.0);
            let (ym, ys) = ms(&|s| s.position.y * 100.0);
            let (am, asd) = ms(&|s| s.ypr[0].to_degrees());
            for (what, ours, paper) in [
                (
                    "z mean / std (second half)",
                    format!("{zm:.1} / {zs:.2} cm"),
                    "106 / 17.4 cm",
                ),
                (
                    "x mean / std",
                    format!("{xm:.2} / {xs:.2} cm"),
                    "-25.15 / 10.07 cm",
                ),
                (
                    "y mean / std",
                    format!("{ym:.2} / {ys:.2} cm"),
                    "-7.57 / 9.51 cm",
                ),
                (
                    "yaw mean / std",
                    format!("{am:.2} / {asd:.2} deg"),
                    "4.96 / 18.3 deg",
                ),
            ] {
                v.push((what.into(), ours, paper.into()));
            }
            if let Some(c) = r.vision {
                v.push((
                    "pose error: mean / max (valid poses)".into(),
                    format!(
                        "{} / {} ({} of {} valid)",
                        cm(c.error_sum / c.valid.max(1) as f64),
                        cm(c.error_max),
                        c.valid,
                        c.poses
                    ),
                    "- (the paper's Table 1: simulation only)".into(),
                ));
            }
        }
        "marsupial" => {
            let paper = "§6: future work (no figure)";
            if let Some(c) = &r.rover {
                v.push((
                    "following: rms / worst (in R)".into(),
                    format!("{} / {}", cm(c.follow_rms_m), cm(c.follow_max_m)),
                    paper.into(),
                ));
                v.push((
                    "landing: from the platform's centre / touchdown speed".into(),
                    c.touchdown.map_or("never touched down".into(), |t| {
                        format!(
                            "{} / {:.2} m/s{}",
                            cm(t.offset_m),
                            t.speed_m_s,
                            if t.on_platform { "" } else { " (beside it)" }
                        )
                    }),
                    paper.into(),
                ));
                v.push(("land-on aborts".into(), c.aborts.to_string(), paper.into()));
            }
        }
        "fl-drift" => {
            v.push((
                "horizontal drift after 10 s".into(),
                cm(r.horizontal_drift()),
                "drifts (eq. 20, no figure)".into(),
            ));
            v.push((
                "max tilt".into(),
                format!("{:.2} deg", r.max_tilt().to_degrees()),
                "-".into(),
            ));
        }
        _ => {
            v.push((
                "settling time (2 cm band)".into(),
                settle(r),
                "converges (figure only)".into(),
            ));
            v.push((
                "final position / yaw error".into(),
                format!(
                    "{} / {:.3} deg",
                    cm(r.final_error()),
                    r.final_yaw_error().to_degrees()
                ),
                "0 (figure only)".into(),
            ));
            v.push((
                "max tilt".into(),
                format!("{:.2} deg", r.max_tilt().to_degrees()),
                "-".into(),
            ));
        }
    }
    v.push((
        "largest input / eq. (32) limit".into(),
        limits,
        "<= 1".into(),
    ));
    v
}

fn print_summary(r: &RunResult, all: &[RunResult]) {
    println!("{}: {}", r.scenario.name, r.scenario.description);
    for (what, ours, paper) in table_rows(r, all) {
        println!("  {what:<36} ours {ours:<28} paper {paper}");
    }
    println!(
        "  {} plant steps at {} Hz in {:.3} s wall: {:.0}x real time",
        r.plant_steps,
        r.scenario.plant_rate,
        r.wall_s,
        r.speedup()
    );
    if let Some(c) = r.vision {
        println!(
            "  cameras: {} triggers, frames lost {} (ground) and {} (on-board); estimator: {} poses, {} valid, {} on the ground camera alone; pose error mean {} yaw {:.3} deg, max {}",
            c.triggers,
            c.dropped[0],
            c.dropped[1],
            c.poses,
            c.valid,
            c.fallback,
            cm(c.error_sum / c.valid.max(1) as f64),
            (c.yaw_error_sum / c.valid.max(1) as f64).to_degrees(),
            cm(c.error_max)
        );
    }
    if let Some(c) = &r.rover {
        println!("  {}", rover_line(c));
    }
}

/// The robot's line of a summary: the hold while following, the landing on it.
pub fn rover_line(c: &dualcam_sim::marsupial::RoverCounts) -> String {
    let landing = match c.touchdown {
        Some(t) => format!(
            "touched down {} at {} from the platform's centre at {:.2} m/s, {:.1} s after the land-on began",
            if t.on_platform {
                "on the platform"
            } else {
                "beside the platform"
            },
            cm(t.offset_m),
            t.speed_m_s,
            c.landing_time_s().unwrap_or(f64::NAN)
        ),
        None if c.gave_up => "gave the landing up".into(),
        None => "never touched down".into(),
    };
    format!(
        "robot: drove {:.1} m (its odometry {} off at the end); following: rms {} worst {} ({} samples); {landing}; {} abort(s){}",
        c.distance_m,
        cm(c.odometry_drift_m),
        cm(c.follow_rms_m),
        cm(c.follow_max_m),
        c.follow_samples,
        c.aborts,
        if c.floor_contact {
            "; the vehicle touched the floor"
        } else {
            ""
        }
    )
}

pub fn main(a: SimArgs) -> anyhow::Result<()> {
    if let Some(path) = &a.mission {
        let vehicle = a.rig.get().vehicle;
        return fly_mission(path, &a.controller, &a.out, vehicle);
    }
    if a.compare {
        let (c, m) = compared(a.rig.rig.as_ref(), a.seeds as usize, a.fusion)?;
        if a.fusion {
            println!("Every variant flown fused (IMU and cameras) through the transmitter.\n");
        }
        print!("{}", dualcam_sim::compare::markdown(&c, &m));
        return Ok(());
    }
    let mut scenarios: Vec<Scenario> = if a.all {
        BUILTIN
            .iter()
            .map(|(n, _)| builtin(n))
            .collect::<anyhow::Result<_>>()?
    } else if let Some(path) = &a.file {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading scenario {}", path.display()))?;
        vec![Scenario::parse(&text, &path.display().to_string())?]
    } else if let Some(name) = &a.scenario {
        vec![builtin(name)?]
    } else {
        bail!(
            "say which: --scenario NAME, --file PATH, --compare or --all (built-in: fig3, fig5, fig7, fig8, fig16, fl-drift, marsupial)"
        );
    };
    for s in &mut scenarios {
        s.rig_file = match (&a.rig.rig, &s.rig) {
            (Some(r), _) => r.clone(),
            (None, Some(path)) => {
                scenario_rig(path).with_context(|| format!("the rig of scenario {}", s.name))?
            }
            (None, None) => dualcam_model::rig::RigFile::default(),
        };
        s.vehicle = s.rig_file.vehicle;
    }
    let pb = dualcam_bench::util::progress(scenarios.len() as u64, "sim");
    let results: Vec<RunResult> = scenarios
        .iter()
        .map(|s| {
            let r = run_any(s);
            pb.inc(1);
            r
        })
        .collect::<anyhow::Result<_>>()?;
    pb.finish_and_clear();
    for r in &results {
        let (csv, png) = write_outputs(r, &a.out)?;
        print_summary(r, &results);
        println!("  wrote {} and {}", csv.display(), png.display());
    }
    if a.all {
        std::fs::create_dir_all(&a.docs)
            .with_context(|| format!("creating {}", a.docs.display()))?;
        let path = a.docs.join("sim-results.md");
        let mut md = String::from(
            "# Simulations of §3 against the paper\n\n\
             Generated by `dualcam sim --all`; do not edit by hand. Plant: the full model of \
             eqs. (3)–(13) with the §3.4 parameters, RK4 at 1 kHz. Measurement model and \
             choices: see `crates/sim/src/lib.rs`. fig16 flies through the rendered cameras, the \
             tracker and the estimator (`crates/sim/src/vision.rs`) with the camera and plant \
             realism of `deploy/rigs/sim-real.toml` (each level and its source is in that \
             file). The paper gives most results as figures only; where it prints a number it \
             is in the paper column.\n\n\
             | scenario | quantity | ours | paper |\n| --- | --- | --- | --- |\n",
        );
        for r in &results {
            for (what, ours, paper) in table_rows(r, &results) {
                let _ = writeln!(md, "| {} | {what} | {ours} | {paper} |", r.scenario.name);
            }
        }
        md.push('\n');
        let (c, m) = compared(a.rig.rig.as_ref(), a.seeds as usize, false)?;
        md.push_str(&dualcam_sim::compare::markdown(&c, &m));
        std::fs::write(&path, md).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// `dualcam_sim::compare::compare_with`, with a progress bar of its runs on a terminal.
fn compared(
    rig: Option<&dualcam_model::rig::RigFile>,
    seeds: usize,
    fused: bool,
) -> anyhow::Result<(
    Vec<dualcam_sim::compare::Row>,
    Vec<dualcam_sim::compare::Row>,
)> {
    let pb = dualcam_bench::util::progress(0, "compare");
    let rows = dualcam_sim::compare::compare_with(rig, seeds, fused, &|done, total| {
        pb.set_length(total);
        pb.set_position(done);
    });
    pb.finish_and_clear();
    rows
}

/// Flies a mission file from the ground in lock-step (plant 1 kHz, controller 30 Hz on the
/// truth, the live loop's rate) and writes its CSV and PNG.
fn fly_mission(
    path: &Path,
    controller: &str,
    out: &Path,
    vehicle: QuadParams,
) -> anyhow::Result<()> {
    use dualcam_controller::{flight::Flight, mission::Mission};
    let mission = Mission::load(path)?;
    let probe = Scenario {
        name: "mission".into(),
        vehicle,
        description: String::new(),
        controller: controller.into(),
        start: [0.0; 3],
        start_yaw_deg: 0.0,
        start_pitch_deg: 0.0,
        start_roll_deg: 0.0,
        target: [0.0; 3],
        target_yaw_deg: 0.0,
        duration: 1.0,
        plant_rate: 1000.0,
        control_rate: 30.0,
        position_rate: 0.0,
        delay: 0.0,
        noise: Noise::default(),
        velocity_filter: false,
        seed: 0,
        backstepping_k: 1.0,
        tilt_max_deg: 20.0,
        vision: false,
        method: default_method(),
        rig: None,
        fusion: false,
        coast_s: default_coast(),
        transmitter: false,
        faults: Vec::new(),
        mission: None,
        route: None,
        rover_speed: None,
        rig_file: Default::default(),
    };
    let kind = dualcam_model::kind::parse(&probe.controller)
        .map_err(|e| anyhow::anyhow!("--controller: {e}"))?;
    let p = vehicle;
    let mut plant = Plant::new(p, State::at(0.0, 0.0, 0.0), 0.001);
    plant.ground = Some(0.0);
    let mut flight = Flight::new(p, mission.clone(), dualcam_controller::make(kind, p));
    let dt = 1.0 / 30.0;
    let mut samples = Vec::new();
    let mut max_err: f64 = 0.0;
    let wall = std::time::Instant::now();
    let limit_s = mission.steps.iter().map(|s| s.timeout).sum::<f64>() + 10.0;
    let mut t = 0.0;
    while !flight.done() && t < limit_s {
        let out = flight.step(&plant.state().estimate(), dt);
        for _ in 0..33 {
            plant.step(out.forces);
        }
        t += 0.033;
        let s = *plant.state();
        if flight.step_index() > 0 {
            max_err = max_err.max((s.position - flight.setpoint().position).norm());
        }
        samples.push(Sample {
            t,
            position: s.position,
            ypr: [s.yaw(), s.pitch(), s.roll()],
            measured: [s.position.x, s.position.y, s.position.z, s.yaw()],
            u: out.u,
        });
    }
    let name = path
        .file_stem()
        .map_or("mission".into(), |n| n.to_string_lossy().into_owned());
    let r = RunResult {
        scenario: Scenario {
            name: name.clone(),
            description: format!("mission {} flown by {controller}", path.display()),
            duration: t,
            ..probe
        },
        samples,
        plant_steps: (t * 1000.0) as u64,
        wall_s: wall.elapsed().as_secs_f64(),
        max_limit_ratio: 0.0,
        vision: None,
        link: None,
        rover: None,
    };
    let (csv, png) = write_outputs(&r, out)?;
    let end = plant.state().position;
    println!(
        "mission {}: {} ({} steps) in {t:.1} s simulated; landed at ({:.1}, {:.1}, {:.1}) cm; largest distance from the setpoint {:.1} cm",
        path.display(),
        if flight.done() {
            "completed"
        } else {
            "NOT completed"
        },
        mission.steps.len(),
        end.x * 100.0,
        end.y * 100.0,
        end.z * 100.0,
        max_err * 100.0
    );
    println!("  wrote {} and {}", csv.display(), png.display());
    if !flight.done() {
        bail!(
            "the mission did not complete within {limit_s:.0} s (step {})",
            flight.step_index() + 1
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_demo_mission_flies_to_the_end() {
        let dir = tempfile::tempdir().unwrap();
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/missions/demo.toml");
        for controller in ["backstepping", "pd"] {
            fly_mission(&path, controller, dir.path(), QuadParams::PAPER).unwrap();
        }
        assert!(dir.path().join("demo.csv").is_file() && dir.path().join("demo.png").is_file());
        let e = fly_mission(&path, "pid", dir.path(), QuadParams::PAPER)
            .unwrap_err()
            .to_string();
        assert!(e.contains("--controller"), "{e}");
    }
}
