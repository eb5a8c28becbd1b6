//! The paper's controllers (§3), each a pure step *(estimate, setpoint, dt) → u1..u4* limited
//! by eq. (32), with its internal state exported to and restored from
//! [`dualcam_ipc::ControllerState`] so another process can take over mid-flight; and the
//! mode-based scheme of §3.1 ([`mission`], [`flight`]).
//!
//! - [`pd`]: PD controllers of §3.3 (eqs. 21–27), desired tilt through arcsin, bounded by
//!   TiltMax.
//! - [`backstepping`]: backstepping for x–θ and y–ψ (eqs. 29–30, re-derived; the fixes to the
//!   printed formula are documented there), with PD altitude and yaw (eq. 27).
//! - [`feedback_lin`]: feedback linearisation with outputs z, θ, ψ, φ (§3.2), whose zero
//!   dynamics (eq. 20) let x and y drift.
//!
//! The inputs follow the pairing documented in `dualcam_plant` (u2 drives pitch θ̈ = l·u2,
//! u3 drives roll ψ̈ = l·u3, u4 drives yaw φ̈ = u4, u1 = T/m).
//!
//! ```
//! use dualcam_controller::{Controller, Estimate, Setpoint, backstepping::Backstepping};
//! use dualcam_model::QuadParams;
//! let mut c = Backstepping::new(QuadParams::PAPER, Default::default());
//! let est = Estimate::at_rest(0.2, 0.1, 1.0);
//! let u = c.step(&est, &Setpoint::hold(0.0, 0.0, 1.0, 0.0), 0.001);
//! assert!(u[0] > 9.0 && u[0] < 10.5); // about g: hover thrust
//! assert!(u[1] < 0.0);                // pitch back towards x = 0
//! ```

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

pub mod backstepping;
pub mod config;
pub mod feedback_lin;
pub mod flight;
pub mod landing;
pub mod mission;
pub mod pd;
pub mod service;

pub use dualcam_ipc::ControllerKind;
pub use dualcam_model::InputLimits;
pub use dualcam_model::estimate::Estimate;

/// Where the controller should take the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Setpoint {
    /// Desired position, m.
    pub position: Vector3<f64>,
    /// Desired velocity (feed-forward), m/s.
    pub velocity: Vector3<f64>,
    /// Desired yaw φd, rad.
    pub yaw: f64,
    /// Desired yaw rate, rad/s.
    pub yaw_rate: f64,
}

impl Setpoint {
    /// Hold position (x, y, z) and `yaw`.
    pub fn hold(x: f64, y: f64, z: f64, yaw: f64) -> Self {
        Self {
            position: Vector3::new(x, y, z),
            yaw,
            ..Self::default()
        }
    }
}

/// Gains of the altitude and yaw PD controllers of eq. (27), shared by every controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct AltitudeYawGains {
    /// Kp of z, 1/s².
    pub kp_z: f64,
    /// Kd of z, 1/s.
    pub kd_z: f64,
    /// Kp of yaw, 1/s².
    pub kp_yaw: f64,
    /// Kd of yaw, 1/s.
    pub kd_yaw: f64,
}

impl Default for AltitudeYawGains {
    fn default() -> Self {
        // ωn = 2 rad/s, ζ = 0.9 for z; ωn = 2 rad/s, ζ = 1 for yaw
        Self {
            kp_z: 4.0,
            kd_z: 3.6,
            kp_yaw: 4.0,
            kd_yaw: 4.0,
        }
    }
}

/// u1 and u4 of eq. (27): u1 = (g + Kp(zd − z) + Kd(żd − ż)) / (cos θ cos ψ),
/// u4 = Kp(φd − φ) + Kd(φ̇d − φ̇). The tilt compensation is bounded (cos θ cos ψ ≥ 0.5) so a
/// large tilt cannot ask for unbounded thrust.
pub fn altitude_yaw(g: f64, k: &AltitudeYawGains, est: &Estimate, sp: &Setpoint) -> (f64, f64) {
    let tilt = (est.pitch().cos() * est.roll().cos()).max(0.5);
    // the disturbance's vertical part is fed forward: the thrust carries what it pulls down
    let u1 = (g - est.disturbance.z
        + k.kp_z * (sp.position.z - est.position.z)
        + k.kd_z * (sp.velocity.z - est.velocity.z))
        / tilt;
    let yaw_err = dualcam_model::frames::wrap_angle(sp.yaw - est.yaw());
    let u4 = k.kp_yaw * yaw_err + k.kd_yaw * (sp.yaw_rate - est.euler_rates.z);
    (u1, u4)
}

/// Errors restoring a controller from exported state.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RestoreError {
    /// The state was exported by another kind of controller (that is fine for a swap: the
    /// new controller then starts from its own initial state and the mission state).
    #[error("state of a {found:?} controller cannot restore a {expected:?} controller")]
    WrongKind {
        /// Kind of the controller being restored.
        expected: ControllerKind,
        /// Kind recorded in the state.
        found: Option<ControllerKind>,
    },
    /// A slot holds NaN or infinity.
    #[error("exported state slot {0} is not finite")]
    NotFinite(usize),
    /// The set-point, the last command or the step's time holds NaN or infinity.
    #[error("controller state holds a non-finite number")]
    StateNotFinite,
    /// The state is at a mission step this controller's mission does not have.
    #[error("controller state is at mission step {step} but the mission has {steps}")]
    StepOutOfRange { step: u32, steps: usize },
    /// The landing's slots hold no landing (a phase code that is none, a negative count).
    #[error("controller state's landing slots [{0}, {1}, {2}] are no landing's")]
    BadLanding(f64, f64, f64),
}

/// A controller: a pure step plus exportable internal state.
pub trait Controller {
    /// Which controller this is.
    fn kind(&self) -> ControllerKind;
    /// One step: u1..u4, always inside eq. (32). `dt` is the time since the previous step.
    fn step(&mut self, est: &Estimate, sp: &Setpoint, dt: f64) -> [f64; 4];
    /// Writes the internal state into `slots`; returns how many were written.
    fn export(&self, slots: &mut [f64]) -> usize;
    /// Restores the internal state written by [`Controller::export`].
    fn restore(&mut self, slots: &[f64]) -> Result<(), RestoreError>;
    /// Takes over from a controller of another kind, knowing only its last command.
    fn seed(&mut self, _last_u: &[f64; 4]) {}
    /// The roll and pitch (rad) the law's outer loop asked for in the last step: the
    /// set-point a flight controller's own attitude loop (angle mode) takes. None for a law
    /// without such an outer loop.
    fn tilt_target(&self) -> Option<(f64, f64)> {
        None
    }
}

/// Gain from the yaw error to the yaw-rate set-point, 1/s (a flight controller closes the
/// rate loop; this is the PD of eq. (27) with Kp/Kd = 1).
pub const YAW_RATE_GAIN: f64 = 1.0;
/// Gain from the tilt error to the body-rate set-points of acro mode, 1/s (our attitude
/// loop at the camera rate; the firmware closes the rate loop).
pub const ACRO_TILT_GAIN: f64 = 5.0;

/// The set-point a flight controller takes for the inputs `u` of one step, with the outer
/// loop's tilt (roll, pitch): thrust u1, the tilt, a yaw rate towards the set-point's yaw,
/// and body rates for acro. Invalid without a tilt.
pub fn attitude_setpoint(
    u: &[f64; 4],
    tilt: Option<(f64, f64)>,
    est: &Estimate,
    sp: &Setpoint,
) -> dualcam_ipc::AttitudeSetpoint {
    let Some((roll, pitch)) = tilt.filter(|(r, p)| r.is_finite() && p.is_finite()) else {
        return dualcam_ipc::AttitudeSetpoint::default();
    };
    let yaw_err = dualcam_model::frames::wrap_angle(sp.yaw - est.yaw());
    let yaw_rate = sp.yaw_rate + YAW_RATE_GAIN * yaw_err;
    dualcam_ipc::AttitudeSetpoint {
        valid: 1,
        thrust: u[0],
        roll,
        pitch,
        yaw_rate,
        body_rates: [
            ACRO_TILT_GAIN * (roll - est.roll()),
            ACRO_TILT_GAIN * (pitch - est.pitch()),
            yaw_rate,
        ],
    }
}

/// Creates a controller of `kind` with default gains.
pub fn make(kind: ControllerKind, p: dualcam_model::QuadParams) -> Box<dyn Controller + Send> {
    config::ControllerConfig::default().make(kind, p)
}

fn check_finite(slots: &[f64]) -> Result<(), RestoreError> {
    match slots.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(RestoreError::NotFinite(i)),
        None => Ok(()),
    }
}
