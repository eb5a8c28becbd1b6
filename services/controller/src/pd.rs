//! PD controllers of §3.3, eqs. (21)–(27).
//!
//! The outer loops choose a desired tilt through arcsin, bounded by TiltMax:
//! θd = arcsin(−Kp·x̃ − Kd·ẋ̃) (eq. 26), ψd = arcsin(Kp·ỹ + Kd·ẏ̃) (eq. 22/24), with x̃ = x − xd.
//! The inner loops track them: θ̈ = Kp1(θd − θ) + Kd1(θ̇d − θ̇) (eq. 25), and u2 = θ̈/l by the
//! input pairing of `dualcam_plant`. The tilt-rate feed-forwards θ̇d, ψ̇d of eqs. (24)/(26) need
//! ẍ and ÿ, taken from the model with the previous step's thrust (that thrust is the exported
//! state). Altitude and yaw are the PD of eq. (27).

use dualcam_model::QuadParams;
use serde::{Deserialize, Serialize};

use crate::{
    AltitudeYawGains, Controller, ControllerKind, Estimate, InputLimits, RestoreError, Setpoint,
    altitude_yaw, check_finite,
};

/// Gains of the PD controllers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct PdGains {
    /// Kp of eqs. (22)/(26) on the position error, 1/m (dimensionless inside arcsin per m).
    pub kp: f64,
    /// Kd of eqs. (22)/(26), s/m.
    pub kd: f64,
    /// Kp1 of eqs. (23)/(25) on the tilt error, 1/s².
    pub kp_tilt: f64,
    /// Kd1 of eqs. (23)/(25), 1/s.
    pub kd_tilt: f64,
    /// TiltMax, rad (< π/2).
    pub tilt_max: f64,
    /// Altitude and yaw, eq. (27).
    pub altitude_yaw: AltitudeYawGains,
}

impl Default for PdGains {
    fn default() -> Self {
        // outer: ẍ ≈ −g(Kp x + Kd ẋ), g·Kp = 1.2 s⁻², g·Kd = 1.8 s⁻¹ (ωn ≈ 1.1, ζ ≈ 0.8);
        // inner: ωn ≈ 6.3 rad/s, ζ ≈ 0.95, well above the outer loop
        Self {
            kp: 0.12,
            kd: 0.18,
            kp_tilt: 40.0,
            kd_tilt: 12.0,
            tilt_max: 20f64.to_radians(),
            altitude_yaw: AltitudeYawGains::default(),
        }
    }
}

/// The PD controller of §3.3.
#[derive(Debug, Clone)]
pub struct Pd {
    p: QuadParams,
    gains: PdGains,
    limits: InputLimits,
    /// u1 of the previous step (for the model-based ẍ, ÿ of eqs. 24/26).
    last_u1: f64,
    /// The desired roll and pitch of the last step (eqs. 22, 26).
    tilt: Option<(f64, f64)>,
}

impl Pd {
    /// A PD controller for vehicle `p`.
    pub fn new(p: QuadParams, gains: PdGains) -> Self {
        Self {
            p,
            gains,
            limits: InputLimits::eq32(&p),
            last_u1: p.g,
            tilt: None,
        }
    }
}

/// Desired tilt and its rate: α = arcsin(a), α̇ = ȧ/√(1 − a²), with `a` bounded by
/// sin(TiltMax); at the bound the rate is zero (eqs. 22, 24, 26).
fn desired_tilt(a: f64, a_dot: f64, tilt_max: f64) -> (f64, f64) {
    let bound = tilt_max.sin();
    if a.abs() >= bound {
        (a.signum() * tilt_max, 0.0)
    } else {
        (a.asin(), a_dot / (1.0 - a * a).sqrt())
    }
}

impl Controller for Pd {
    fn kind(&self) -> ControllerKind {
        ControllerKind::Pd
    }

    fn step(&mut self, est: &Estimate, sp: &Setpoint, _dt: f64) -> [f64; 4] {
        let g = &self.gains;
        let (roll, pitch, yaw) = (est.euler.x, est.euler.y, est.euler.z);
        let e = est.position - sp.position;
        let ed = est.velocity - sp.velocity;
        // model accelerations of eq. (19) with the previous thrust
        let u1p = self.last_u1;
        let xdd = u1p * (yaw.cos() * pitch.sin() * roll.cos() + yaw.sin() * roll.sin());
        let ydd = u1p * (yaw.sin() * pitch.sin() * roll.cos() - yaw.cos() * roll.sin());
        // the disturbance fed forward: the tilt that cancels it (ẍ ≈ u1·sin θ, ÿ ≈ −u1·sin ψ)
        let d = est.disturbance / u1p.max(1.0);
        // eq. (26)
        let (pitch_d, pitch_d_rate) = desired_tilt(
            -g.kp * e.x - g.kd * ed.x - d.x,
            -g.kp * ed.x - g.kd * xdd,
            g.tilt_max,
        );
        // eqs. (22), (24)
        let (roll_d, roll_d_rate) = desired_tilt(
            g.kp * e.y + g.kd * ed.y + d.y,
            g.kp * ed.y + g.kd * ydd,
            g.tilt_max,
        );
        // eqs. (25), (23), as angular accelerations, then u = θ̈ / l
        let pitch_acc =
            g.kp_tilt * (pitch_d - pitch) + g.kd_tilt * (pitch_d_rate - est.euler_rates.y);
        let roll_acc = g.kp_tilt * (roll_d - roll) + g.kd_tilt * (roll_d_rate - est.euler_rates.x);
        let (u1, u4) = altitude_yaw(self.p.g, &g.altitude_yaw, est, sp);
        let u = self.limits.apply(
            [u1, pitch_acc / self.p.arm, roll_acc / self.p.arm, u4],
            self.p.g,
        );
        self.last_u1 = u[0];
        self.tilt = Some((roll_d, pitch_d));
        u
    }

    fn tilt_target(&self) -> Option<(f64, f64)> {
        self.tilt
    }

    fn export(&self, slots: &mut [f64]) -> usize {
        slots[0] = self.last_u1;
        1
    }

    fn restore(&mut self, slots: &[f64]) -> Result<(), RestoreError> {
        check_finite(slots)?;
        if let Some(&u1) = slots.first() {
            self.last_u1 = u1;
        }
        Ok(())
    }

    fn seed(&mut self, last_u: &[f64; 4]) {
        if last_u[0].is_finite() {
            self.last_u1 = last_u[0];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tilt_is_bounded_by_tilt_max() {
        let (a, r) = desired_tilt(0.99, 1.0, 0.3);
        assert_eq!((a, r), (0.3, 0.0));
        let (a, r) = desired_tilt(-0.1, 0.2, 0.3);
        assert!((a + 0.1f64.asin()).abs() < 1e-12);
        assert!((r - 0.2 / (1.0f64 - 0.01).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn signs_drive_back_towards_the_setpoint() {
        let mut c = Pd::new(QuadParams::PAPER, PdGains::default());
        let u = c.step(
            &Estimate::at_rest(0.4, 0.2, 0.6),
            &Setpoint::hold(0.0, 0.0, 0.0, 0.0),
            0.001,
        );
        assert!(u[1] < 0.0, "x > 0 asks for negative pitch: {u:?}");
        assert!(
            u[2] > 0.0,
            "y > 0 asks for positive roll (ÿ = −u1 sin ψ): {u:?}"
        );
        assert!(
            u[0] < QuadParams::PAPER.g,
            "above the setpoint asks for less than hover thrust"
        );
    }
}
