//! Flying in the robot's frame R: what the robot's motion does to a vehicle that R sees.
//!
//! - [`surface`]: what a vehicle would rest on, the platform's top when over it (carried and
//!   turned with the robot), else the floor;
//! - [`Relative`]: the acceleration R's motion adds to a vehicle held in R (the frame's own
//!   acceleration, and the extra drag of flying through still air at the robot's speed),
//!   which a controller feeds forward; and an IMU's sample as a filter working in R takes
//!   it (the specific force with the frame's acceleration added, the gyro with R's turn
//!   taken out). Both from the robot's odometry, never its truth.
//!
//! A fusing estimator's disturbance (what the IMU feels that the thrust does not explain)
//! already holds the robot's part, low-passed at its time constant; [`Relative`] then keeps
//! the same low-pass of what it feeds forward and adds only what the filter has not caught
//! up with yet, so that the sum is the disturbance and the robot's part of now.

use nalgebra::{Matrix3, Vector3};

use dualcam_model::rover::RoverSpec;
use dualcam_model::vehicle::QuadParams;

use crate::Motion;

/// What a vehicle would rest on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Surface {
    /// Its height in W, m.
    pub z: f64,
    /// Its velocity (W) and yaw rate there.
    pub velocity: Vector3<f64>,
    pub yaw_rate: f64,
    /// The robot's platform (not the floor).
    pub platform: bool,
}

/// The surface under a vehicle at `p_w` (W) when R is at `m`: the platform's top when over
/// it and not below it (5 cm of slack: a vehicle sinking onto it), else the floor (W's z = 0).
pub fn surface(spec: &RoverSpec, m: &Motion, p_w: &Vector3<f64>) -> Surface {
    let p = m.point_to_rover(p_w);
    if spec.over_platform(p.x, p.y) && p.z >= spec.platform_z - 0.05 {
        let top = Vector3::new(p.x, p.y, spec.platform_z);
        Surface {
            z: m.point_to_world(&top).z,
            velocity: m.velocity_to_world(&top, &Vector3::zeros()),
            yaw_rate: m.yaw_rate,
            platform: true,
        }
    } else {
        Surface {
            z: 0.0,
            velocity: Vector3::zeros(),
            yaw_rate: 0.0,
            platform: false,
        }
    }
}

/// A vehicle as R sees it: position and velocity in R, attitude body into R.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InRover {
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
    pub attitude: Matrix3<f64>,
}

/// The robot's part of a relative flight's dynamics, from the odometry.
#[derive(Debug, Clone, PartialEq)]
pub struct Relative {
    vehicle: QuadParams,
    /// With a fusing estimator: its disturbance's time constant, s, and what is fed forward
    /// through the same low-pass.
    fused_tau: Option<f64>,
    lp: Vector3<f64>,
}

impl Relative {
    /// For `vehicle`; `fused_tau` the fusing estimator's disturbance time constant (s) when
    /// the poses flown are fused.
    pub fn new(vehicle: QuadParams, fused_tau: Option<f64>) -> Self {
        Self {
            vehicle,
            fused_tau,
            lp: Vector3::zeros(),
        }
    }

    /// What the robot's motion `odo` adds to the acceleration in R of vehicle `v`: the
    /// frame's own acceleration, and the extra drag of flying at the robot's speed.
    fn terms(&self, odo: &Motion, v: &InRover) -> (Vector3<f64>, Vector3<f64>) {
        let frame = odo.frame_acceleration(&v.position, &v.velocity);
        // the vehicle's velocity through still air, in R, then in the body's axes
        let v_w = odo.rotation().transpose() * odo.velocity_to_world(&v.position, &v.velocity);
        let r_rb = &v.attitude;
        let drag_of = |u: &Vector3<f64>| {
            r_rb * self.vehicle.drag_force(&(r_rb.transpose() * u)) / self.vehicle.mass
        };
        // the drag the robot's motion adds: at the velocity in W less the one in R alone
        (frame, drag_of(&v.velocity) - drag_of(&v_w))
    }

    /// The acceleration to feed forward (added to the estimate's disturbance) for vehicle
    /// `v` while R moves as `odo`.
    pub fn feedforward(&self, odo: &Motion, v: &InRover) -> Vector3<f64> {
        let (frame, drag) = self.terms(odo, v);
        let now = frame + drag;
        match self.fused_tau {
            Some(_) => now - self.lp,
            None => now,
        }
    }

    /// An IMU sample (`gyro`, rad/s, and `accel`, m/s², in the body) as a filter working
    /// in R takes it, for vehicle `v` while R moves as `odo`; `dt` is the time since the
    /// previous sample (it advances the feed-forward's low-pass).
    pub fn imu(
        &mut self,
        odo: &Motion,
        v: &InRover,
        gyro: Vector3<f64>,
        accel: Vector3<f64>,
        dt: f64,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let (frame, drag) = self.terms(odo, v);
        if let Some(tau) = self.fused_tau
            && dt.is_finite()
            && dt > 0.0
        {
            self.lp += (frame + drag - self.lp) * (dt / tau).min(1.0);
        }
        let r_rb = &v.attitude;
        (
            gyro - r_rb.transpose() * Vector3::new(0.0, 0.0, odo.yaw_rate),
            accel + r_rb.transpose() * frame,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn level_at(p: [f64; 3]) -> InRover {
        InRover {
            position: Vector3::from(p),
            velocity: Vector3::zeros(),
            attitude: Matrix3::identity(),
        }
    }

    fn braking() -> Motion {
        Motion {
            velocity: Vector3::new(0.5, 0.0, 0.0),
            acceleration: Vector3::new(-0.4, 0.0, 0.0),
            yaw_rate: 0.3,
            ..Motion::still(Vector3::zeros(), 0.0)
        }
    }

    #[test]
    fn over_the_platform_the_ground_is_its_top_and_moves_with_it() {
        let spec = RoverSpec::default();
        let m = braking();
        let on = m.point_to_world(&Vector3::new(0.1, 0.0, spec.platform_z + 0.3));
        let top = surface(&spec, &m, &on);
        assert!((top.z - spec.platform_z).abs() < 1e-12 && top.platform);
        assert!((top.velocity - Vector3::new(0.5, 0.03, 0.0)).norm() < 1e-12);
        let beside = m.point_to_world(&Vector3::new(1.0, 0.0, 0.2));
        let floor = surface(&spec, &m, &beside);
        assert!(!floor.platform && floor.z == 0.0 && floor.velocity == Vector3::zeros());
    }

    #[test]
    fn a_vision_only_flight_feeds_the_whole_frame_acceleration_forward() {
        let r = Relative::new(QuadParams::PAPER, None);
        let v = level_at([0.0, 0.0, 1.0]);
        let ff = r.feedforward(&braking(), &v);
        // braking ahead pushes the vehicle forward in R, and the air it is carried through
        // at 0.5 m/s pulls it back; a still robot adds nothing
        let p = QuadParams::PAPER;
        let want = 0.4 - p.drag[0] * 0.25 / p.mass;
        assert!(
            want.abs() > 0.05 && (ff - Vector3::new(want, 0.0, 0.0)).norm() < 1e-12,
            "{ff:?}"
        );
        let still = Motion::still(Vector3::new(2.0, 1.0, 0.0), 0.7);
        assert!(r.feedforward(&still, &v).norm() < 1e-12);
    }

    #[test]
    fn a_fused_flight_feeds_forward_only_what_the_filter_has_not_caught_up_with() {
        let mut r = Relative::new(QuadParams::PAPER, Some(0.5));
        let v = level_at([0.0, 0.0, 1.0]);
        let m = braking();
        let first = r.feedforward(&m, &v);
        for _ in 0..5000 {
            r.imu(&m, &v, Vector3::zeros(), Vector3::zeros(), 0.001);
        }
        let later = r.feedforward(&m, &v);
        assert!(
            first.norm() > 0.05 && later.norm() < 1e-3 * first.norm(),
            "{later:?}"
        );
        // a bad dt leaves the low-pass as it was
        r.imu(&m, &v, Vector3::zeros(), Vector3::zeros(), f64::NAN);
        assert_eq!(r.feedforward(&m, &v), later);
    }

    #[test]
    fn the_imu_in_r_loses_the_robots_turn_and_gains_its_acceleration() {
        let mut r = Relative::new(QuadParams::PAPER, None);
        let v = level_at([0.0, 0.0, 1.0]);
        let m = braking();
        let (g, a) = r.imu(
            &m,
            &v,
            Vector3::new(0.0, 0.0, 0.3),
            Vector3::new(0.0, 0.0, 9.81),
            0.001,
        );
        assert!(g.norm() < 1e-12, "{g:?}");
        assert!((a - Vector3::new(0.4, 0.0, 9.81)).norm() < 0.2, "{a:?}");
    }
}
