//! Backstepping controllers of §3.4 for x–θ and y–ψ (eqs. 28–30; Appendix eqs. 47–74), with
//! the PD altitude and yaw of eq. (27).
//!
//! ## Derivation (redone here; it is what the code implements)
//! Eq. (28) gives, for one horizontal axis, ẍ = s·u1·cos φ·sin α with α the tilt that moves
//! that axis: (s = +1, α = θ) for x and (s = −1, α = ψ) for y. Call ξ = s·u1·cos φ·sin α the
//! axis acceleration, and treat u1 as constant over the step (it is set by the altitude loop).
//! With errors x̃ = x − xd and a bandwidth k (the paper's design is k = 1):
//!
//! - z1 = x̃,                          virtual ẋ = −k z1          → z2 = ẋ̃/k + z1
//! - ż2 = ξ/k + ẋ̃, want −k(z1 + z2)   → z3 = ξ/k² + 2x̃ + 2ẋ̃/k
//! - ż3 = ξ̇/k² + 2ẋ̃ + 2ξ/k, want −k(z2 + z3) → z4 = ξ̇/k³ + 3ξ/k² + 3x̃ + 5ẋ̃/k
//! - ż4 = −k(z3 + z4) fixes ξ̈ = −5k⁴x̃ − 10k³ẋ̃ − 9k²ξ − 4kξ̇,
//!
//! and V = ½(z1² + z2² + z3² + z4²) (eq. 67) has V̇ = −k(z1² + z2² + z3² + z4²): exponential
//! stability of the design model. The coefficients 5, 10, 9, 4 are the paper's.
//! Differentiating ξ twice with u1 constant:
//! ξ̇ = s·u1(cφ cα α̇ − φ̇ sφ sα),
//! ξ̈ = s·u1(cφ cα α̈ − cφ sα α̇² − 2φ̇ α̇ sφ cα − φ̇² cφ sα − φ̈ sφ sα), so
//!
//! α̈ = [ξ̈/(s u1) + cφ sα α̇² + 2φ̇ α̇ sφ cα + φ̇² cφ sα + φ̈ sφ sα] / (cφ cα).
//!
//! ## Where this departs from the printed eqs. (29)/(30)
//! - The −4ξ̇ term contributes +4u1 φ̇ sθ sφ; eq. (29) prints +2u1 φ̇ sθ sφ.
//! - The φ̇θ̇ terms of eq. (29) cancel each other as printed; the derivative gives
//!   +2u1 φ̇ θ̇ sφ cθ.
//! - The φ̇² term enters with a + sign, eq. (29) prints −.
//! - Eq. (30) repeats eq. (29) with ψ for θ, but ÿ = −u1 cφ sψ (eq. 28): the sign s = −1 flips
//!   the whole ξ̈ term; as printed the y loop would be unstable.
//! - Eqs. (29)/(30) give θ̈ as "u2"; with θ̈ = l·u2 (eq. 19) the input is u2 = θ̈/l.
//! - φ̈ is taken as u4 of the same step (the printed formula drops it).
//!
//! The tests below exercise these fixes on the model the controller was derived for.

use dualcam_model::QuadParams;
use serde::{Deserialize, Serialize};

use crate::{
    AltitudeYawGains, Controller, ControllerKind, Estimate, InputLimits, RestoreError, Setpoint,
    altitude_yaw, check_finite,
};

/// Gains of the backstepping controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct BacksteppingGains {
    /// Bandwidth k, 1/s (1 is the paper's design; larger is faster).
    pub k: f64,
    /// Altitude and yaw, eq. (27).
    pub altitude_yaw: AltitudeYawGains,
}

impl Default for BacksteppingGains {
    fn default() -> Self {
        Self {
            k: 1.0,
            altitude_yaw: AltitudeYawGains::default(),
        }
    }
}

/// The four backstepping errors z1..z4 of one axis (for the Lyapunov function of eq. 67).
pub fn errors(k: f64, pos_err: f64, vel_err: f64, xi: f64, xi_dot: f64) -> [f64; 4] {
    let z1 = pos_err;
    let z2 = vel_err / k + z1;
    let z3 = xi / (k * k) + 2.0 * pos_err + 2.0 * vel_err / k;
    let z4 = xi_dot / (k * k * k) + 3.0 * xi / (k * k) + 3.0 * pos_err + 5.0 * vel_err / k;
    [z1, z2, z3, z4]
}

/// The axis acceleration ξ = s·u1·cos φ·sin α and its rate ξ̇ (yaw φ, yaw rate φ̇).
pub fn xi(s: f64, u1: f64, yaw: f64, yaw_rate: f64, tilt: f64, tilt_rate: f64) -> (f64, f64) {
    let (sf, cf) = yaw.sin_cos();
    let (sa, ca) = tilt.sin_cos();
    (
        s * u1 * cf * sa,
        s * u1 * (cf * ca * tilt_rate - yaw_rate * sf * sa),
    )
}

/// The tilt acceleration α̈ the backstepping law asks for on one axis (see the module docs).
/// `disturbance` is the axis' external acceleration (ẍ = ξ + d, d constant): the law is
/// designed on ξ + d, so that the hold has no steady offset.
#[allow(clippy::too_many_arguments)]
pub fn tilt_acceleration(
    k: f64,
    s: f64,
    u1: f64,
    pos_err: f64,
    vel_err: f64,
    yaw: f64,
    yaw_rate: f64,
    yaw_acc: f64,
    tilt: f64,
    tilt_rate: f64,
    disturbance: f64,
) -> f64 {
    let (sf, cf) = yaw.sin_cos();
    let (sa, ca) = tilt.sin_cos();
    let (x, xd) = xi(s, u1, yaw, yaw_rate, tilt, tilt_rate);
    let xi_dd = -5.0 * k.powi(4) * pos_err
        - 10.0 * k.powi(3) * vel_err
        - 9.0 * k * k * (x + disturbance)
        - 4.0 * k * xd;
    // keep away from the singular u1 cφ cα = 0 (free fall, 90° tilt or yaw): the bound
    // only matters far outside the flight envelope
    let u1_safe = if u1.abs() < 0.5 {
        0.5f64.copysign(u1 + f64::MIN_POSITIVE)
    } else {
        u1
    };
    let den = cf * ca;
    let den = if den.abs() < 0.2 {
        0.2f64.copysign(den)
    } else {
        den
    };
    (xi_dd / (s * u1_safe)
        + cf * sa * tilt_rate * tilt_rate
        + 2.0 * yaw_rate * tilt_rate * sf * ca
        + yaw_rate * yaw_rate * cf * sa
        + yaw_acc * sf * sa)
        / den
}

/// The backstepping controller of §3.4.
#[derive(Debug, Clone)]
pub struct Backstepping {
    p: QuadParams,
    gains: BacksteppingGains,
    limits: InputLimits,
    /// The outer loop's roll and pitch of the last step.
    tilt: Option<(f64, f64)>,
}

/// Largest tilt the outer loop asks a flight controller for, rad.
const TILT_TARGET_MAX: f64 = 0.5;

impl Backstepping {
    /// A backstepping controller for vehicle `p`.
    pub fn new(p: QuadParams, gains: BacksteppingGains) -> Self {
        Self {
            p,
            gains,
            limits: InputLimits::eq32(&p),
            tilt: None,
        }
    }
}

impl Controller for Backstepping {
    fn kind(&self) -> ControllerKind {
        ControllerKind::Backstepping
    }

    fn step(&mut self, est: &Estimate, sp: &Setpoint, _dt: f64) -> [f64; 4] {
        let k = self.gains.k;
        let (u1, u4) = altitude_yaw(self.p.g, &self.gains.altitude_yaw, est, sp);
        let u1 = u1.clamp(self.limits.lo[0], self.limits.hi[0]);
        let u4 = u4.clamp(self.limits.lo[3], self.limits.hi[3]);
        let e = est.position - sp.position;
        let ed = est.velocity - sp.velocity;
        let (yaw, yaw_rate) = (est.euler.z, est.euler_rates.z);
        // the outer loop a flight controller's attitude loop takes over from: the virtual
        // acceleration of the second step (z3 = 0: ξ = −2k²x̃ − 2kẋ̃) as a tilt
        let d = est.disturbance;
        let tilt = |s: f64, e: f64, ed: f64, d: f64| {
            let xi = -2.0 * k * k * e - 2.0 * k * ed - d;
            let c = yaw.cos();
            let c = if c.abs() < 0.5 { 0.5f64.copysign(c) } else { c };
            let a = xi / (s * u1.max(1.0) * c);
            a.clamp(-TILT_TARGET_MAX.sin(), TILT_TARGET_MAX.sin())
                .asin()
        };
        self.tilt = Some((tilt(-1.0, e.y, ed.y, d.y), tilt(1.0, e.x, ed.x, d.x)));
        let pitch_acc = tilt_acceleration(
            k,
            1.0,
            u1,
            e.x,
            ed.x,
            yaw,
            yaw_rate,
            u4,
            est.euler.y,
            est.euler_rates.y,
            d.x,
        );
        let roll_acc = tilt_acceleration(
            k,
            -1.0,
            u1,
            e.y,
            ed.y,
            yaw,
            yaw_rate,
            u4,
            est.euler.x,
            est.euler_rates.x,
            d.y,
        );
        self.limits.apply(
            [u1, pitch_acc / self.p.arm, roll_acc / self.p.arm, u4],
            self.p.g,
        )
    }

    fn tilt_target(&self) -> Option<(f64, f64)> {
        self.tilt
    }

    fn export(&self, _slots: &mut [f64]) -> usize {
        0 // the law is static: everything it needs is in the estimate and the setpoint
    }

    fn restore(&mut self, slots: &[f64]) -> Result<(), RestoreError> {
        check_finite(slots)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The design model of one axis: ẍ = s u1 cφ sin α, α̈ = commanded, with u1 constant and
    /// yaw moving at a constant rate. Integrates by RK4 and returns V(t) of eq. (67).
    fn lyapunov_trace(
        k: f64,
        s: f64,
        x0: f64,
        v0: f64,
        a0: f64,
        yaw0: f64,
        yaw_rate: f64,
    ) -> Vec<f64> {
        let u1 = 9.81;
        let dt = 1e-3;
        // state: x, ẋ, α, α̇, φ
        let f = |st: [f64; 5]| -> [f64; 5] {
            let acc = tilt_acceleration(
                k, s, u1, st[0], st[1], st[4], yaw_rate, 0.0, st[2], st[3], 0.0,
            );
            [
                st[1],
                s * u1 * st[4].cos() * st[2].sin(),
                st[3],
                acc,
                yaw_rate,
            ]
        };
        let mut st = [x0, v0, a0, 0.0, yaw0];
        let mut vs = Vec::new();
        for _ in 0..8000 {
            let (x, xd) = xi(s, u1, st[4], yaw_rate, st[2], st[3]);
            let z = errors(k, st[0], st[1], x, xd);
            vs.push(0.5 * z.iter().map(|v| v * v).sum::<f64>());
            let add = |a: [f64; 5], b: [f64; 5], h: f64| std::array::from_fn(|i| a[i] + h * b[i]);
            let k1 = f(st);
            let k2 = f(add(st, k1, dt / 2.0));
            let k3 = f(add(st, k2, dt / 2.0));
            let k4 = f(add(st, k3, dt));
            st = std::array::from_fn(|i| {
                st[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            });
        }
        vs
    }

    fn assert_decreasing(vs: &[f64]) {
        for w in vs.windows(2) {
            // strictly decreasing until numerically zero
            assert!(
                w[1] < w[0] || w[0] < 1e-14,
                "V rose from {} to {}",
                w[0],
                w[1]
            );
        }
        assert!(
            vs.last().unwrap() < &(vs[0] * 1e-4),
            "V did not converge: {} → {}",
            vs[0],
            vs.last().unwrap()
        );
    }

    #[test]
    fn lyapunov_function_decreases_on_x_theta() {
        assert_decreasing(&lyapunov_trace(1.0, 1.0, 0.2, 0.0, 0.0, -0.35, 0.05));
    }

    #[test]
    fn lyapunov_function_decreases_on_y_psi_with_its_sign() {
        assert_decreasing(&lyapunov_trace(1.0, -1.0, 0.1, 0.05, 0.02, 0.3, -0.1));
    }

    #[test]
    fn the_printed_sign_of_eq_30_would_diverge() {
        // the y axis with the x-axis sign (eq. 30 as printed) against ÿ = −u1 cφ sψ
        let u1 = 9.81;
        let dt = 1e-3;
        let (mut y, mut yd, mut a, mut ad) = (0.1f64, 0.0f64, 0.0f64, 0.0f64);
        for _ in 0..5000 {
            let acc = tilt_acceleration(1.0, 1.0, u1, y, yd, 0.0, 0.0, 0.0, a, ad, 0.0);
            ad += acc * dt;
            a += ad * dt;
            yd += -u1 * a.sin() * dt;
            y += yd * dt;
            if y.abs() > 10.0 {
                break;
            }
        }
        assert!(y.abs() > 1.0, "expected divergence, y = {y}");
    }

    proptest! {
        #[test]
        fn lyapunov_decreases_from_random_states(
            x0 in -0.5f64..0.5, v0 in -0.3f64..0.3, a0 in -0.15f64..0.15,
            // yaw stays within ±65° over the 8 s run: at 90° the axis has no authority
            // (ẍ = u1 cos φ sin θ) and the law's denominator is bounded there on purpose
            yaw0 in -0.6f64..0.6, yaw_rate in -0.07f64..0.07, s in prop::sample::select(vec![1.0, -1.0]),
        ) {
            let vs = lyapunov_trace(1.0, s, x0, v0, a0, yaw0, yaw_rate);
            for w in vs.windows(2) {
                prop_assert!(w[1] < w[0] || w[0] < 1e-14);
            }
        }
    }
}
