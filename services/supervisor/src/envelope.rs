//! The flight envelope a swapped controller must keep during its probation (Simplex): the
//! new generation flies, the old one stays warm in shadow, and a pose outside the envelope
//! switches back to the old one within a frame. No I/O: the driver feeds it the poses and
//! the flying generation's set-point.
//!
//! The envelope, with its defaults (`[deployment]` keys of the same names override them):
//!
//! | key | default | what |
//! |---|---|---|
//! | `envelope-max-tilt-deg` | 10 | roll and pitch (the hover needs under 3°, the paper's missions under 8°) |
//! | `envelope-max-rate-deg-s` | 60 | roll, pitch and yaw rates |
//! | `envelope-max-error-m` | 0.12 | distance from the flying generation's set-point |
//! | `envelope-max-growth-m-s` | 0.3 | how fast that distance grows, over the last 0.5 s, once above half its bound |
//!
//! A bound must be broken by [`CONFIRM`] poses in a row (one noisy estimate is no reason to
//! change who flies); an invalid pose neither breaks nor confirms.

use std::collections::VecDeque;

/// Poses in a row outside the envelope before it is left.
pub const CONFIRM: u32 = 2;
/// The window of the error's growth, s.
const GROWTH_WINDOW_S: f64 = 0.5;

/// The bounds.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnvelopeLimits {
    pub max_tilt_deg: f64,
    pub max_rate_deg_s: f64,
    pub max_error_m: f64,
    pub max_growth_m_s: f64,
}

impl Default for EnvelopeLimits {
    fn default() -> Self {
        Self {
            max_tilt_deg: 10.0,
            max_rate_deg_s: 60.0,
            max_error_m: 0.12,
            max_growth_m_s: 0.3,
        }
    }
}

/// One pose as the envelope reads it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSample {
    /// Capture time, s (the pose's stamp: replayable).
    pub t: f64,
    pub position: [f64; 3],
    /// Yaw, pitch, roll, rad.
    pub yaw_pitch_roll: [f64; 3],
    /// Euler rates, rad/s.
    pub rates: [f64; 3],
    pub valid: bool,
}

/// The watch over one probation.
#[derive(Debug, Clone)]
pub struct Envelope {
    limits: EnvelopeLimits,
    outside: u32,
    errors: VecDeque<(f64, f64)>,
    /// The largest tilt (deg) and error (m) seen.
    pub worst_tilt_deg: f64,
    pub worst_error_m: f64,
}

impl Envelope {
    pub fn new(limits: EnvelopeLimits) -> Self {
        Self {
            limits,
            outside: 0,
            errors: VecDeque::new(),
            worst_tilt_deg: 0.0,
            worst_error_m: 0.0,
        }
    }

    /// The bound `p` breaks against `setpoint` (x, y, z), if any.
    fn broken(&mut self, p: &PoseSample, setpoint: [f64; 3]) -> Option<String> {
        let l = &self.limits;
        let [_, pitch, roll] = p.yaw_pitch_roll;
        let tilt = roll.abs().max(pitch.abs()).to_degrees();
        let rate = p
            .rates
            .iter()
            .fold(0.0f64, |m, r| m.max(r.abs()))
            .to_degrees();
        let error = (0..3)
            .map(|k| (p.position[k] - setpoint[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        self.worst_tilt_deg = self.worst_tilt_deg.max(tilt);
        self.worst_error_m = self.worst_error_m.max(error);
        self.errors.push_back((p.t, error));
        while self
            .errors
            .front()
            .is_some_and(|(t, _)| p.t - t > GROWTH_WINDOW_S)
        {
            self.errors.pop_front();
        }
        if !(tilt.is_finite() && rate.is_finite() && error.is_finite()) {
            return Some("a pose with non-finite numbers".into());
        }
        if tilt > l.max_tilt_deg {
            return Some(format!("tilt {tilt:.1}° > {:.1}°", l.max_tilt_deg));
        }
        if rate > l.max_rate_deg_s {
            return Some(format!(
                "body rate {rate:.0}°/s > {:.0}°/s",
                l.max_rate_deg_s
            ));
        }
        if error > l.max_error_m {
            return Some(format!(
                "{:.1} cm from the set-point > {:.1} cm",
                error * 100.0,
                l.max_error_m * 100.0
            ));
        }
        if let Some(&(t0, e0)) = self.errors.front() {
            let dt = p.t - t0;
            let growth = (error - e0) / dt;
            if dt >= GROWTH_WINDOW_S * 0.8
                && error > l.max_error_m / 2.0
                && growth > l.max_growth_m_s
            {
                return Some(format!(
                    "the error grows {growth:.2} m/s (at {:.1} cm) > {:.2} m/s",
                    error * 100.0,
                    l.max_growth_m_s
                ));
            }
        }
        None
    }

    /// One pose; `Some(reason)` once the envelope is left ([`CONFIRM`] poses in a row).
    pub fn on_pose(&mut self, p: &PoseSample, setpoint: [f64; 3]) -> Option<String> {
        if !p.valid {
            return None;
        }
        match self.broken(p, setpoint) {
            Some(why) => {
                self.outside += 1;
                (self.outside >= CONFIRM)
                    .then(|| format!("{why} ({} poses in a row)", self.outside))
            }
            None => {
                self.outside = 0;
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(t: f64, x: f64, roll_deg: f64) -> PoseSample {
        PoseSample {
            t,
            position: [x, 0.0, 1.0],
            yaw_pitch_roll: [0.0, 0.0, roll_deg.to_radians()],
            rates: [0.0; 3],
            valid: true,
        }
    }

    const SP: [f64; 3] = [0.0, 0.0, 1.0];

    #[test]
    fn a_steady_hover_with_noise_never_leaves_the_envelope() {
        let mut e = Envelope::new(EnvelopeLimits::default());
        for k in 0..3000 {
            let t = k as f64 / 30.0;
            let wobble = (t * 7.0).sin();
            assert_eq!(
                e.on_pose(&pose(t, 0.04 * wobble, 3.0 * wobble), SP),
                None,
                "t {t}"
            );
        }
        // one wild estimate alone is not enough
        assert_eq!(e.on_pose(&pose(100.0, 0.0, 40.0), SP), None);
        assert_eq!(e.on_pose(&pose(100.03, 0.0, 1.0), SP), None);
        // nor an invalid pose, however wild
        let mut bad = pose(100.1, 3.0, 90.0);
        bad.valid = false;
        assert_eq!(e.on_pose(&bad, SP), None);
    }

    #[test]
    fn a_growing_roll_oscillation_is_caught_before_it_reaches_fifteen_degrees() {
        // the PD swap under the realism rig: a roll oscillation growing to 28° in 1.5 s
        let mut e = Envelope::new(EnvelopeLimits::default());
        let mut left = None;
        for k in 0..60 {
            let t = k as f64 / 30.0;
            let roll = 2.0 * (t * 2.2).exp() * (t * 12.0).sin();
            if let Some(why) = e.on_pose(&pose(t, 0.0, roll), SP) {
                left = Some((t, why));
                break;
            }
        }
        let (t, why) = left.expect("left the envelope");
        assert!(why.contains("tilt"), "{why}");
        assert!(
            e.worst_tilt_deg < 15.0,
            "caught at {:.1}°",
            e.worst_tilt_deg
        );
        assert!(t < 1.5, "{t}");
    }

    #[test]
    fn drifting_away_is_caught_by_the_error_or_its_growth() {
        let mut e = Envelope::new(EnvelopeLimits::default());
        let mut left = None;
        for k in 0..100 {
            let t = k as f64 / 30.0;
            // 0.4 m/s away from the set-point
            if let Some(why) = e.on_pose(&pose(t, 0.4 * t, 0.0), SP) {
                left = Some((t, why));
                break;
            }
        }
        let (t, why) = left.unwrap();
        assert!(why.contains("grows") || why.contains("set-point"), "{why}");
        assert!(t < 0.4, "{t}: {why}");
        // a slow drift past the bound is caught by the bound itself
        let mut e = Envelope::new(EnvelopeLimits::default());
        let mut why = None;
        for k in 0..300 {
            let t = k as f64 / 30.0;
            why = e.on_pose(&pose(t, 0.02 * t, 0.0), SP);
            if why.is_some() {
                break;
            }
        }
        assert!(why.unwrap().contains("from the set-point"));
        assert!(e.worst_error_m < 0.13);
    }
}
