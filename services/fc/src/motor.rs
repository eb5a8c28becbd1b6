//! From the firmware's motor outputs to the plant's rotor forces.
//!
//! The model (documented, not measured on a motor): a rotor's force is quadratic in its
//! speed and its speed linear in the output, so F = Fmax·s² for an output s in [0, 1]
//! (Fᵢ = D·wᵢ² of eq. 11 with wᵢ ∝ s); the rotor reaches a new speed with a first-order lag
//! of time constant τ (20 ms by default, a small brushless motor and propeller).
//!
//! Order and spin. The SITL's packet carries Betaflight's motors as
//! [M2 front-right, M3 rear-left, M4 front-left, M1 rear-right]. Our rotors are F1 front
//! right, F2 rear right, F3 rear left, F4 front left (eq. 13: F3, F4 on the left raise roll,
//! F2, F3 at the rear pitch the nose down), and F1, F3 turn clockwise seen from above (their
//! drag torque is Mz's + C·F term). That is Betaflight's "props out"
//! (`yaw_motors_reversed = ON`), which [`crate::setup`] sets.

/// Where each of our rotors F1..F4 is in the SITL's motor packet.
pub const PACKET_INDEX: [usize; 4] = [0, 3, 1, 2];

/// The four rotors' speeds and the forces they make.
#[derive(Debug, Clone)]
pub struct Motors {
    fmax: f64,
    tau_s: f64,
    speed: [f64; 4],
}

impl Motors {
    /// Rotors of at most `fmax` N each, with a speed lag `tau_s` (0 for none).
    pub fn new(fmax: f64, tau_s: f64) -> Self {
        Self {
            fmax,
            tau_s: tau_s.max(0.0),
            speed: [0.0; 4],
        }
    }

    /// Advances the rotors by `dt` s towards the outputs of a motor `packet` (the SITL's
    /// order) and returns the forces F1..F4, N.
    pub fn step(&mut self, packet: &[f64; 4], dt: f64) -> [f64; 4] {
        let k = if self.tau_s > 0.0 {
            1.0 - (-dt.max(0.0) / self.tau_s).exp()
        } else {
            1.0
        };
        let mut f = [0.0; 4];
        for i in 0..4 {
            let target = packet[PACKET_INDEX[i]].clamp(0.0, 1.0);
            self.speed[i] += k * (target - self.speed[i]);
            f[i] = self.fmax * self.speed[i] * self.speed[i];
        }
        f
    }

    /// Stops the rotors at once (disarmed).
    pub fn stop(&mut self) {
        self.speed = [0.0; 4];
    }

    /// The output that makes `force` N at steady state.
    pub fn output_for(&self, force: f64) -> f64 {
        (force.max(0.0) / self.fmax).sqrt().min(1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn force_is_quadratic_and_the_lag_is_first_order() {
        let mut m = Motors::new(10.0, 0.02);
        let out = [0.5, 0.5, 0.5, 0.5];
        // one time constant: 63 % of the speed step
        let f = m.step(&out, 0.02);
        let s = 0.5 * (1.0 - (-1f64).exp());
        assert!((f[0] - 10.0 * s * s).abs() < 1e-12, "{f:?}");
        for _ in 0..100 {
            m.step(&out, 0.01);
        }
        let f = m.step(&out, 0.01);
        assert!((f[2] - 2.5).abs() < 1e-6, "{f:?}");
        assert!((m.output_for(2.5) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn the_packet_order_lands_on_our_rotors() {
        let mut m = Motors::new(10.0, 0.0);
        // packet: M2 front-right, M3 rear-left, M4 front-left, M1 rear-right
        let f = m.step(&[0.1, 0.3, 0.4, 0.2], 0.01);
        let want = [0.1f64, 0.2, 0.3, 0.4].map(|s| 10.0 * s * s);
        for (a, b) in f.iter().zip(want) {
            assert!((a - b).abs() < 1e-12, "{f:?}");
        }
    }
}
