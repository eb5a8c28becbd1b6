//! An α–β tracking filter: position and velocity from sampled, noisy positions.
//!
//! Chosen for the vision loop because it is the steady-state Kalman filter of a
//! constant-velocity model (so it is optimal for white measurement noise on a slowly
//! accelerating target), costs a handful of flops, has two interpretable gains, and needs no
//! matrix state to hand over. With α = 0.5, β = 0.15 at 30 Hz it settles in about five
//! samples and passes about a quarter of the position noise into the velocity per sample
//! period, instead of the √2/T of a raw difference.

/// One channel of an α–β filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlphaBeta {
    /// Position gain α ∈ (0, 1].
    pub alpha: f64,
    /// Velocity gain β ∈ (0, 2).
    pub beta: f64,
    x: f64,
    v: f64,
    init: bool,
    /// Wrap residuals to (−π, π] (for angles).
    pub angular: bool,
}

impl AlphaBeta {
    /// A filter with gains α, β.
    pub fn new(alpha: f64, beta: f64) -> Self {
        Self {
            alpha,
            beta,
            x: 0.0,
            v: 0.0,
            init: false,
            angular: false,
        }
    }

    /// The same filter for an angle.
    pub fn angular(mut self) -> Self {
        self.angular = true;
        self
    }

    /// Takes measurement `z` taken `dt` after the previous one; returns (position, velocity).
    pub fn update(&mut self, z: f64, dt: f64) -> (f64, f64) {
        if !self.init || dt.is_nan() || dt <= 0.0 || !self.x.is_finite() || !self.v.is_finite() {
            self.x = z;
            self.v = 0.0;
            self.init = true;
            return (self.x, self.v);
        }
        let pred = self.x + self.v * dt;
        let mut r = z - pred;
        if self.angular {
            r = crate::frames::wrap_angle(r);
        }
        self.x = pred + self.alpha * r;
        if self.angular {
            self.x = crate::frames::wrap_angle(self.x);
        }
        self.v += self.beta * r / dt;
        (self.x, self.v)
    }

    /// The current (position, velocity).
    pub fn value(&self) -> (f64, f64) {
        (self.x, self.v)
    }

    /// Forgets the track (next update starts a new one).
    pub fn reset(&mut self) {
        self.init = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tracks_a_ramp_without_lag_in_velocity() {
        let mut f = AlphaBeta::new(0.5, 0.15);
        let dt = 1.0 / 30.0;
        let mut out = (0.0, 0.0);
        for i in 0..200 {
            out = f.update(0.3 * i as f64 * dt, dt);
        }
        assert!((out.1 - 0.3).abs() < 1e-6, "{out:?}");
    }

    #[test]
    fn angular_residuals_wrap() {
        let mut f = AlphaBeta::new(0.5, 0.15).angular();
        f.update(3.1, 0.1);
        let (x, v) = f.update(-3.1, 0.1);
        assert!(x.abs() > 3.0 && v.abs() < 1.0, "{x} {v}");
    }
}
