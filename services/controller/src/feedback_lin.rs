//! Feedback linearisation of §3.2 with outputs z, θ, ψ, φ.
//!
//! Inverting eq. (19) for those outputs gives u1 = (g + v_z)/(cθ cψ), u2 = v_θ/l,
//! u3 = v_ψ/l, u4 = v_φ with linear PD laws v for each output: the outputs converge, but x and
//! y are not outputs. They are the zero dynamics (eq. 20): with the angles held at their
//! targets the horizontal accelerations vanish and whatever horizontal velocity the vehicle
//! had, or picked up while its tilt settled, stays — the vehicle drifts. This controller holds
//! the tilt at zero (the hover of §3.1) and exists to show that drift.

use dualcam_model::QuadParams;
use serde::{Deserialize, Serialize};

use crate::{
    AltitudeYawGains, Controller, ControllerKind, Estimate, InputLimits, RestoreError, Setpoint,
    altitude_yaw, check_finite,
};

/// Gains of the feedback-linearising controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct FlGains {
    /// Kp on the tilt outputs θ, ψ, 1/s².
    pub kp_tilt: f64,
    /// Kd on the tilt outputs, 1/s.
    pub kd_tilt: f64,
    /// z and φ outputs (the same PD as eq. 27).
    pub altitude_yaw: AltitudeYawGains,
}

impl Default for FlGains {
    fn default() -> Self {
        Self {
            kp_tilt: 40.0,
            kd_tilt: 12.0,
            altitude_yaw: AltitudeYawGains::default(),
        }
    }
}

/// The feedback-linearising controller.
#[derive(Debug, Clone)]
pub struct FeedbackLinearising {
    p: QuadParams,
    gains: FlGains,
    limits: InputLimits,
}

impl FeedbackLinearising {
    /// A feedback-linearising controller for vehicle `p`.
    pub fn new(p: QuadParams, gains: FlGains) -> Self {
        Self {
            p,
            gains,
            limits: InputLimits::eq32(&p),
        }
    }
}

impl Controller for FeedbackLinearising {
    fn kind(&self) -> ControllerKind {
        ControllerKind::FeedbackLinearising
    }

    fn step(&mut self, est: &Estimate, sp: &Setpoint, _dt: f64) -> [f64; 4] {
        let g = &self.gains;
        let (u1, u4) = altitude_yaw(self.p.g, &g.altitude_yaw, est, sp);
        let pitch_acc = -g.kp_tilt * est.euler.y - g.kd_tilt * est.euler_rates.y;
        let roll_acc = -g.kp_tilt * est.euler.x - g.kd_tilt * est.euler_rates.x;
        self.limits.apply(
            [u1, pitch_acc / self.p.arm, roll_acc / self.p.arm, u4],
            self.p.g,
        )
    }

    fn export(&self, _slots: &mut [f64]) -> usize {
        0
    }

    fn restore(&mut self, slots: &[f64]) -> Result<(), RestoreError> {
        check_finite(slots)
    }
}
