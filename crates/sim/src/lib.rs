//! The lock-step simulator of `dualcam sim`: plant + measurement model + controller in
//! lock-step, in one process, faster than real time. One named scenario per figure of the paper; `--all` regenerates
//! every one and writes the table of our figures beside the paper's into `docs/`.
//!
//! Measurement model: the vision system measures x, y, z and yaw. Those channels are sampled
//! at `position-rate` (0: at every control step), delayed by `delay`, and disturbed by white
//! Gaussian noise of the given standard deviations (the paper's Fig. 7 "variances" are in cm
//! and degrees, so we read them as standard deviations). Their velocities are either the
//! truth at the sample instant (`velocity-filter = false`, the paper's continuous figures) or
//! an α–β filter over the sampled measurements (`true`, what the live estimator does). Roll,
//! pitch and the body rates come from the vehicle's own gyros (the attitude loop of every
//! flight controller), continuous and noise-free.

pub mod compare;
pub mod marsupial;
pub mod vision;

use std::path::Path;

use anyhow::bail;
use dualcam_controller::{
    Controller, ControllerKind, Estimate, InputLimits, Setpoint,
    backstepping::{Backstepping, BacksteppingGains},
    feedback_lin::FeedbackLinearising,
    pd::{Pd, PdGains},
};
use dualcam_model::filter::AlphaBeta;
use dualcam_model::frames::wrap_angle;
use dualcam_model::vehicle::{QuadParams, forces_from_inputs, saturate_forces};
use dualcam_plant::{Plant, State};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use serde::Deserialize;

/// Measurement noise, standard deviations.
#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct Noise {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub yaw_deg: f64,
}

/// A simulation scenario (a TOML file, or one of the built-in ones).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Scenario {
    pub name: String,
    /// The vehicle (the rig's, with `--rig`; the paper's otherwise).
    #[serde(skip)]
    pub vehicle: QuadParams,
    #[serde(default)]
    pub description: String,
    /// pd, backstepping or feedback-linearising.
    pub controller: String,
    /// Initial position, m.
    pub start: [f64; 3],
    #[serde(default)]
    pub start_yaw_deg: f64,
    #[serde(default)]
    pub start_pitch_deg: f64,
    #[serde(default)]
    pub start_roll_deg: f64,
    /// Target position, m.
    pub target: [f64; 3],
    #[serde(default)]
    pub target_yaw_deg: f64,
    /// Simulated seconds.
    pub duration: f64,
    #[serde(default = "default_plant_rate")]
    pub plant_rate: f64,
    #[serde(default = "default_plant_rate")]
    pub control_rate: f64,
    #[serde(default)]
    pub position_rate: f64,
    #[serde(default)]
    pub delay: f64,
    #[serde(default)]
    pub noise: Noise,
    #[serde(default)]
    pub velocity_filter: bool,
    #[serde(default)]
    pub seed: u64,
    /// Backstepping bandwidth k (1/s).
    #[serde(default = "default_k")]
    pub backstepping_k: f64,
    /// PD TiltMax, degrees (< 90).
    #[serde(default = "default_tilt")]
    pub tilt_max_deg: f64,
    /// Measure through the cameras: render, track and estimate at `position-rate` with the
    /// live services' code (see [`vision`]), instead of the noise model.
    #[serde(default)]
    pub vision: bool,
    /// The pose method with `vision` (two-camera, joint, direct, …).
    #[serde(default = "default_method")]
    pub method: String,
    /// A rig file whose vehicle and `[sim]` sections this scenario flies (the command
    /// line's `--rig` wins).
    #[serde(default)]
    pub rig: Option<String>,
    /// With `vision`: fly the fusing estimator's state (the rig's `[sim.imu]` IMU fused
    /// with the cameras' poses, `dualcam_estimator::fused`) instead of the poses alone.
    #[serde(default)]
    pub fusion: bool,
    /// With `fusion`: the longest flight on the prediction alone, s.
    #[serde(default = "default_coast")]
    pub coast_s: f64,
    /// With `vision`: send the commands through the live transmitter's arbiter (eq. 32,
    /// the rate limit, the watchdog's failsafe, the refusal of stale captures), as the live
    /// set does, instead of straight to the rotors.
    #[serde(default)]
    pub transmitter: bool,
    /// With `vision`: faults the cameras meet (frozen, a blob occluded).
    #[serde(default)]
    pub faults: Vec<crate::vision::Fault>,
    /// With `vision`: a mission file flown by the live controller's executor, instead of
    /// holding `target` (its set-points are in the robot's frame R with a `route`).
    #[serde(default)]
    pub mission: Option<String>,
    /// With `vision`, on a rig with a `[rover]`: the route the robot drives under the
    /// vehicle (see [`marsupial`]); `start`, `target` and the mission are then in R.
    #[serde(default)]
    pub route: Option<String>,
    /// Every moving segment of the route at this speed, m/s (0: the robot stands still, the
    /// baseline of `dualcam bench marsupial`).
    #[serde(default)]
    pub rover_speed: Option<f64>,
    /// The rig flown: its vehicle is `vehicle`, its `[sim.plant]` disturbs the plant, its
    /// `[sim.camera]` the cameras (with `vision`).
    #[serde(skip)]
    pub rig_file: dualcam_model::rig::RigFile,
}

/// A scenario's `coast-s` when it gives none.
pub fn default_coast() -> f64 {
    1.5
}

/// A scenario's `method` when it gives none.
pub fn default_method() -> String {
    "two-camera".into()
}

fn default_plant_rate() -> f64 {
    1000.0
}
fn default_k() -> f64 {
    1.0
}
fn default_tilt() -> f64 {
    20.0
}

/// The line of `key = …` in `text`, for error messages (0 when absent).
fn line_of_key(text: &str, key: &str) -> usize {
    text.lines()
        .position(|l| {
            let l = l.trim_start();
            l.strip_prefix(key)
                .is_some_and(|r| r.trim_start().starts_with('='))
        })
        .map_or(0, |i| i + 1)
}

impl Scenario {
    /// Parses and validates a scenario; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> anyhow::Result<Self> {
        let s: Scenario = dualcam_model::config::parse(text, file)?;
        s.validate().map_err(|(key, msg)| {
            anyhow::anyhow!("{file}:{}: field {key:?}: {msg}", line_of_key(text, key))
        })?;
        Ok(s)
    }

    fn validate(&self) -> Result<(), (&'static str, String)> {
        self.kind().map_err(|e| ("controller", e))?;
        if (self.mission.is_some() || self.route.is_some()) && !self.vision {
            return Err((
                "route",
                "a mission and a route need vision = true (they fly the cameras' loop)".into(),
            ));
        }
        if (self.fusion || self.transmitter || !self.faults.is_empty()) && !self.vision {
            return Err((
                "fusion",
                "fusion, transmitter and faults need vision = true (they act on the cameras' loop)"
                    .into(),
            ));
        }
        for f in &self.faults {
            if !(f.at_s.is_finite() && f.for_s.is_finite() && f.at_s >= 0.0 && f.for_s > 0.0) {
                return Err((
                    "faults",
                    format!(
                        "at-s {} for-s {}: a start ≥ 0 and a positive length, s",
                        f.at_s, f.for_s
                    ),
                ));
            }
            if f.blob.is_some_and(|b| !(1..=6).contains(&b)) {
                return Err((
                    "faults",
                    format!("blob {:?}: a blob's number, 1 to 6", f.blob),
                ));
            }
        }
        // every number's range, declared once
        use dualcam_model::config::Range;
        let ranges = [
            Range::closed("coast-s", self.coast_s, 0.0, 10.0, "s"),
            Range::closed(
                "rover-speed",
                self.rover_speed.unwrap_or(0.0),
                0.0,
                10.0,
                "m/s",
            )
            .hint("0: the robot stands"),
            Range::above("duration", self.duration, 0.0, 3600.0, "s"),
            Range::closed("plant-rate", self.plant_rate, 100.0, 100_000.0, "Hz")
                .hint("≥ 1000 for the paper's dynamics"),
            Range::above(
                "control-rate",
                self.control_rate,
                0.0,
                self.plant_rate,
                "Hz",
            )
            .hint("at most plant-rate"),
            Range::closed(
                "position-rate",
                self.position_rate,
                0.0,
                self.control_rate,
                "Hz",
            )
            .hint("at most control-rate; 0: every control step"),
            Range::below("delay", self.delay, 0.0, 10.0, "s"),
            Range::above("backstepping-k", self.backstepping_k, 0.0, 1000.0, "1/s"),
            Range::between("tilt-max-deg", self.tilt_max_deg, 0.0, 90.0, "deg"),
        ];
        if let Some(e) = dualcam_model::config::out_of_range(&ranges) {
            return Err(e);
        }
        let finite3 = |v: &[f64; 3]| v.iter().all(|x| x.is_finite());
        if !finite3(&self.start) {
            return Err((
                "start",
                format!("{:?} holds a non-finite number", self.start),
            ));
        }
        if !finite3(&self.target) {
            return Err((
                "target",
                format!("{:?} holds a non-finite number", self.target),
            ));
        }
        if self.target.iter().any(|v| v.abs() > 100.0) {
            return Err((
                "target",
                format!("{:?} m is unreachable (beyond 100 m)", self.target),
            ));
        }
        for (k, v) in [
            ("start-yaw-deg", self.start_yaw_deg),
            ("start-pitch-deg", self.start_pitch_deg),
            ("start-roll-deg", self.start_roll_deg),
            ("target-yaw-deg", self.target_yaw_deg),
        ] {
            if !v.is_finite() {
                return Err((k, format!("{v} is not a finite number")));
            }
        }
        let n = self.noise;
        if [n.x, n.y, n.z, n.yaw_deg]
            .iter()
            .any(|v| !(v.is_finite() && *v >= 0.0))
        {
            return Err((
                "noise",
                format!("{n:?}: standard deviations must be finite and ≥ 0"),
            ));
        }
        if self.vision {
            if self.position_rate <= 0.0 {
                return Err((
                    "position-rate",
                    "vision = true needs the cameras' trigger rate (Hz)".into(),
                ));
            }
            let n = self.noise;
            if n != Noise::default() || self.delay > 0.0 {
                return Err((
                    "noise",
                    "vision = true measures through the cameras: their noise and delay come from the rig's [sim.camera]; drop noise and delay".into(),
                ));
            }
        }
        self.pose_method().map_err(|e| ("method", e))?;
        Ok(())
    }

    fn setpoint(&self) -> Setpoint {
        let [x, y, z] = self.target;
        Setpoint::hold(x, y, z, self.target_yaw_deg.to_radians())
    }

    fn pose_method(&self) -> Result<dualcam_estimator::Method, String> {
        use clap::ValueEnum;
        dualcam_estimator::Method::from_str(&self.method, true).map_err(|_| {
            let names: Vec<String> = dualcam_estimator::Method::value_variants()
                .iter()
                .filter_map(|m| m.to_possible_value().map(|v| v.get_name().to_string()))
                .collect();
            format!(
                "{:?}: the pose methods are {}",
                self.method,
                names.join(", ")
            )
        })
    }

    fn kind(&self) -> Result<ControllerKind, String> {
        dualcam_model::kind::parse(&self.controller)
    }

    fn controller(&self, p: QuadParams) -> Box<dyn Controller + Send> {
        match self.kind().unwrap_or(ControllerKind::Backstepping) {
            ControllerKind::Pd => Box::new(Pd::new(
                p,
                PdGains {
                    tilt_max: self.tilt_max_deg.to_radians(),
                    ..PdGains::default()
                },
            )),
            ControllerKind::Backstepping => Box::new(Backstepping::new(
                p,
                BacksteppingGains {
                    k: self.backstepping_k,
                    ..Default::default()
                },
            )),
            ControllerKind::FeedbackLinearising => {
                Box::new(FeedbackLinearising::new(p, Default::default()))
            }
        }
    }
}

/// The built-in scenarios, one per figure of the paper.
pub const BUILTIN: &[(&str, &str)] = &[
    (
        "fig3",
        r#"
name = "fig3"
description = "PD from (40, 20, 60) cm to the origin, zero initial yaw and tilt (Fig. 3)"
controller = "pd"
start = [0.40, 0.20, 0.60]
target = [0.0, 0.0, 0.0]
duration = 20.0
"#,
    ),
    (
        "fig5",
        r#"
name = "fig5"
description = "backstepping from (20, 10, 100) cm to the origin, yaw -20 deg to 0 (Figs. 5, 6)"
controller = "backstepping"
start = [0.20, 0.10, 1.00]
start-yaw-deg = -20.0
target = [0.0, 0.0, 0.0]
duration = 20.0
"#,
    ),
    (
        "fig7",
        r#"
name = "fig7"
description = "backstepping with noise (x, y 0.5 cm; z 2 cm; yaw 1.5 deg), 100 -> 150 cm, yaw 30 deg to 0 (Fig. 7)"
controller = "backstepping"
start = [0.0, 0.0, 1.00]
start-yaw-deg = 30.0
target = [0.0, 0.0, 1.50]
duration = 30.0
position-rate = 30.0
velocity-filter = true
noise = { x = 0.005, y = 0.005, z = 0.02, yaw-deg = 1.5 }
seed = 7
"#,
    ),
    (
        "fig8",
        r#"
name = "fig8"
description = "backstepping as Fig. 5 with x, y, z (and yaw) sampled at 15 Hz, velocities from the samples (Fig. 8)"
controller = "backstepping"
start = [0.20, 0.10, 1.00]
start-yaw-deg = -20.0
target = [0.0, 0.0, 0.0]
duration = 20.0
position-rate = 15.0
velocity-filter = true
"#,
    ),
    (
        "fig16",
        r#"
name = "fig16"
description = "the paper's flight (Fig. 16): backstepping on the two-camera estimate, tracked at 20 Hz in 640x480 frames, tethered, with the camera and plant realism of deploy/rigs/sim-real.toml; holding (0, 0, 1.2 m), yaw 0"
controller = "backstepping"
start = [0.0, 0.0, 1.2]
target = [0.0, 0.0, 1.2]
duration = 60.0
position-rate = 20.0
vision = true
rig = "deploy/rigs/sim-real.toml"
seed = 16
"#,
    ),
    (
        "marsupial",
        r#"
name = "marsupial"
description = "the paper's §6 plan: the ground camera rides a robot driving a racetrack at 0.3 m/s; take off from its platform, follow it, land on it while it drives (backstepping on the fused estimate in the robot's frame, with the realism of deploy/rigs/sim-marsupial.toml)"
controller = "backstepping"
start = [0.0, 0.0, 0.4]
target = [0.0, 0.0, 1.0]
duration = 70.0
position-rate = 30.0
vision = true
fusion = true
rig = "deploy/rigs/sim-marsupial.toml"
mission = "deploy/missions/marsupial.toml"
route = "deploy/routes/marsupial.toml"
rover-speed = 0.3
backstepping-k = 2.5
seed = 41
"#,
    ),
    (
        "fl-drift",
        r#"
name = "fl-drift"
description = "feedback linearisation (outputs z, pitch, roll, yaw) from a 3 deg pitch, -2 deg roll: x-y drift of the zero dynamics (eq. 20, section 3.2)"
controller = "feedback-linearising"
start = [0.0, 0.0, 1.00]
start-pitch-deg = 3.0
start-roll-deg = -2.0
target = [0.0, 0.0, 1.00]
duration = 10.0
"#,
    ),
];

/// The shipped realistic rig (what `deploy/rigs/sim-real.toml` holds), for a built-in
/// scenario run away from the repository.
pub const SIM_REAL_RIG: &str = include_str!("../../../deploy/rigs/sim-real.toml");

/// Loads the rig a scenario names: the file, or the shipped copy of it (the realism and
/// marsupial rigs) when that path is not there.
pub fn scenario_rig(path: &str) -> anyhow::Result<dualcam_model::rig::RigFile> {
    let p = Path::new(path);
    if let Some(text) = shipped(path) {
        return Ok(dualcam_model::rig::parse(
            text,
            &format!("{path} (built in)"),
        )?);
    }
    Ok(dualcam_model::rig::load(p)?)
}

/// Looks up a built-in scenario.
pub fn builtin(name: &str) -> anyhow::Result<Scenario> {
    let Some((_, text)) = BUILTIN.iter().find(|(n, _)| *n == name) else {
        let names: Vec<_> = BUILTIN.iter().map(|(n, _)| *n).collect();
        bail!(
            "unknown scenario {name:?}; the built-in ones are {}",
            names.join(", ")
        );
    };
    Scenario::parse(text, &format!("<built-in {name}>"))
}

/// One recorded sample of a run.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    pub t: f64,
    pub position: Vector3<f64>,
    /// yaw, pitch, roll, rad.
    pub ypr: [f64; 3],
    pub measured: [f64; 4],
    pub u: [f64; 4],
}

impl Sample {
    /// The sample of the truth `s` at `t`.
    fn of(t: f64, s: &State, measured: [f64; 4], u: [f64; 4]) -> Self {
        Self {
            t,
            position: s.position,
            ypr: [s.yaw(), s.pitch(), s.roll()],
            measured,
            u,
        }
    }
}

/// Largest |u_i| / limit_i of one command.
fn limit_ratio(u: &[f64; 4], limits: &InputLimits) -> f64 {
    u.iter()
        .enumerate()
        .map(|(k, uk)| {
            uk / if *uk >= 0.0 {
                limits.hi[k]
            } else {
                limits.lo[k]
            }
        })
        .fold(0.0, f64::max)
}

/// What a run measured.
#[derive(Debug, Clone)]
pub struct RunResult {
    pub scenario: Scenario,
    pub samples: Vec<Sample>,
    /// Plant steps taken.
    pub plant_steps: u64,
    /// Wall time of the simulation loop, s.
    pub wall_s: f64,
    /// Largest |u_i| / limit_i over the run (≤ 1 means eq. 32 was respected).
    pub max_limit_ratio: f64,
    /// What the cameras and the estimator did (`vision` runs).
    pub vision: Option<crate::vision::VisionCounts>,
    /// What the fusing estimator and the transmitter did (`vision` runs with `fusion` or
    /// `transmitter`).
    pub link: Option<LinkCounts>,
    /// What the robot and the landing on it did (runs with a `route`).
    pub rover: Option<crate::marsupial::RoverCounts>,
}

/// The fusing estimator's and the transmitter's counts of a lock-step run.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct LinkCounts {
    /// Failsafe entries, when each began (simulated s), and commands refused for a capture
    /// older than the bound.
    pub failsafe_entries: u64,
    pub failsafe_at: Vec<f64>,
    pub stale_capture: u64,
    /// Commands forwarded.
    pub forwarded: u64,
    /// The fused poses (with `fusion`).
    pub fusion: Option<dualcam_estimator::fused::FuserCounts>,
    /// Largest and rms position error of the state flown against the truth at the instant
    /// the command was computed, m.
    pub flown_error_max: f64,
    pub flown_error_rms: f64,
}

impl RunResult {
    fn target(&self) -> Vector3<f64> {
        Vector3::from(self.scenario.target)
    }

    /// Position error at the end, m.
    pub fn final_error(&self) -> f64 {
        self.samples
            .last()
            .map_or(f64::NAN, |s| (s.position - self.target()).norm())
    }

    /// Yaw error at the end, rad.
    pub fn final_yaw_error(&self) -> f64 {
        self.samples.last().map_or(f64::NAN, |s| {
            wrap_angle(s.ypr[0] - self.scenario.target_yaw_deg.to_radians()).abs()
        })
    }

    /// First time after which the position error stays below `band` m (None: never).
    pub fn settling_time(&self, band: f64) -> Option<f64> {
        let target = self.target();
        let last_out = self
            .samples
            .iter()
            .rposition(|s| (s.position - target).norm() >= band);
        match last_out {
            None => Some(0.0),
            Some(i) if i + 1 < self.samples.len() => Some(self.samples[i + 1].t),
            Some(_) => None,
        }
    }

    /// Mean and standard deviation of `f` over the second half of the run.
    pub fn steady(&self, f: impl Fn(&Sample) -> f64) -> (f64, f64) {
        let half = &self.samples[self.samples.len() / 2..];
        let n = half.len() as f64;
        let mean = half.iter().map(&f).sum::<f64>() / n;
        let var = half.iter().map(|s| (f(s) - mean).powi(2)).sum::<f64>() / n;
        (mean, var.sqrt())
    }

    /// Largest tilt (angle of the body z axis from vertical), rad.
    pub fn max_tilt(&self) -> f64 {
        self.samples
            .iter()
            .map(|s| (s.ypr[1].cos() * s.ypr[2].cos()).clamp(-1.0, 1.0).acos())
            .fold(0.0, f64::max)
    }

    /// Horizontal distance from the start at the end, m.
    pub fn horizontal_drift(&self) -> f64 {
        let s = self.samples.last().map_or(Vector3::zeros(), |s| s.position);
        ((s.x - self.scenario.start[0]).powi(2) + (s.y - self.scenario.start[1]).powi(2)).sqrt()
    }

    /// Simulated seconds per wall second.
    pub fn speedup(&self) -> f64 {
        self.scenario.duration / self.wall_s.max(1e-9)
    }
}

/// Runs a scenario, through the cameras when it says `vision`.
pub fn run_any(sc: &Scenario) -> anyhow::Result<RunResult> {
    if sc.vision {
        let table = dualcam_tracker::table::ColorTable::parse(
            crate::vision::SIM_TABLE,
            "deploy/colors/sim.txt",
        )
        .map_err(|e| anyhow::anyhow!("colour table {e}"))?;
        run_vision(sc, &table, "deploy/colors/sim.txt")
    } else {
        Ok(run(sc))
    }
}

/// The plant of a scenario at its start (given in R when a robot carries the camera).
fn plant_of(sc: &Scenario, rover: Option<&crate::marsupial::RoverRun>) -> Plant {
    let state = State::at(sc.start[0], sc.start[1], sc.start[2]).with_attitude(
        sc.start_yaw_deg.to_radians(),
        sc.start_pitch_deg.to_radians(),
        sc.start_roll_deg.to_radians(),
    );
    let state = rover.map_or(state, |r| r.to_world(&state));
    let mut real = sc.rig_file.sim.plant.clone();
    // each seed of a scenario meets its own gusts
    real.seed ^= sc.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    Plant::new(sc.vehicle, state, 1.0 / sc.plant_rate).with_realism(&real)
}

/// Runs a `vision` scenario: the controller steps on each pose the estimator gives, as the
/// live controller does (its step the time between the poses' captures), and its command
/// holds between them. With `fusion`, the poses are the fusing estimator's (the rig's IMU
/// sampled at every plant step), and it coasts through vision gaps; with `transmitter`, the
/// commands pass the live transmitter's arbiter (limits, rate limit, watchdog, stale
/// captures) on their way to the rotors.
pub fn run_vision(
    sc: &Scenario,
    table: &dualcam_tracker::table::ColorTable,
    table_name: &str,
) -> anyhow::Result<RunResult> {
    use dualcam_estimator::fused::{Fuser, FuserConfig};
    use dualcam_transmitter::arbiter::{Arbiter, ArbiterConfig};
    let p = sc.vehicle;
    let limits = InputLimits::eq32(&p);
    let dt = 1.0 / sc.plant_rate;
    let mut rover = sc.rover_run()?;
    let mut plant = plant_of(sc, rover.as_ref());
    let mut controller = sc.controller(p);
    let mut flight = match &sc.mission {
        Some(path) => {
            let mission = shipped_mission(path)?;
            // flown on a robot: its take-off and landing are on the rig's platform
            if rover.is_some()
                && let Some(spec) = &sc.rig_file.rover
            {
                mission
                    .check_platform(spec)
                    .map_err(|e| anyhow::anyhow!("{}: mission {path}: {e}", sc.name))?;
            }
            Some(dualcam_controller::flight::Flight::new(
                p,
                mission,
                sc.controller(p),
            ))
        }
        None => None,
    };
    let setpoint = sc.setpoint();
    let mut flown = dualcam_model::estimate::Estimate::default();
    let method = sc.pose_method().map_err(anyhow::Error::msg)?;
    let mut vision = crate::vision::VisionLoop::new(
        &sc.rig_file,
        table,
        table_name,
        method,
        dualcam_camera::render::RenderConfig::default().noise_std,
        sc.seed,
    )?;
    vision.faults = sc.faults.clone();
    let period = 1.0 / sc.position_rate;
    let mut fuser = sc.fusion.then(|| {
        Fuser::new(
            FuserConfig {
                coast_ns: (sc.coast_s * 1e9) as u64,
                period_ns: (period * 1e9) as u64,
                ..FuserConfig::default()
            },
            p.g,
        )
    });
    // the rig's IMU, one sample per plant step, seeded per run
    let mut imu_cfg = sc.rig_file.sim.imu.clone();
    imu_cfg.rate_hz = sc.plant_rate;
    imu_cfg.seed ^= sc.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    let mut imu = dualcam_plant::imu::ImuModel::new(&imu_cfg, p.mass * p.g);
    let mut arbiter = sc.transmitter.then(|| {
        let mut a = Arbiter::new(p, ArbiterConfig::default(), 1);
        a.set_armed(true);
        a
    });
    let secs = |ns: u64| ns as f64 * 1e-9;
    let mut next_trigger = 0.0;
    let mut last_capture: Option<u64> = None;
    let mut current: Option<[f64; 4]> = None;
    let mut forces = [p.hover_force(); 4];
    let mut u = [p.g, 0.0, 0.0, 0.0];
    let mut samples = Vec::with_capacity((sc.duration * 100.0) as usize + 2);
    let mut max_ratio: f64 = 0.0;
    let mut link = LinkCounts::default();
    let (mut flown_sq, mut flown_n) = (0.0, 0u64);
    let total = (sc.duration / dt).round() as u64;
    let record_every = (sc.plant_rate / 100.0).round().max(1.0) as u64;
    let start = std::time::Instant::now();
    for i in 0..=total {
        let t = i as f64 * dt;
        let now_ns = crate::vision::ns(t);
        let s_world = *plant.state();
        // what the cameras see and the estimator measures: the state in R when a robot
        // carries the ground camera
        let s = rover.as_ref().map_or(s_world, |r| r.to_rover(&s_world));
        if t + 1e-12 >= next_trigger {
            vision.capture(t, &s);
            next_trigger += period;
        }
        let mut poses = vision.poll(t);
        if let Some(f) = fuser.as_mut() {
            poses = poses.iter().map(|p| f.on_pose(p)).collect();
            poses.extend(f.coast());
        }
        for pose in poses {
            let mut est = dualcam_controller::service::estimate_of(&pose);
            if pose.valid != 1 || !est.is_finite() {
                continue;
            }
            if let Some(r) = &rover {
                // the robot's own motion, from its odometry, fed forward
                est.disturbance += r.feedforward(&est);
            }
            flown = est;
            let step = last_capture
                .map(|c| pose.trace.capture_ns.saturating_sub(c) as f64 * 1e-9)
                .filter(|d| *d > 0.0 && *d < 0.5)
                .unwrap_or(period);
            last_capture = Some(pose.trace.capture_ns);
            current = Some([
                pose.position[0],
                pose.position[1],
                pose.position[2],
                pose.yaw_pitch_roll[0],
            ]);
            let e = (Vector3::from(pose.position) - s.position).norm();
            link.flown_error_max = link.flown_error_max.max(e);
            flown_sq += e * e;
            flown_n += 1;
            let cmd = match flight.as_mut() {
                Some(f) => f.step(&est, step).u,
                None => controller.step(&est, &setpoint, step),
            };
            max_ratio = max_ratio.max(limit_ratio(&cmd, &limits));
            let out = match arbiter.as_mut() {
                Some(a) => a.on_command(
                    &dualcam_ipc::ControlCommand {
                        trace: pose.trace,
                        generation: 1,
                        valid: 1,
                        u: cmd,
                        ..Default::default()
                    },
                    secs(now_ns),
                ),
                None => Some(cmd),
            };
            if let Some(out) = out {
                u = out;
                forces = saturate_forces(&p, forces_from_inputs(&p, u));
            }
        }
        let entries = arbiter.as_ref().map_or(0, |a| a.counters.failsafe_entries);
        if let Some(fs) = arbiter.as_mut().and_then(|a| a.tick(secs(now_ns))) {
            u = fs;
            forces = saturate_forces(&p, forces_from_inputs(&p, u));
        }
        if arbiter
            .as_ref()
            .is_some_and(|a| a.counters.failsafe_entries > entries)
        {
            link.failsafe_at.push(t);
        }
        if i % record_every == 0 {
            samples.push(Sample::of(t, &s, current.unwrap_or([f64::NAN; 4]), u));
        }
        if !s.is_finite() {
            bail!("{}: the vehicle's state diverged at t = {t:.2} s", sc.name);
        }
        if let Some(r) = rover.as_mut() {
            let (mode, sp, landing) = flight.as_ref().map_or(
                (
                    dualcam_ipc::FlightMode::Hover,
                    setpoint.position,
                    (dualcam_controller::landing::Phase::Align, 0),
                ),
                |f| {
                    (
                        f.mode(),
                        f.setpoint().position,
                        (f.landing().phase, f.landing().aborts),
                    )
                },
            );
            r.observe(t, &s_world, mode, &sp, landing);
            // the platform is the ground when the vehicle is over it
            let under = r.surface(&s_world);
            plant.ground = Some(under.z);
            plant.ground_velocity = under.velocity;
            plant.ground_yaw_rate = under.yaw_rate;
        }
        if i < total {
            plant.step(forces);
            if let Some(r) = rover.as_mut() {
                r.step(dt);
            }
            if let Some(f) = fuser.as_mut() {
                let st = plant.state();
                let applied = plant.forces();
                let thrust: f64 = applied.iter().sum();
                let (gyro, accel) = imu.sample(&st.body_rates, &plant.specific_force(), thrust);
                let (gyro, accel) = match rover.as_mut() {
                    Some(r) => r.imu_in_rover(&flown, gyro, accel, dt),
                    None => (gyro, accel),
                };
                f.on_thrust(now_ns, thrust / p.mass);
                f.on_imu(&dualcam_ipc::Imu {
                    stamp_ns: crate::vision::ns(t + dt),
                    sim_time_ns: ((t + dt) * 1e9) as u64,
                    seq: i,
                    gyro: gyro.into(),
                    accel: accel.into(),
                    source: 0,
                });
            }
        }
    }
    // what was still on its way at the end is counted, not flown
    vision.poll(sc.duration + 1.0);
    if let Some(a) = &arbiter {
        link.failsafe_entries = a.counters.failsafe_entries;
        link.stale_capture = a.counters.stale_capture;
        link.forwarded = a.counters.forwarded;
    }
    link.fusion = fuser.map(|f| f.counts);
    link.flown_error_rms = (flown_sq / flown_n.max(1) as f64).sqrt();
    Ok(RunResult {
        scenario: sc.clone(),
        samples,
        plant_steps: total,
        wall_s: start.elapsed().as_secs_f64(),
        max_limit_ratio: max_ratio,
        vision: Some(vision.counts),
        link: (sc.fusion || sc.transmitter).then_some(link),
        rover: rover.map(|r| r.counts),
    })
}

/// The shipped files a built-in scenario names, for a run away from the repository.
const SHIPPED: &[(&str, &str)] = &[
    ("deploy/rigs/sim-real.toml", SIM_REAL_RIG),
    (
        "deploy/missions/marsupial.toml",
        include_str!("../../../deploy/missions/marsupial.toml"),
    ),
    (
        "deploy/routes/marsupial.toml",
        include_str!("../../../deploy/routes/marsupial.toml"),
    ),
    (
        "deploy/rigs/sim-marsupial.toml",
        include_str!("../../../deploy/rigs/sim-marsupial.toml"),
    ),
];

/// The shipped copy of `path`, when that path is not there and a copy is shipped.
fn shipped(path: &str) -> Option<&'static str> {
    if Path::new(path).exists() {
        return None;
    }
    SHIPPED.iter().find(|(n, _)| *n == path).map(|(_, t)| *t)
}

/// The text of `path`, or the shipped copy of it when that path is not there.
fn shipped_text(path: &str) -> anyhow::Result<(String, String)> {
    if let Some(text) = shipped(path) {
        return Ok((text.to_string(), format!("{path} (built in)")));
    }
    let text = std::fs::read_to_string(path)
        .map_err(|e| anyhow::anyhow!("cannot read {path}: {e} (give a path from here)"))?;
    Ok((text, path.to_string()))
}

fn shipped_mission(path: &str) -> anyhow::Result<dualcam_controller::mission::Mission> {
    let (text, name) = shipped_text(path)?;
    Ok(dualcam_controller::mission::Mission::parse(&text, &name)?)
}

impl Scenario {
    /// The robot of a scenario with a `route`, on its rig's `[rover]`.
    fn rover_run(&self) -> anyhow::Result<Option<crate::marsupial::RoverRun>> {
        let Some(path) = &self.route else {
            return Ok(None);
        };
        let Some(spec) = self.rig_file.rover else {
            bail!(
                "{}: route {path} needs a rig with a [rover] section ({} has none; see deploy/rigs/sim-marsupial.toml)",
                self.name,
                self.rig_file.source
            );
        };
        let (text, name) = shipped_text(path)?;
        let mut route = dualcam_rover::Route::parse(&text, &name)?;
        match self.rover_speed {
            Some(0.0) => route = dualcam_rover::Route::still(),
            Some(v) => route = route.at_speed(v),
            None => {}
        }
        let tau = self.fusion.then(|| {
            dualcam_estimator::fused::FuserConfig::default()
                .filter
                .disturbance_tau_s
        });
        Ok(Some(crate::marsupial::RoverRun::new(
            spec,
            route,
            self.seed,
            self.vehicle,
            tau,
        )))
    }
}

/// Runs a scenario of the noise model.
pub fn run(sc: &Scenario) -> RunResult {
    let p = sc.vehicle;
    let limits = InputLimits::eq32(&p);
    let dt = 1.0 / sc.plant_rate;
    let mut plant = plant_of(sc, None);
    let mut controller = sc.controller(p);
    let setpoint = sc.setpoint();
    let mut rng = rand::rngs::StdRng::seed_from_u64(sc.seed);
    let gauss = |sd: f64| Normal::new(0.0, sd.max(0.0)).unwrap_or(Normal::new(0.0, 0.0).unwrap());
    let noise = [
        gauss(sc.noise.x),
        gauss(sc.noise.y),
        gauss(sc.noise.z),
        gauss(sc.noise.yaw_deg.to_radians()),
    ];

    let steps_per_control = (sc.plant_rate / sc.control_rate).round().max(1.0) as u64;
    let control_dt = steps_per_control as f64 * dt;
    let sample_period = if sc.position_rate > 0.0 {
        1.0 / sc.position_rate
    } else {
        0.0
    };
    // measurements in flight: (available at, x, y, z, yaw, true velocities at the sample)
    let mut pipeline: std::collections::VecDeque<(f64, [f64; 4], [f64; 4])> = Default::default();
    let mut current: Option<([f64; 4], [f64; 4])> = None;
    let mut next_sample = 0.0;
    let mut last_sample_t: Option<f64> = None;
    let mut filters = [
        AlphaBeta::new(0.5, 0.15),
        AlphaBeta::new(0.5, 0.15),
        AlphaBeta::new(0.5, 0.15),
        AlphaBeta::new(0.5, 0.15).angular(),
    ];
    let mut forces = [p.hover_force(); 4];
    let mut u = [p.g, 0.0, 0.0, 0.0];
    let mut samples = Vec::with_capacity((sc.duration * 100.0) as usize + 2);
    let mut max_ratio: f64 = 0.0;
    let total = (sc.duration / dt).round() as u64;
    let record_every = (sc.plant_rate / 100.0).round().max(1.0) as u64;
    let start = std::time::Instant::now();
    for i in 0..=total {
        let t = i as f64 * dt;
        let s = *plant.state();
        if i % steps_per_control == 0 {
            // the camera samples the truth
            if t + 1e-12 >= next_sample {
                let v = s.world_velocity();
                let er = s.euler_rates();
                let mut m = [s.position.x, s.position.y, s.position.z, s.yaw()];
                for (k, mk) in m.iter_mut().enumerate() {
                    *mk += noise[k].sample(&mut rng);
                }
                pipeline.push_back((t + sc.delay, m, [v.x, v.y, v.z, er.z]));
                next_sample = if sample_period > 0.0 {
                    next_sample + sample_period
                } else {
                    t
                };
            }
            while pipeline.front().is_some_and(|(at, _, _)| *at <= t + 1e-12) {
                let (at, m, v) = pipeline.pop_front().unwrap_or_default();
                let vel = if sc.velocity_filter {
                    let sdt = last_sample_t.map_or(0.0, |lt| at - lt);
                    let mut out = [0.0; 4];
                    for k in 0..4 {
                        out[k] = filters[k].update(m[k], sdt).1;
                    }
                    out
                } else {
                    v
                };
                last_sample_t = Some(at);
                current = Some((m, vel));
            }
            if let Some((m, vel)) = current {
                let est = Estimate {
                    position: Vector3::new(m[0], m[1], m[2]),
                    velocity: Vector3::new(vel[0], vel[1], vel[2]),
                    euler: Vector3::new(s.roll(), s.pitch(), m[3]),
                    euler_rates: {
                        let er = s.euler_rates();
                        Vector3::new(er.x, er.y, vel[3])
                    },
                    disturbance: Vector3::zeros(),
                };
                u = controller.step(&est, &setpoint, control_dt);
                max_ratio = max_ratio.max(limit_ratio(&u, &limits));
                forces = saturate_forces(&p, forces_from_inputs(&p, u));
            }
        }
        if i % record_every == 0 {
            samples.push(Sample::of(t, &s, current.map_or([f64::NAN; 4], |c| c.0), u));
        }
        if i < total {
            plant.step(forces);
        }
    }
    RunResult {
        scenario: sc.clone(),
        samples,
        plant_steps: total,
        wall_s: start.elapsed().as_secs_f64(),
        max_limit_ratio: max_ratio,
        vision: None,
        link: None,
        rover: None,
    }
}

/// Writes the run's CSV (SI units) and PNG.
#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(name: &str) -> RunResult {
        run(&builtin(name).unwrap())
    }

    #[test]
    fn fig3_pd_converges() {
        let r = scenario("fig3");
        // 2 cm: well under the 2.5 cm radius of a blob, i.e. below what the cameras resolve
        assert!(r.final_error() < 0.02, "final error {}", r.final_error());
        assert!(
            r.settling_time(0.02).is_some_and(|t| t < 15.0),
            "{:?}",
            r.settling_time(0.02)
        );
        assert!(r.max_limit_ratio <= 1.0 + 1e-12);
    }

    #[test]
    fn fig5_backstepping_converges_with_yaw() {
        let r = scenario("fig5");
        assert!(r.final_error() < 0.01, "final error {}", r.final_error());
        assert!(r.final_yaw_error() < 0.5f64.to_radians());
        assert!(r.max_limit_ratio <= 1.0 + 1e-12);
    }

    #[test]
    fn fig7_noisy_flight_stays_bounded_near_the_target() {
        let r = scenario("fig7");
        let (zm, zs) = r.steady(|s| s.position.z);
        let (ym, ys) = r.steady(|s| s.ypr[0]);
        // bounded: the mean within 2 cm of 150 cm, the spread below the paper's 1.7 cm x 3
        assert!((zm - 1.5).abs() < 0.02 && zs < 0.05, "z {zm} ± {zs}");
        assert!(
            ym.abs() < 3f64.to_radians() && ys < 5f64.to_radians(),
            "yaw {ym} ± {ys}"
        );
        let (xm, xs) = r.steady(|s| s.position.x);
        assert!(xm.abs() < 0.05 && xs < 0.05, "x {xm} ± {xs}");
        assert!(r.max_limit_ratio <= 1.0 + 1e-12);
    }

    #[test]
    fn fig8_sampling_at_15hz_converges_but_settles_later() {
        let sampled = scenario("fig8");
        let continuous = scenario("fig5");
        assert!(sampled.final_error() < 0.02, "{}", sampled.final_error());
        let (ts, tc) = (sampled.settling_time(0.01), continuous.settling_time(0.01));
        assert!(
            ts.unwrap() >= tc.unwrap(),
            "15 Hz {ts:?} vs continuous {tc:?}"
        );
    }

    #[test]
    fn feedback_linearisation_drifts_and_backstepping_does_not() {
        let fl = scenario("fl-drift");
        assert!(
            fl.horizontal_drift() > 0.3,
            "drift {}",
            fl.horizontal_drift()
        );
        // same start under backstepping returns to the target
        let mut sc = builtin("fl-drift").unwrap();
        sc.controller = "backstepping".into();
        sc.duration = 20.0;
        let bs = run(&sc);
        assert!(
            bs.final_error() < 0.02,
            "backstepping error {}",
            bs.final_error()
        );
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(24))]
        #[test]
        fn backstepping_converges_from_random_starts(
            x in -0.5f64..0.5, y in -0.5f64..0.5, z in 0.3f64..1.5,
            yaw in -30.0f64..30.0, pitch in -5.0f64..5.0, roll in -5.0f64..5.0,
        ) {
            // the region: within 50 cm horizontally and 20..150 cm of the target altitude,
            // yaw within ±30°, tilt within ±5°
            let mut sc = builtin("fig5").unwrap();
            sc.start = [x, y, z];
            sc.start_yaw_deg = yaw;
            sc.start_pitch_deg = pitch;
            sc.start_roll_deg = roll;
            sc.target = [0.0, 0.0, 1.0];
            sc.duration = 25.0;
            let r = run(&sc);
            proptest::prop_assert!(r.final_error() < 0.02, "final error {}", r.final_error());
            proptest::prop_assert!(r.max_limit_ratio <= 1.0 + 1e-12);
        }
    }

    /// The marsupial flight, shortened: the robot drives from the start (the vehicle takes
    /// off from a moving platform), a follow of 8 s, the landing on it while it drives.
    #[test]
    fn the_vehicle_takes_off_from_the_moving_robot_follows_it_and_lands_on_it() {
        let dir = tempfile::tempdir().unwrap();
        let mission = dir.path().join("m.toml");
        let route = dir.path().join("r.toml");
        std::fs::write(
            &mission,
            std::fs::read_to_string("../../deploy/missions/marsupial.toml")
                .unwrap()
                .replace("duration = 25.0", "duration = 8.0"),
        )
        .unwrap();
        std::fs::write(
            &route,
            std::fs::read_to_string("../../deploy/routes/marsupial.toml")
                .unwrap()
                .replace("duration = 6.0", "duration = 0.0"),
        )
        .unwrap();
        let mut sc = builtin("marsupial").unwrap();
        sc.rig_file = scenario_rig("../../deploy/rigs/sim-marsupial.toml").unwrap();
        sc.vehicle = sc.rig_file.vehicle;
        sc.mission = Some(mission.display().to_string());
        sc.route = Some(route.display().to_string());
        sc.duration = 25.0;
        let r = run_any(&sc).unwrap();
        let c = r.rover.unwrap();
        let t = c.touchdown.expect("it touched down");
        assert!(c.landed() && t.on_platform && !c.floor_contact, "{c:?}");
        assert!(t.offset_m < 0.05, "{c:?}");
        assert!(t.speed_m_s < 0.3, "{c:?}");
        // it followed the robot, which drove on (0.3 m/s for about 20 s)
        assert!(c.distance_m > 4.0, "{c:?}");
        assert!(c.follow_samples > 1000 && c.follow_rms_m < 0.08, "{c:?}");
        // resting on the platform, it rides it: at the end it is where the platform is
        let last = r.samples.last().unwrap();
        assert!(
            last.position.x.hypot(last.position.y) < 0.06 && (last.position.z - 0.4).abs() < 0.01,
            "{:?}",
            last.position
        );
        // a route on a rig without a robot is refused by name
        let mut bare = sc.clone();
        bare.rig_file = dualcam_model::rig::RigFile::default();
        let e = run_any(&bare).err().unwrap().to_string();
        assert!(e.contains("needs a rig with a [rover] section"), "{e}");
    }

    /// fig16 cut to `duration` s, with `seed`.
    fn fig16_for(duration: f64, seed: u64) -> Scenario {
        let mut sc = builtin("fig16").unwrap();
        sc.rig_file = scenario_rig(sc.rig.as_deref().unwrap()).unwrap();
        sc.vehicle = sc.rig_file.vehicle;
        sc.duration = duration;
        sc.seed = seed;
        sc
    }

    #[test]
    fn fig16_flies_through_the_cameras_with_realistic_errors_and_its_counts_add_up() {
        let r = run_any(&fig16_for(10.0, 16)).unwrap();
        let c = r.vision.unwrap();
        // 20 Hz for 10 s, both cameras' frames; a few lost (1 % drop rate)
        assert_eq!(c.triggers, 201);
        assert!(c.dropped[0] + c.dropped[1] > 0, "{c:?}");
        assert!(c.poses <= c.triggers && c.valid <= c.poses, "{c:?}");
        // a pose for each ground frame that arrived (a lost on-board partner falls back)
        assert_eq!(c.poses, c.triggers - c.dropped[0], "{c:?}");
        assert!(c.valid as f64 > 0.95 * c.poses as f64, "{c:?}");
        // the old perfect cameras gave 0.02 cm; the calibration errors and the light give
        // errors of the real world's scale, still within a few cm
        let mean = c.error_sum / c.valid as f64;
        assert!(mean > 0.003 && mean < 0.03, "pose error {mean} m");
        // it holds: within 40 cm of the target all along (the tether and the calibration
        // bias pull it off by tens of cm, as in the paper)
        let worst = r
            .samples
            .iter()
            .map(|s| (s.position - Vector3::new(0.0, 0.0, 1.2)).norm())
            .fold(0.0, f64::max);
        assert!(worst < 0.4, "strayed {worst} m");
        assert!(r.max_limit_ratio <= 1.0 + 1e-12);
    }

    #[test]
    fn a_seed_reproduces_its_flight_and_another_seed_does_not() {
        let a = run_any(&fig16_for(2.0, 3)).unwrap();
        let b = run_any(&fig16_for(2.0, 3)).unwrap();
        let c = run_any(&fig16_for(2.0, 4)).unwrap();
        let path = |r: &RunResult| r.samples.iter().map(|s| s.position).collect::<Vec<_>>();
        assert_eq!(path(&a), path(&b));
        assert_eq!(a.vision, b.vision);
        assert_ne!(path(&a), path(&c));
    }

    #[test]
    fn without_a_sim_section_the_cameras_are_the_perfect_ones_of_old() {
        // the default rig: no realism anywhere, so the estimate is as exact as the live
        // set's of before (0.02 cm mean)
        let mut sc = fig16_for(3.0, 1);
        sc.rig_file = dualcam_model::rig::RigFile::default();
        let r = run_any(&sc).unwrap();
        let c = r.vision.unwrap();
        assert_eq!((c.dropped, c.poses, c.valid), ([0, 0], 61, 61), "{c:?}");
        assert!(c.error_sum / (c.valid as f64) < 0.001, "{c:?}");
        // and the plant is the ideal one: the hold at the start is exact
        assert!(r.final_error() < 0.005, "{}", r.final_error());
    }

    #[test]
    fn bad_scenarios_name_file_line_and_field() {
        let cases = [
            (
                "name = \"a\"\ncontroller = \"pd\"\nstart = [0,0,1]\ntarget = [0,0,1]\nduration = -3\n",
                "duration",
            ),
            (
                "name = \"a\"\ncontroller = \"pd\"\nstart = [0,0,1]\ntarget = [0,0,nan]\nduration = 3\n",
                "target",
            ),
            (
                "name = \"a\"\ncontroller = \"pd\"\nstart = [0,0,1]\ntarget = [0,0,1]\nduration = 3\ntilt-max-deg = 90\n",
                "tilt-max-deg",
            ),
            (
                "name = \"a\"\ncontroller = \"pd\"\nstart = [0,0,1]\ntarget = [0,0,1e6]\nduration = 3\n",
                "unreachable",
            ),
            (
                "name = \"a\"\ncontroller = \"pid\"\nstart = [0,0,1]\ntarget = [0,0,1]\nduration = 3\n",
                "unknown controller",
            ),
            (
                "name = \"a\"\ncontroller = \"pd\"\nstart = [0,0,1]\ntarget = [0,0,1]\nduration = 3\nspeed = 4\n",
                "speed",
            ),
            (
                "name = \"a\"\ncontroller = \"pd\"\nstart = [0,0,1]\ntarget = [0,0,1]\nduration = 3\nposition-rate = 20\nvision = true\nnoise = { x = 0.01 }\n",
                "noise",
            ),
            (
                "name = \"a\"\ncontroller = \"pd\"\nstart = [0,0,1]\ntarget = [0,0,1]\nduration = 3\nvision = true\n",
                "position-rate",
            ),
            (
                "name = \"a\"\ncontroller = \"pd\"\nstart = [0,0,1]\ntarget = [0,0,1]\nduration = 3\nmethod = \"magic\"\n",
                "method",
            ),
            (
                "name = \"a\"\ncontroller = \"pd\"\nstart = [0,0,1]\ntarget = [0,0,1]\nduration = 3\nroute = \"r.toml\"\n",
                "need vision = true",
            ),
            (
                "name = \"a\"\ncontroller = \"pd\"\nstart = [0,0,1]\ntarget = [0,0,1]\nduration = 3\nrover-speed = -1\n",
                "rover-speed",
            ),
        ];
        for (text, expect) in cases {
            let e = Scenario::parse(text, "s.toml").unwrap_err().to_string();
            assert!(e.starts_with("s.toml:") && e.contains(expect), "{e}");
        }
        let e = Scenario::parse(cases[0].0, "s.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("s.toml:5:"), "{e}");
    }
}
