//! The vehicle's state between W and the frame R of the robot that carries the ground
//! camera (see `dualcam_rover::frames`): what the cameras on the robot see is the state in R.

use nalgebra::Vector3;

use dualcam_rover::Motion;

use crate::State;

/// A state given in R (a start on the platform) as the state in W, R at `m`.
pub fn to_world(m: &Motion, s: &State) -> State {
    let mut w = *s;
    w.position = m.point_to_world(&s.position);
    w.euler.z = dualcam_model::frames::wrap_angle(s.euler.z + m.yaw);
    let v_w = m.velocity_to_world(&s.position, &(s.rotation() * s.body_velocity));
    w.body_velocity = w.rotation().transpose() * v_w;
    w.body_rates = s.body_rates + w.rotation().transpose() * Vector3::new(0.0, 0.0, m.yaw_rate);
    w
}

/// The state of W as R at `m` sees it.
pub fn to_rover(m: &Motion, s: &State) -> State {
    let mut r = *s;
    r.position = m.point_to_rover(&s.position);
    r.euler.z = m.yaw_to_rover(s.euler.z);
    let v_r = m.velocity_to_rover(&s.position, &s.world_velocity());
    r.body_velocity = r.rotation().transpose() * v_r;
    r.body_rates = s.body_rates - s.rotation().transpose() * Vector3::new(0.0, 0.0, m.yaw_rate);
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_state_goes_to_the_robots_frame_and_back() {
        let m = Motion {
            origin: Vector3::new(1.0, -2.0, 0.25),
            yaw: 0.8,
            velocity: Vector3::new(0.3, 0.2, 0.0),
            yaw_rate: 0.4,
            acceleration: Vector3::new(0.1, 0.0, 0.0),
            yaw_accel: 0.2,
        };
        let mut s = State::at(0.3, -0.2, 1.1).with_attitude(0.4, 0.05, -0.03);
        s.body_velocity = Vector3::new(0.2, -0.1, 0.05);
        s.body_rates = Vector3::new(0.1, 0.0, -0.2);
        let back = to_world(&m, &to_rover(&m, &s));
        assert!((back.position - s.position).norm() < 1e-12);
        assert!((back.euler - s.euler).norm() < 1e-12);
        assert!((back.body_velocity - s.body_velocity).norm() < 1e-12);
        assert!((back.body_rates - s.body_rates).norm() < 1e-12);
        // a vehicle held still in R moves in W as the robot does
        let held = to_world(&m, &State::at(0.0, 0.0, 0.5));
        let want = m.velocity_to_world(&Vector3::new(0.0, 0.0, 0.5), &Vector3::zeros());
        assert!((held.world_velocity() - want).norm() < 1e-12);
    }
}
