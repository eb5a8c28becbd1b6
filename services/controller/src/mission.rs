//! Missions: the mode-based scheme of §3.1 as a TOML file of steps.
//!
//! ```toml
//! [settings]                 # optional; these are the defaults
//! position-tolerance = 0.05  # m: a move is done when the error is below this …
//! speed-tolerance = 0.1      # m/s: … and the speed too
//! climb-rate = 0.5           # m/s: the z setpoint moves no faster than this
//! move-rate = 0.3            # m/s: the x, y setpoints move no faster than this
//! land-rate = 0.3            # m/s: descent rate of `land`
//! ground-z = 0.0             # m: height of the landing surface (a stand above the camera)
//! yaw-rate-deg = 30.0        # deg/s: the yaw setpoint moves no faster than this
//! bounds-x = [-3.0, 3.0]     # m: setpoints outside the working volume are refused
//! bounds-y = [-3.0, 3.0]
//! bounds-z = [0.0, 3.0]
//!
//! [[step]]
//! mode = "take-off"          # climb from the ground to z
//! z = 1.0
//! [[step]]
//! mode = "hover"             # hold for `duration` seconds
//! duration = 2.0
//! [[step]]
//! mode = "forward-reverse"   # move along x to `x` (also: left-right with y,
//! x = 0.5                    # climb-descend with z)
//! yaw-deg = 0.0              # optional on any step: the heading to hold
//! [[step]]
//! mode = "land"              # descend at land-rate and stop the motors on the ground
//! ```
//!
//! With a ground robot (the rig's `[rover]`), every set-point is in the robot's frame R and
//! three more steps serve (see `crate::landing`):
//!
//! ```toml
//! [settings]
//! approach-height = 0.5      # m above the platform where a land-on aligns
//! abort-error = 0.08         # m: a horizontal error over this aborts the descent: climb
//! touchdown-speed = 0.15     # m/s: the descent's rate over the last 0.25 m
//! retries = 3                # retries after an abort: the next abort gives up
//! [[step]]
//! mode = "take-off-from"     # climb off the robot's platform to z
//! z = 0.8
//! [[step]]
//! mode = "follow"            # hold (x, y, z) in R, as the robot drives, for `duration`
//! z = 0.8                    # x, y default 0: over the platform
//! duration = 20.0
//! [[step]]
//! mode = "land-on"           # align over the platform (x, y in R, default its centre),
//!                            # descend, touch down; abort and climb when off
//! ```
//!
//! Every step may also give `timeout` (s, default 60): a move that has not converged by then
//! ends the mission with a landing (a hover or a follow lasts its duration, a landing until
//! it is down; a land-on gives up at its timeout). Errors name the file, the line and the field.

use std::path::Path;

use serde::Deserialize;
use toml::Spanned;

/// One step of a mission.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepKind {
    /// Climb from the ground to `z`.
    TakeOff { z: f64 },
    /// Hold the current setpoint for `duration` s.
    Hover { duration: f64 },
    /// Change altitude to `z`.
    ClimbDescend { z: f64 },
    /// Move along y to `y`.
    LeftRight { y: f64 },
    /// Move along x to `x`.
    ForwardReverse { x: f64 },
    /// Descend and stop on the ground.
    Land,
    /// Climb off the robot's platform to `z` (in R).
    TakeOffFrom { z: f64 },
    /// Hold (x, y, z) in R for `duration` s while the robot drives.
    Follow {
        x: f64,
        y: f64,
        z: f64,
        duration: f64,
    },
    /// Land on the robot's platform at (x, y) of R.
    LandOn { x: f64, y: f64 },
}

/// A step with its optional heading and timeout.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// What to do.
    pub kind: StepKind,
    /// Heading to hold from this step on, rad (None: keep the current one).
    pub yaw: Option<f64>,
    /// Longest time the step may take, s.
    pub timeout: f64,
}

/// Mission-wide settings.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct Settings {
    pub position_tolerance: f64,
    pub speed_tolerance: f64,
    pub climb_rate: f64,
    pub move_rate: f64,
    pub land_rate: f64,
    pub ground_z: f64,
    pub yaw_rate_deg: f64,
    pub bounds_x: [f64; 2],
    pub bounds_y: [f64; 2],
    pub bounds_z: [f64; 2],
    pub approach_height: f64,
    pub abort_error: f64,
    pub touchdown_speed: f64,
    pub retries: u32,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            position_tolerance: 0.05,
            speed_tolerance: 0.1,
            climb_rate: 0.5,
            move_rate: 0.3,
            land_rate: 0.3,
            ground_z: 0.0,
            yaw_rate_deg: 30.0,
            bounds_x: [-3.0, 3.0],
            bounds_y: [-3.0, 3.0],
            bounds_z: [0.0, 3.0],
            approach_height: 0.5,
            abort_error: 0.08,
            touchdown_speed: 0.15,
            retries: 3,
        }
    }
}

/// A validated mission.
#[derive(Debug, Clone, PartialEq)]
pub struct Mission {
    /// The settings.
    pub settings: Settings,
    /// The steps, in order.
    pub steps: Vec<Step>,
}

/// A mission file that cannot be flown.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}:{line}: {message}")]
pub struct MissionError {
    /// The file (or "<string>").
    pub file: String,
    /// 1-based line, 0 when unknown.
    pub line: usize,
    /// What is wrong and with which field.
    pub message: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct RawMission {
    #[serde(default)]
    settings: Option<Spanned<Settings>>,
    step: Vec<Spanned<RawStep>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct RawStep {
    mode: Spanned<String>,
    x: Option<Spanned<f64>>,
    y: Option<Spanned<f64>>,
    z: Option<Spanned<f64>>,
    duration: Option<Spanned<f64>>,
    yaw_deg: Option<Spanned<f64>>,
    timeout: Option<Spanned<f64>>,
}

/// Bounds of a mission file, checked at parse time: steps, a step's duration or timeout (s),
/// the working volume (m), a rate or tolerance of `[settings]`.
pub const MAX_STEPS: usize = 100_000;
pub const MAX_STEP_S: f64 = 604_800.0;
pub const MAX_BOUND_M: f64 = 10_000.0;
pub const MAX_SETTING: f64 = 1_000.0;

/// Line numbers of byte offsets, from the newlines found once (a mission of n steps is
/// parsed in O(n log n), not O(n²) as counting newlines before every step would be).
struct Lines(Vec<usize>);

impl Lines {
    fn new(text: &str) -> Self {
        Self(text.match_indices('\n').map(|(i, _)| i).collect())
    }
    /// The 1-based line of byte `offset`.
    fn of(&self, offset: usize) -> usize {
        self.0.partition_point(|&nl| nl < offset) + 1
    }
}

/// The body blobs the ground camera must see at a set-point: the ground-only solution's
/// four points (the linear resection of `joint.rs` and the PnP baselines).
pub const MIN_GROUND_BLOBS: usize = 4;

/// A set-point where the cameras would not see enough of the vehicle ([`Mission::check_view`]).
#[derive(Debug, Clone, PartialEq)]
pub struct OutOfView {
    /// The step, from 1.
    pub step: usize,
    /// Where it holds the vehicle, m.
    pub at: [f64; 3],
    /// How many body blobs the ground camera would see, and the numbers of those it would not.
    pub ground_seen: usize,
    pub ground_unseen: Vec<u8>,
    /// The ground camera rides a pan/tilt head (it was given every turn of it).
    pub head: bool,
    /// The on-board camera would see the ground blob.
    pub onboard_sees: bool,
}

impl std::fmt::Display for OutOfView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [x, y, z] = self.at;
        write!(
            f,
            "step {} holds ({x:.2}, {y:.2}, {z:.2}) m, where the ground camera would see {} of the body blobs ({:?} out of view{}; {MIN_GROUND_BLOBS} are needed) and the on-board camera {} the ground blob: bring it within the cameras' view (a pan/tilt head widens the ground camera's)",
            self.step,
            self.ground_seen,
            self.ground_unseen,
            if self.head {
                ", wherever its head turns"
            } else {
                ""
            },
            if self.onboard_sees {
                "sees"
            } else {
                "does not see"
            }
        )
    }
}

impl std::error::Error for OutOfView {}

/// A mission that does not fit the robot's platform ([`Mission::check_platform`]).
#[derive(Debug, Clone, PartialEq)]
pub enum OffPlatform {
    /// `ground-z` is not the platform's top.
    GroundZ { ground_z: f64, platform_z: f64 },
    /// A land-on step (from 1) comes down at `at` (x, y in R, m), off the platform of `size`.
    LandOn {
        step: usize,
        at: [f64; 2],
        size: [f64; 2],
    },
}

impl std::fmt::Display for OffPlatform {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::GroundZ {
                ground_z,
                platform_z,
            } => write!(
                f,
                "settings field \"ground-z\" is {ground_z} m, but the rig's platform has its top at {platform_z} m in the robot's frame ([rover] platform-z): a land-on would come down to the wrong height; give ground-z = {platform_z}"
            ),
            Self::LandOn { step, at, size } => write!(
                f,
                "step {step} lands on ({:.2}, {:.2}) m, off the rig's platform ({:.2} × {:.2} m centred on the robot's frame, [rover] platform-size): give an x, y inside it",
                at[0], at[1], size[0], size[1]
            ),
        }
    }
}

impl std::error::Error for OffPlatform {}

impl Mission {
    /// The set-points the mission holds, in order, each with its step's index and heading:
    /// from a take-off at `start` (x, y, the vehicle's place on the ground), every step's
    /// target (a landing's is on the ground, where the take-off started, and is left out).
    pub fn setpoints(&self, start: [f64; 2]) -> Vec<(usize, [f64; 3], f64)> {
        let mut p = [start[0], start[1], self.settings.ground_z];
        let mut yaw = 0.0;
        let mut out = Vec::new();
        for (i, step) in self.steps.iter().enumerate() {
            if let Some(y) = step.yaw {
                yaw = y;
            }
            match step.kind {
                StepKind::TakeOff { z }
                | StepKind::ClimbDescend { z }
                | StepKind::TakeOffFrom { z } => p[2] = z,
                StepKind::Follow { x, y, z, .. } => p = [x, y, z],
                StepKind::LeftRight { y } => p[1] = y,
                StepKind::ForwardReverse { x } => p[0] = x,
                StepKind::Hover { .. } => {}
                StepKind::Land | StepKind::LandOn { .. } => continue,
            }
            out.push((i, p, yaw));
        }
        out
    }

    /// Checks that the vehicle's pose can be estimated at every set-point, hovering level
    /// there, from a take-off at `start`: the ground camera must see at least
    /// [`MIN_GROUND_BLOBS`] of the body blobs (what its ground-only fallback needs; the
    /// on-board camera adds the full two-camera method where it sees the ground blob). A
    /// set-point out of view is flown blind (its poses lost, the failsafe taking over), so it
    /// is refused with the step and what the cameras would see.
    pub fn check_view(
        &self,
        rig: &dualcam_model::camera::Rig,
        start: [f64; 2],
    ) -> Result<(), OutOfView> {
        for (i, p, yaw) in self.setpoints(start) {
            let v = rig.view_at(p, yaw);
            if v.ground_seen.len() < MIN_GROUND_BLOBS {
                return Err(OutOfView {
                    step: i + 1,
                    at: p,
                    ground_seen: v.ground_seen.len(),
                    ground_unseen: v.ground_unseen,
                    head: rig.head.is_some(),
                    onboard_sees: v.onboard_sees,
                });
            }
        }
        Ok(())
    }

    /// Checks the mission against the robot whose platform it takes off from and lands on
    /// (a rig with a `[rover]`): `ground-z` must be the platform's top (the height a land-on
    /// comes down to and a take-off-from leaves), and every land-on's x, y over the platform.
    pub fn check_platform(
        &self,
        spec: &dualcam_model::rover::RoverSpec,
    ) -> Result<(), OffPlatform> {
        let on_robot = self.steps.iter().any(|s| {
            matches!(
                s.kind,
                StepKind::LandOn { .. } | StepKind::TakeOffFrom { .. }
            )
        });
        if on_robot && (self.settings.ground_z - spec.platform_z).abs() > 0.01 {
            return Err(OffPlatform::GroundZ {
                ground_z: self.settings.ground_z,
                platform_z: spec.platform_z,
            });
        }
        for (i, step) in self.steps.iter().enumerate() {
            if let StepKind::LandOn { x, y } = step.kind
                && !spec.over_platform(x, y)
            {
                return Err(OffPlatform::LandOn {
                    step: i + 1,
                    at: [x, y],
                    size: spec.platform_size,
                });
            }
        }
        Ok(())
    }

    /// Reads and validates a mission file.
    pub fn load(path: &Path) -> Result<Self, MissionError> {
        let text = std::fs::read_to_string(path).map_err(|e| MissionError {
            file: path.display().to_string(),
            line: 0,
            message: format!("cannot read the mission: {e}"),
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses and validates mission text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Self, MissionError> {
        let lines = Lines::new(text);
        let line_of = |_: &str, offset: usize| lines.of(offset);
        let err = |line: usize, message: String| MissionError {
            file: file.to_string(),
            line,
            message,
        };
        let raw: RawMission =
            dualcam_model::config::parse(text, file).map_err(|e| err(e.line, e.message))?;
        let settings = raw
            .settings
            .as_ref()
            .map(|s| *s.get_ref())
            .unwrap_or_default();
        if let Some(s) = &raw.settings {
            let line = line_of(text, s.span().start);
            let positive = [
                ("position-tolerance", settings.position_tolerance),
                ("speed-tolerance", settings.speed_tolerance),
                ("climb-rate", settings.climb_rate),
                ("move-rate", settings.move_rate),
                ("land-rate", settings.land_rate),
                ("yaw-rate-deg", settings.yaw_rate_deg),
                ("approach-height", settings.approach_height),
                ("abort-error", settings.abort_error),
                ("touchdown-speed", settings.touchdown_speed),
            ];
            for (name, v) in positive {
                if !(v.is_finite() && v > 0.0 && v <= MAX_SETTING) {
                    return Err(err(
                        line,
                        format!(
                            "settings field {name:?}: {v} must be a positive number of at most {MAX_SETTING}"
                        ),
                    ));
                }
            }
            if settings.retries > 100 {
                return Err(err(
                    line,
                    format!(
                        "settings field \"retries\": {} aborts; at most 100",
                        settings.retries
                    ),
                ));
            }
            if !(settings.ground_z.is_finite()
                && settings.ground_z >= settings.bounds_z[0]
                && settings.ground_z < settings.bounds_z[1])
            {
                return Err(err(
                    line,
                    format!(
                        "settings field \"ground-z\": {} must lie inside bounds-z",
                        settings.ground_z
                    ),
                ));
            }
            for (name, b) in [
                ("bounds-x", settings.bounds_x),
                ("bounds-y", settings.bounds_y),
                ("bounds-z", settings.bounds_z),
            ] {
                if !(b[0].is_finite() && b[1].is_finite() && b[0] < b[1])
                    || b[0].abs().max(b[1].abs()) > MAX_BOUND_M
                {
                    return Err(err(
                        line,
                        format!(
                            "settings field {name:?}: {b:?} must be [low, high] with low < high, within ±{MAX_BOUND_M} m"
                        ),
                    ));
                }
            }
        }
        if raw.step.is_empty() {
            return Err(err(1, "a mission needs at least one [[step]]".into()));
        }
        if raw.step.len() > MAX_STEPS {
            return Err(err(
                1,
                format!(
                    "{} steps; a mission holds at most {MAX_STEPS}",
                    raw.step.len()
                ),
            ));
        }
        let mut steps = Vec::with_capacity(raw.step.len());
        for (i, s) in raw.step.iter().enumerate() {
            let n = i + 1;
            let step_line = line_of(text, s.span().start);
            let s = s.get_ref();
            let num = |name: &str, v: &Option<Spanned<f64>>| -> Result<Option<f64>, MissionError> {
                match v {
                    None => Ok(None),
                    Some(sp) => {
                        let x = *sp.get_ref();
                        if !x.is_finite() {
                            return Err(err(
                                line_of(text, sp.span().start),
                                format!("step {n} field {name:?}: {x} is not a finite number"),
                            ));
                        }
                        Ok(Some(x))
                    }
                }
            };
            let within = |name: &str,
                          v: &Option<Spanned<f64>>,
                          b: [f64; 2]|
             -> Result<Option<f64>, MissionError> {
                let x = num(name, v)?;
                if let (Some(x), Some(sp)) = (x, v)
                    && !(b[0]..=b[1]).contains(&x)
                {
                    return Err(err(
                        line_of(text, sp.span().start),
                        format!(
                            "step {n} field {name:?}: {x} m is outside the working volume [{}, {}] (unreachable setpoint; widen bounds-{name} in [settings] if it is really reachable)",
                            b[0], b[1]
                        ),
                    ));
                }
                Ok(x)
            };
            let x = within("x", &s.x, settings.bounds_x)?;
            let y = within("y", &s.y, settings.bounds_y)?;
            let z = within("z", &s.z, settings.bounds_z)?;
            let duration = num("duration", &s.duration)?;
            let timeout = num("timeout", &s.timeout)?;
            let yaw = num("yaw-deg", &s.yaw_deg)?.map(f64::to_radians);
            for (name, v, sp) in [
                ("duration", duration, &s.duration),
                ("timeout", timeout, &s.timeout),
            ] {
                if let (Some(v), Some(sp)) = (v, sp)
                    && !(0.0..=MAX_STEP_S).contains(&v)
                {
                    return Err(err(
                        line_of(text, sp.span().start),
                        format!(
                            "step {n} field {name:?}: {v} s must be 0 to {MAX_STEP_S} s (a week)"
                        ),
                    ));
                }
            }
            let mode_line = line_of(text, s.mode.span().start);
            let need = |name: &str, v: Option<f64>| {
                v.ok_or_else(|| {
                    err(
                        step_line,
                        format!("step {n}: mode {:?} needs field {name:?}", s.mode.get_ref()),
                    )
                })
            };
            let kind = match s.mode.get_ref().as_str() {
                "take-off" => StepKind::TakeOff { z: need("z", z)? },
                "hover" => StepKind::Hover {
                    duration: need("duration", duration)?,
                },
                "climb-descend" => StepKind::ClimbDescend { z: need("z", z)? },
                "left-right" => StepKind::LeftRight { y: need("y", y)? },
                "forward-reverse" => StepKind::ForwardReverse { x: need("x", x)? },
                "land" => StepKind::Land,
                "take-off-from" => StepKind::TakeOffFrom { z: need("z", z)? },
                "follow" => StepKind::Follow {
                    x: x.unwrap_or(0.0),
                    y: y.unwrap_or(0.0),
                    z: need("z", z)?,
                    duration: need("duration", duration)?,
                },
                "land-on" => StepKind::LandOn {
                    x: x.unwrap_or(0.0),
                    y: y.unwrap_or(0.0),
                },
                other => {
                    return Err(err(
                        mode_line,
                        format!(
                            "step {n} field \"mode\": unknown mode {other:?} (take-off, hover, climb-descend, left-right, forward-reverse, land; with a robot: take-off-from, follow, land-on)"
                        ),
                    ));
                }
            };
            // a field the mode does not use is a mistake, not something to ignore silently
            let used: &[&str] = match kind {
                StepKind::TakeOff { .. }
                | StepKind::ClimbDescend { .. }
                | StepKind::TakeOffFrom { .. } => &["z"],
                StepKind::Follow { .. } => &["x", "y", "z", "duration"],
                StepKind::LandOn { .. } => &["x", "y"],
                StepKind::Hover { .. } => &["duration"],
                StepKind::LeftRight { .. } => &["y"],
                StepKind::ForwardReverse { .. } => &["x"],
                StepKind::Land => &[],
            };
            for (name, present) in [
                ("x", x.is_some()),
                ("y", y.is_some()),
                ("z", z.is_some()),
                ("duration", duration.is_some()),
            ] {
                if present && !used.contains(&name) {
                    return Err(err(
                        step_line,
                        format!(
                            "step {n}: field {name:?} does not apply to mode {:?}",
                            s.mode.get_ref()
                        ),
                    ));
                }
            }
            steps.push(Step {
                kind,
                yaw,
                timeout: timeout.unwrap_or(60.0),
            });
        }
        Ok(Self { settings, steps })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_set_point_out_of_the_cameras_view_is_refused_with_its_step() {
        let rig = dualcam_model::camera::Rig::default();
        let far = Mission::parse(
            "[[step]]\nmode = \"take-off\"\nz = 1.0\n[[step]]\nmode = \"left-right\"\ny = 2.5\n[[step]]\nmode = \"land\"\n",
            "far.toml",
        )
        .unwrap();
        assert_eq!(
            far.setpoints([0.0, 0.0]),
            [(0, [0.0, 0.0, 1.0], 0.0), (1, [0.0, 2.5, 1.0], 0.0)]
        );
        let e = far.check_view(&rig, [0.0, 0.0]).unwrap_err();
        assert_eq!((e.step, e.at, e.ground_seen), (2, [0.0, 2.5, 1.0], 0));
        let e = e.to_string();
        assert!(
            e.starts_with("step 2 holds (0.00, 2.50, 1.00) m") && e.contains("would see 0 of"),
            "{e}"
        );
        let hover = Mission::parse(
            "[[step]]\nmode = \"take-off\"\nz = 1.0\n[[step]]\nmode = \"hover\"\nduration = 5.0\n",
            "hover.toml",
        )
        .unwrap();
        assert_eq!(hover.check_view(&rig, [0.0, 0.0]), Ok(()));
    }

    const GOOD: &str = r#"
[[step]]
mode = "take-off"
z = 1.0
[[step]]
mode = "hover"
duration = 2.0
[[step]]
mode = "forward-reverse"
x = 0.5
yaw-deg = 10
[[step]]
mode = "land"
"#;

    #[test]
    fn a_good_mission_parses() {
        let m = Mission::parse(GOOD, "m.toml").unwrap();
        assert_eq!(m.steps.len(), 4);
        assert_eq!(m.steps[0].kind, StepKind::TakeOff { z: 1.0 });
        assert!((m.steps[2].yaw.unwrap() - 10f64.to_radians()).abs() < 1e-12);
    }

    fn error_of(text: &str) -> MissionError {
        Mission::parse(text, "bad.toml").unwrap_err()
    }

    #[test]
    fn errors_name_file_line_and_field() {
        let e = error_of("[[step]]\nmode = \"hover\"\nduration = -1.0\n");
        assert_eq!((e.file.as_str(), e.line), ("bad.toml", 3), "{e}");
        assert!(
            e.message.contains("duration") && e.message.contains("must be 0 to"),
            "{e}"
        );
        let e = error_of("[[step]]\nmode = \"hover\"\nduration = 1e308\n");
        assert!(e.message.contains("(a week)"), "{e}");
        let e =
            error_of("[settings]\nclimb-rate = 1e308\n[[step]]\nmode = \"hover\"\nduration = 1\n");
        assert!(e.message.contains("climb-rate"), "{e}");

        let e = error_of("[[step]]\nmode = \"take-off\"\nz = nan\n");
        assert_eq!(e.line, 3, "{e}");
        assert!(
            e.message.contains("\"z\"") && e.message.contains("finite"),
            "{e}"
        );

        let e = error_of("[[step]]\nmode = \"take-off\"\nz = 40.0\n");
        assert!(e.message.contains("outside the working volume"), "{e}");

        let e = error_of("[[step]]\nmode = \"take-off\"\nzz = 1.0\n");
        assert_eq!(e.line, 3, "{e}");
        assert!(e.message.contains("zz"), "{e}");

        let e = error_of("[[step]]\nmode = \"barrel-roll\"\n");
        assert_eq!(e.line, 2);
        assert!(e.message.contains("unknown mode"), "{e}");

        let e = error_of("[[step]]\nmode = \"hover\"\n");
        assert!(e.message.contains("needs field \"duration\""), "{e}");

        let e = error_of("[settings]\nclimb-rate = -2\n[[step]]\nmode = \"land\"\n");
        assert!(e.message.contains("climb-rate"), "{e}");
        assert!(
            error_of("[[step]]\nmode = \"land\"\nx = 1\n")
                .message
                .contains("does not apply")
        );
    }

    #[test]
    fn the_robot_steps_parse_with_their_defaults_and_their_settings_are_checked() {
        let m = Mission::parse(
            "[settings]\nabort-error = 0.05\n[[step]]\nmode = \"take-off-from\"\nz = 0.8\n[[step]]\nmode = \"follow\"\nz = 0.8\nduration = 10\n[[step]]\nmode = \"land-on\"\ny = 0.1\n",
            "m.toml",
        )
        .unwrap();
        assert_eq!(m.settings.abort_error, 0.05);
        assert_eq!(m.settings.retries, 3);
        assert_eq!(
            m.steps.iter().map(|s| s.kind).collect::<Vec<_>>(),
            [
                StepKind::TakeOffFrom { z: 0.8 },
                StepKind::Follow {
                    x: 0.0,
                    y: 0.0,
                    z: 0.8,
                    duration: 10.0
                },
                StepKind::LandOn { x: 0.0, y: 0.1 },
            ]
        );
        assert_eq!(
            m.setpoints([0.0, 0.0]),
            [(0, [0.0, 0.0, 0.8], 0.0), (1, [0.0, 0.0, 0.8], 0.0)]
        );
        let e = error_of("[[step]]\nmode = \"follow\"\nz = 0.8\n");
        assert!(e.message.contains("needs field \"duration\""), "{e}");
        let e = error_of("[[step]]\nmode = \"land-on\"\nz = 0.8\n");
        assert!(e.message.contains("does not apply"), "{e}");
        let e = error_of("[settings]\ntouchdown-speed = 0\n[[step]]\nmode = \"land\"\n");
        assert!(e.message.contains("touchdown-speed"), "{e}");
        let e = error_of("[settings]\nretries = 1000\n[[step]]\nmode = \"land\"\n");
        assert!(e.message.contains("retries"), "{e}");
    }

    #[test]
    fn a_robot_mission_is_checked_against_the_rigs_platform() {
        let spec = dualcam_model::rover::RoverSpec {
            platform_z: 0.4,
            ..Default::default()
        };
        let mission = |settings: &str, land: &str| {
            Mission::parse(
                &format!(
                    "[settings]\n{settings}\n[[step]]\nmode = \"take-off-from\"\nz = 1.0\n[[step]]\nmode = \"land-on\"\n{land}\n"
                ),
                "m.toml",
            )
            .unwrap()
        };
        // the shipped marsupial mission on its rig
        let shipped = Mission::parse(
            &std::fs::read_to_string("../../deploy/missions/marsupial.toml").unwrap(),
            "marsupial.toml",
        )
        .unwrap();
        let rig =
            dualcam_model::rig::load(std::path::Path::new("../../deploy/rigs/sim-marsupial.toml"))
                .unwrap();
        assert_eq!(shipped.check_platform(&rig.rover.unwrap()), Ok(()));
        assert_eq!(
            mission("ground-z = 0.4", "x = 0.2").check_platform(&spec),
            Ok(())
        );
        let e = mission("ground-z = 0.0", "")
            .check_platform(&spec)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("ground-z") && e.contains("give ground-z = 0.4"),
            "{e}"
        );
        let e = mission("ground-z = 0.4", "x = 0.35")
            .check_platform(&spec)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("step 2 lands on (0.35, 0.00)") && e.contains("off the rig's platform"),
            "{e}"
        );
        // a mission that neither takes off from nor lands on the robot is not its business
        let hover = Mission::parse("[[step]]\nmode = \"take-off\"\nz = 1.0\n", "h.toml").unwrap();
        assert_eq!(hover.check_platform(&spec), Ok(()));
    }

    #[test]
    fn line_numbers_come_from_one_pass_and_match_a_count_of_newlines() {
        let text = "a\nbb\n\nccc\n";
        let lines = Lines::new(text);
        for off in 0..=text.len() {
            assert_eq!(
                lines.of(off),
                text[..off].matches('\n').count() + 1,
                "{off}"
            );
        }
    }
}
