//! The robot's frame R and the world W: where R is and how it moves, and the transforms of
//! points, velocities and accelerations between the two.
//!
//! R turns about the vertical only (the robot drives on a level floor), so a body's attitude
//! in R is its attitude in W with the robot's heading taken off its yaw; roll and pitch are
//! the same in both frames.
//!
//! With p_W = o + R p_R (R = Rz(ψ), Ω = [ω ẑ]×):
//! - v_W = v_o + R (v_R + Ω p_R),
//! - a_W = a_o + R (a_R + 2 Ω v_R + Ω̇ p_R + Ω Ω p_R),
//!
//! so a body that R sees at p_R, v_R moves in R with the acceleration it has in W plus
//! [`Motion::frame_acceleration`]: −Rᵀ a_o − 2 ω×v_R − ω̇×p_R − ω×(ω×p_R).

use nalgebra::{Matrix3, Vector3};

/// Where the robot's frame R is in W and how it moves.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Motion {
    /// R's origin in W, m.
    pub origin: Vector3<f64>,
    /// R's heading (its x axis from W's, about z), rad.
    pub yaw: f64,
    /// The origin's velocity in W, m/s.
    pub velocity: Vector3<f64>,
    /// The heading's rate, rad/s.
    pub yaw_rate: f64,
    /// The origin's acceleration in W, m/s².
    pub acceleration: Vector3<f64>,
    /// The heading's acceleration, rad/s².
    pub yaw_accel: f64,
}

/// How long a robot's newest state is carried on to a later (or earlier) instant, s: a dozen
/// of the plant's ticks. The plant (the platform it rests the vehicle on) and the supervisor
/// (the truth it compares the poses with) carry the robot alike.
pub const CARRY_S: f64 = 0.05;

/// ω ẑ × v.
fn cross_z(w: f64, v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(-w * v.y, w * v.x, 0.0)
}

impl Motion {
    /// R at rest at `origin`, heading `yaw`.
    pub fn still(origin: Vector3<f64>, yaw: f64) -> Self {
        Self {
            origin,
            yaw,
            ..Self::default()
        }
    }

    /// The rotation of R into W.
    pub fn rotation(&self) -> Matrix3<f64> {
        let (s, c) = self.yaw.sin_cos();
        Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
    }

    /// A point of W in R.
    pub fn point_to_rover(&self, p_w: &Vector3<f64>) -> Vector3<f64> {
        self.rotation().transpose() * (p_w - self.origin)
    }

    /// A point of R in W.
    pub fn point_to_world(&self, p_r: &Vector3<f64>) -> Vector3<f64> {
        self.origin + self.rotation() * p_r
    }

    /// The velocity in R of a body at `p_w` moving at `v_w` in W.
    pub fn velocity_to_rover(&self, p_w: &Vector3<f64>, v_w: &Vector3<f64>) -> Vector3<f64> {
        let p_r = self.point_to_rover(p_w);
        self.rotation().transpose() * (v_w - self.velocity) - cross_z(self.yaw_rate, &p_r)
    }

    /// The velocity in W of a body at `p_r` moving at `v_r` in R.
    pub fn velocity_to_world(&self, p_r: &Vector3<f64>, v_r: &Vector3<f64>) -> Vector3<f64> {
        self.velocity + self.rotation() * (v_r + cross_z(self.yaw_rate, p_r))
    }

    /// A direction (a force, an acceleration) of W in R.
    pub fn vector_to_rover(&self, v_w: &Vector3<f64>) -> Vector3<f64> {
        self.rotation().transpose() * v_w
    }

    /// The acceleration R's own motion adds, in R, to a body at `p_r` moving at `v_r` in R
    /// (see the module's docs): what a controller holding a set-point in R feeds forward.
    pub fn frame_acceleration(&self, p_r: &Vector3<f64>, v_r: &Vector3<f64>) -> Vector3<f64> {
        let w = self.yaw_rate;
        -self.vector_to_rover(&self.acceleration)
            - 2.0 * cross_z(w, v_r)
            - cross_z(self.yaw_accel, p_r)
            - cross_z(w, &cross_z(w, p_r))
    }

    /// R `dt` s on, its acceleration and turn acceleration held: where a state stamped a
    /// little before an instant puts R at that instant.
    pub fn advanced(&self, dt: f64) -> Self {
        Self {
            origin: self.origin + self.velocity * dt + self.acceleration * (dt * dt / 2.0),
            yaw: self.yaw + self.yaw_rate * dt + self.yaw_accel * (dt * dt / 2.0),
            velocity: self.velocity + self.acceleration * dt,
            yaw_rate: self.yaw_rate + self.yaw_accel * dt,
            ..*self
        }
    }

    /// R `dt` s on from a state, for a state at most `limit` s away ([`Self::advanced`]);
    /// further, R is carried `limit` s and then stands (no velocity, no turn): a robot gone
    /// silent is not extrapolated without end.
    pub fn carried(&self, dt: f64, limit: f64) -> Self {
        let m = self.advanced(dt.clamp(-limit, limit));
        if dt.abs() <= limit {
            m
        } else {
            Self {
                velocity: Vector3::zeros(),
                yaw_rate: 0.0,
                acceleration: Vector3::zeros(),
                yaw_accel: 0.0,
                ..m
            }
        }
    }

    /// A yaw of W as a yaw in R, wrapped to (−π, π].
    pub fn yaw_to_rover(&self, yaw_w: f64) -> f64 {
        dualcam_model::frames::wrap_angle(yaw_w - self.yaw)
    }
}

impl From<Motion> for dualcam_ipc::RoverMotion {
    fn from(m: Motion) -> Self {
        Self {
            origin: m.origin.into(),
            yaw: m.yaw,
            velocity: m.velocity.into(),
            yaw_rate: m.yaw_rate,
            acceleration: m.acceleration.into(),
            yaw_accel: m.yaw_accel,
        }
    }
}

impl Motion {
    /// The motion a message carries, or `None` when a field is not finite (a peer's bad
    /// message is refused, never flown).
    pub fn from_wire(m: &dualcam_ipc::RoverMotion) -> Option<Self> {
        let all = [
            m.origin.as_slice(),
            &[m.yaw, m.yaw_rate, m.yaw_accel],
            &m.velocity,
            &m.acceleration,
        ];
        all.iter()
            .all(|v| v.iter().all(|x| x.is_finite()))
            .then(|| Self {
                origin: m.origin.into(),
                yaw: m.yaw,
                velocity: m.velocity.into(),
                yaw_rate: m.yaw_rate,
                acceleration: m.acceleration.into(),
                yaw_accel: m.yaw_accel,
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn motion(v: [f64; 9]) -> Motion {
        Motion {
            origin: Vector3::new(v[0], v[1], 0.3),
            yaw: v[2],
            velocity: Vector3::new(v[3], v[4], 0.0),
            yaw_rate: v[5],
            acceleration: Vector3::new(v[6], v[7], 0.0),
            yaw_accel: v[8],
        }
    }

    proptest! {
        #[test]
        fn points_and_velocities_go_there_and_back(
            m in prop::array::uniform9(-3.0f64..3.0),
            p in prop::array::uniform3(-5.0f64..5.0),
            v in prop::array::uniform3(-2.0f64..2.0),
        ) {
            let m = motion(m);
            let (p, v) = (Vector3::from(p), Vector3::from(v));
            let p_r = m.point_to_rover(&p);
            prop_assert!((m.point_to_world(&p_r) - p).norm() < 1e-9);
            let v_r = m.velocity_to_rover(&p, &v);
            prop_assert!((m.velocity_to_world(&p_r, &v_r) - v).norm() < 1e-9);
        }

        /// The frame acceleration is the second derivative of the relative position of a body
        /// at rest in W, taken numerically along R's own motion.
        #[test]
        fn the_frame_acceleration_is_what_a_body_at_rest_in_w_sees(
            m in prop::array::uniform9(-1.0f64..1.0),
            p in prop::array::uniform3(-2.0f64..2.0),
        ) {
            let m0 = motion(m);
            let p = Vector3::from(p);
            // R moving with constant acceleration and yaw acceleration from m0
            let at = |t: f64| Motion {
                origin: m0.origin + m0.velocity * t + m0.acceleration * (t * t / 2.0),
                yaw: m0.yaw + m0.yaw_rate * t + m0.yaw_accel * t * t / 2.0,
                velocity: m0.velocity + m0.acceleration * t,
                yaw_rate: m0.yaw_rate + m0.yaw_accel * t,
                ..m0
            };
            let h = 1e-3;
            let rel = |t: f64| at(t).point_to_rover(&p);
            let numeric = (rel(h) - 2.0 * rel(0.0) + rel(-h)) / (h * h);
            let v_r = m0.velocity_to_rover(&p, &Vector3::zeros());
            let analytic = m0.frame_acceleration(&rel(0.0), &v_r);
            prop_assert!((numeric - analytic).norm() < 1e-4, "{numeric:?} vs {analytic:?}");
            // and the velocity is the first derivative
            let dv = (rel(h) - rel(-h)) / (2.0 * h);
            prop_assert!((dv - v_r).norm() < 1e-5);
        }
    }

    #[test]
    fn a_motion_crosses_the_wire_and_a_bad_one_is_refused() {
        let m = motion([0.1, -0.2, 0.3, 0.4, -0.5, 0.6, 0.7, -0.8, 0.9]);
        let w = dualcam_ipc::RoverMotion::from(m);
        assert_eq!(Motion::from_wire(&w), Some(m));
        let bad = dualcam_ipc::RoverMotion {
            yaw_rate: f64::NAN,
            ..w
        };
        assert_eq!(Motion::from_wire(&bad), None);
        // carried on at its rates: a half second of a constant turn
        let turning = Motion {
            yaw_rate: 0.4,
            ..Motion::still(Vector3::zeros(), 0.0)
        };
        assert!((turning.advanced(0.5).yaw - 0.2).abs() < 1e-12);
        // within the limit carried on, back or forth; beyond it, carried to it and standing
        assert!((turning.carried(-0.05, 0.1).yaw + 0.02).abs() < 1e-12);
        let stood = turning.carried(10.0, 0.1);
        assert!((stood.yaw - 0.04).abs() < 1e-12 && stood.yaw_rate == 0.0);
    }

    #[test]
    fn a_yaw_in_r_is_the_yaw_less_the_heading() {
        let m = Motion::still(Vector3::zeros(), 3.0);
        assert!((m.yaw_to_rover(-3.0) - (-6.0 + std::f64::consts::TAU)).abs() < 1e-12);
    }
}
