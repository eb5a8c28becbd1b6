//! The ground robot of the paper's §6 plan ("mobility will be introduced to the two-camera
//! system"): a differential-drive robot that carries the ground camera and a landing
//! platform, drives a route, and knows where it is only from its wheels.
//!
//! - [`relative`]: flying in R: the surface under the vehicle, the feed-forward of R's
//!   motion and the IMU as a filter in R takes it;
//! - [`route`]: the route file and the follower that drives it from the odometry;
//! - [`frames`]: the robot's frame R in W, and the transforms a relative pose needs;
//! - [`Rover`]: the kinematics (speed, turn-rate and acceleration limits), wheel slip (the
//!   realism), the truth, and the wheel odometry that drifts from it.
//!
//! No I/O and no clock: the caller steps it with the time that passed.

pub mod frames;
pub mod relative;
pub mod route;

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

use dualcam_model::rover::RoverSpec;

pub use frames::Motion;
pub use relative::{InRover, Relative, Surface, surface};
pub use route::{Command, Follower, Route, Segment};

/// A planar pose: position of the axle's centre on the floor and heading.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Planar {
    pub x: f64,
    pub y: f64,
    pub heading: f64,
}

impl Planar {
    /// Moves by `forward` m and `turn` rad, along the arc the two make.
    fn advance(&mut self, forward: f64, turn: f64) {
        // the chord of the arc, at the mean heading
        let mid = self.heading + turn / 2.0;
        let chord = if turn.abs() > 1e-9 {
            forward * (2.0 * (turn / 2.0).sin() / turn)
        } else {
            forward
        };
        self.x += chord * mid.cos();
        self.y += chord * mid.sin();
        self.heading = dualcam_model::frames::wrap_angle(self.heading + turn);
    }
}

/// One integration of a robot's motion: pose, speeds, and the previous speeds (for the
/// accelerations).
#[derive(Debug, Clone, Copy, Default)]
struct Track {
    pose: Planar,
    speed: f64,
    turn_rate: f64,
    accel: f64,
    turn_accel: f64,
}

impl Track {
    fn update(&mut self, speed: f64, turn_rate: f64, dt: f64) {
        if dt > 0.0 {
            self.accel = (speed - self.speed) / dt;
            self.turn_accel = (turn_rate - self.turn_rate) / dt;
        }
        // the mean of the speeds over the step (trapezoid)
        self.pose.advance(
            (speed + self.speed) / 2.0 * dt,
            (turn_rate + self.turn_rate) / 2.0 * dt,
        );
        self.speed = speed;
        self.turn_rate = turn_rate;
    }

    /// The frame R (at the camera, mounted per `spec`) of this track, in the track's W.
    fn motion(&self, spec: &RoverSpec) -> Motion {
        let (s, c) = self.pose.heading.sin_cos();
        let off = Vector3::new(
            c * spec.camera_offset[0] - s * spec.camera_offset[1],
            s * spec.camera_offset[0] + c * spec.camera_offset[1],
            0.0,
        );
        let fwd = Vector3::new(c, s, 0.0);
        let left = Vector3::new(-s, c, 0.0);
        let w = self.turn_rate;
        let cross = |a: f64, v: &Vector3<f64>| Vector3::new(-a * v.y, a * v.x, 0.0);
        Motion {
            origin: Vector3::new(self.pose.x, self.pose.y, spec.camera_height) + off,
            yaw: self.pose.heading,
            velocity: fwd * self.speed + cross(w, &off),
            yaw_rate: w,
            // tangential and centripetal acceleration of the axle, and of the offset
            acceleration: fwd * self.accel
                + left * (self.speed * w)
                + cross(self.turn_accel, &off)
                + cross(w, &cross(w, &off)),
            yaw_accel: self.turn_accel,
        }
    }
}

/// The robot: its route, its wheels, the truth and its odometry.
#[derive(Debug, Clone)]
pub struct Rover {
    spec: RoverSpec,
    follower: Follower,
    /// Commanded wheel speeds after the limits: mean forward and turn rate.
    wheel_speed: f64,
    wheel_turn: f64,
    truth: Track,
    odometry: Track,
    slip: [f64; 2],
    slip_age: f64,
    rng: rand::rngs::StdRng,
    distance: f64,
}

/// How often the wheels' slip is redrawn, s.
const SLIP_PERIOD: f64 = 0.1;

impl Rover {
    /// A robot of `spec` standing at `start` (the axle's centre on the floor), about to drive
    /// `route`; `seed` varies its slip.
    pub fn new(spec: RoverSpec, route: Route, start: Planar, seed: u64) -> Self {
        let track = Track {
            pose: start,
            ..Track::default()
        };
        Self {
            spec,
            follower: Follower::new(route),
            wheel_speed: 0.0,
            wheel_turn: 0.0,
            truth: track,
            odometry: track,
            slip: [spec.slip; 2],
            slip_age: f64::INFINITY,
            rng: rand::rngs::StdRng::seed_from_u64(spec.seed ^ seed.wrapping_mul(0x2545_F491)),
            distance: 0.0,
        }
    }

    /// The robot's description.
    pub fn spec(&self) -> &RoverSpec {
        &self.spec
    }

    /// The route's follower (which segment, how many done).
    pub fn follower(&self) -> &Follower {
        &self.follower
    }

    /// Metres driven (the truth).
    pub fn distance(&self) -> f64 {
        self.distance
    }

    /// Where R truly is and how it moves.
    pub fn truth(&self) -> Motion {
        self.truth.motion(&self.spec)
    }

    /// Where the robot believes R is (its wheel odometry, which drifts with slip and the
    /// encoders' scale error) and how it moves.
    pub fn odometry(&self) -> Motion {
        self.odometry.motion(&self.spec)
    }

    /// The truth's axle pose on the floor.
    pub fn pose(&self) -> Planar {
        self.truth.pose
    }

    /// Advances by `dt` s: the follower commands from the odometry, the wheels follow
    /// within the limits, the ground takes its slip.
    pub fn step(&mut self, dt: f64) {
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        let s = &self.spec;
        let cmd = self.follower.step(
            self.odometry.speed,
            self.odometry.turn_rate,
            dt,
            s.max_accel,
            s.max_turn_accel_deg.to_radians(),
        );
        let toward = |cur: f64, want: f64, rate: f64| cur + (want - cur).clamp(-rate, rate);
        self.wheel_speed = toward(
            self.wheel_speed,
            cmd.speed.clamp(-s.max_speed, s.max_speed),
            s.max_accel * dt,
        );
        let turn_max = s.max_turn_rate_deg.to_radians();
        self.wheel_turn = toward(
            self.wheel_turn,
            cmd.turn_rate.clamp(-turn_max, turn_max),
            s.max_turn_accel_deg.to_radians() * dt,
        );
        let b = s.wheel_base;
        let (left, right) = (
            self.wheel_speed - self.wheel_turn * b / 2.0,
            self.wheel_speed + self.wheel_turn * b / 2.0,
        );
        // the encoders read the wheels with their scale error …
        let e = s.odometry_scale_error;
        let (ol, or) = (left * (1.0 + e), right * (1.0 - e));
        self.odometry.update((ol + or) / 2.0, (or - ol) / b, dt);
        // … the ground takes what the slip leaves
        self.slip_age += dt;
        if self.slip_age >= SLIP_PERIOD {
            self.slip_age = 0.0;
            let noise = Normal::new(0.0, s.slip_noise.max(0.0)).unwrap_or_else(|_| {
                Normal::new(0.0, 0.0).expect("a zero deviation is a distribution")
            });
            for k in &mut self.slip {
                *k = (s.slip + noise.sample(&mut self.rng)).clamp(0.0, 0.9);
            }
        }
        let (gl, gr) = (left * (1.0 - self.slip[0]), right * (1.0 - self.slip[1]));
        self.truth.update((gl + gr) / 2.0, (gr - gl) / b, dt);
        self.distance += self.truth.speed.abs() * dt;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn route(text: &str) -> Route {
        Route::parse(text, "r.toml").unwrap()
    }

    const SQUARE_ISH: &str = "repeat = true\n[[segment]]\nkind = \"straight\"\nlength = 2.0\nspeed = 0.6\n[[segment]]\nkind = \"arc\"\nradius = 0.5\nangle-deg = 180.0\nspeed = 0.6\n";

    #[test]
    fn the_limits_hold_and_a_straight_line_is_driven_straight() {
        let spec = RoverSpec::default();
        let mut r = Rover::new(
            spec,
            route("[[segment]]\nkind = \"straight\"\nlength = 3.0\nspeed = 5.0\n"),
            Planar::default(),
            1,
        );
        let dt = 0.005;
        let mut prev = r.truth();
        for _ in 0..4000 {
            r.step(dt);
            let m = r.truth();
            assert!(m.velocity.norm() <= spec.max_speed + 1e-9);
            assert!(((m.velocity - prev.velocity).norm() / dt) <= spec.max_accel + 1e-6);
            assert!(m.yaw.abs() < 1e-12 && m.origin.y.abs() < 1e-12);
            prev = m;
        }
        // stopped at the end of its 3 m (the slowing stops it a little short or long)
        let p = r.pose();
        assert!((p.x - 3.0).abs() < 0.05, "{p:?}");
        assert!(r.follower().finished() && r.truth().velocity.norm() < 1e-9);
        assert_eq!(r.truth().origin.z, spec.camera_height);
    }

    #[test]
    fn an_ideal_robot_closes_its_loop_and_its_odometry_is_the_truth() {
        let mut r = Rover::new(
            RoverSpec::default(),
            route(SQUARE_ISH),
            Planar::default(),
            1,
        );
        let mut turned = false;
        // one lap: two straights and two half circles
        while r.follower().completed < 4 {
            r.step(0.001);
            turned |= r.truth().yaw_rate > 1.0;
            assert_eq!(r.truth(), r.odometry());
        }
        assert!(turned);
        // a closed racetrack: back at the start, heading ahead again (the turns' ramps in
        // and out of each arc cost a little position, never the heading)
        let p = r.pose();
        assert!(p.x.hypot(p.y) < 0.25 && p.heading.abs() < 0.02, "{p:?}");
    }

    #[test]
    fn slip_and_a_scale_error_make_the_odometry_drift_from_the_truth() {
        let spec = RoverSpec {
            slip: 0.03,
            slip_noise: 0.02,
            odometry_scale_error: 0.01,
            ..RoverSpec::default()
        };
        let mut r = Rover::new(spec, route(SQUARE_ISH), Planar::default(), 7);
        for _ in 0..20_000 {
            r.step(0.001);
        }
        let (t, o) = (r.truth(), r.odometry());
        let drift = (t.origin - o.origin).norm();
        assert!(drift > 0.05 && drift < 5.0, "drift {drift} m over 20 s");
        // the same seed drives the same slip
        let mut again = Rover::new(spec, route(SQUARE_ISH), Planar::default(), 7);
        for _ in 0..20_000 {
            again.step(0.001);
        }
        assert_eq!(again.truth(), t);
    }

    #[test]
    fn the_camera_offset_moves_with_the_heading_and_its_acceleration_is_consistent() {
        let spec = RoverSpec {
            camera_offset: [0.3, 0.1],
            ..RoverSpec::default()
        };
        let mut r = Rover::new(spec, route(SQUARE_ISH), Planar::default(), 1);
        let dt = 0.001;
        // into the arc, where the offset swings
        let mut prev: Option<Motion> = None;
        for i in 0..8000 {
            r.step(dt);
            let m = r.truth();
            if let Some(p) = prev
                && i > 10
            {
                let dv = (m.velocity - p.velocity) / dt;
                assert!(
                    (dv - m.acceleration).norm() < 0.05,
                    "at {i}: {dv:?} vs {:?}",
                    m.acceleration
                );
            }
            prev = Some(m);
        }
        let m = r.truth();
        let p = r.pose();
        let expect = Vector3::new(
            p.x + 0.3 * p.heading.cos() - 0.1 * p.heading.sin(),
            p.y + 0.3 * p.heading.sin() + 0.1 * p.heading.cos(),
            spec.camera_height,
        );
        assert!((m.origin - expect).norm() < 1e-12);
    }
}
