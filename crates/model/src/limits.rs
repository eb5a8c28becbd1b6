//! The input limits of eq. (32), applied to every controller's output.

use crate::vehicle::QuadParams;

/// Bounds on u1..u4, eq. (32):
/// −Fmax/m ≤ u1 ≤ 4Fmax/m, |u2|, |u3| ≤ 2Fmax/l, |u4| ≤ 2C·Fmax.
///
/// As printed, the u2..u4 bounds are not in the units of eq. (18) (2Fmax/l is N/m, u2 is
/// N/(kg m)); with the paper's numbers they are far tighter than the physical envelope
/// (2Fmax/Iy = 1408 vs 2Fmax/l = 95), so they are kept as printed: a conservative, always
/// realisable envelope. The rotors' own limit [0, Fmax] is applied again by the plant and the
/// transmitter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InputLimits {
    /// Lower and upper bound of each input.
    pub lo: [f64; 4],
    /// Upper bound of each input.
    pub hi: [f64; 4],
}

impl InputLimits {
    /// Eq. (32) for the vehicle `p`.
    pub fn eq32(p: &QuadParams) -> Self {
        let u1 = (-p.fmax / p.mass, 4.0 * p.fmax / p.mass);
        let tilt = 2.0 * p.fmax / p.arm;
        let yaw = 2.0 * p.c * p.fmax;
        Self {
            lo: [u1.0, -tilt, -tilt, -yaw],
            hi: [u1.1, tilt, tilt, yaw],
        }
    }

    /// Clamps `u` into the limits; a non-finite entry becomes the hover-safe value
    /// (0 for moments, the lower bound never: u1 falls back to `hover_u1`).
    pub fn apply(&self, u: [f64; 4], hover_u1: f64) -> [f64; 4] {
        let mut out = [0.0; 4];
        for i in 0..4 {
            let fallback = if i == 0 { hover_u1 } else { 0.0 };
            let v = if u[i].is_finite() { u[i] } else { fallback };
            out[i] = v.clamp(self.lo[i], self.hi[i]);
        }
        out
    }

    /// True when `u` is inside the limits.
    pub fn contains(&self, u: &[f64; 4]) -> bool {
        (0..4).all(|i| u[i] >= self.lo[i] && u[i] <= self.hi[i])
    }
}
