//! The ground robot as a process of the set (the paper's §6): it carries the ground camera
//! and the landing platform, drives its route in the plant's simulated time and publishes
//! `rover` ([`dualcam_ipc::RoverState`]: its truth and its drifting wheel odometry).
//!
//! The logic is here, without I/O: [`Drive`] steps the robot to each simulated instant the
//! plant's truth carries (time is the messages' stamps, so a replay drives it the same), and
//! [`Watch`] sees the vehicle from the robot: where it touched down and whether it rests on
//! the platform with its motors stopped. [`service`] is the process.

pub mod service;

use nalgebra::Vector3;

use dualcam_ipc::{RoverMotion, RoverState};
use dualcam_model::rover::RoverSpec;
use dualcam_rover::{Motion, Rover};

/// The robot's step, ns (its kinematics' and slip's time step).
pub const STEP_NS: u64 = 1_000_000;

/// The longest time stepped at once, ns: a later instant (a peer's bad stamp) re-anchors the
/// robot's clock there without driving the time between, and is counted.
pub const MAX_JUMP_NS: u64 = 10_000_000_000;

/// The robot, stepped to the instants it is given.
pub struct Drive {
    rover: Rover,
    /// The simulated instant it has been stepped to.
    at_ns: Option<u64>,
    /// Instants given that were older than the last (a plant restarted): held, counted.
    pub back_in_time: u64,
    /// Instants more than [`MAX_JUMP_NS`] after the last, counted: one alone is refused,
    /// two in a row re-anchor the clock.
    pub jumps: u64,
    /// The last such instant, waiting for a second.
    pending: Option<u64>,
}

impl Drive {
    /// `rover` at its start; its clock starts at the first instant given.
    pub fn new(rover: Rover) -> Self {
        Self {
            rover,
            at_ns: None,
            back_in_time: 0,
            jumps: 0,
            pending: None,
        }
    }

    /// Steps to the simulated instant `t_ns` (whole steps of [`STEP_NS`]): the steps taken.
    pub fn advance_to(&mut self, t_ns: u64) -> u64 {
        let Some(at) = self.at_ns else {
            self.at_ns = Some(t_ns);
            return 0;
        };
        if t_ns < at {
            self.back_in_time += 1;
            return 0;
        }
        if t_ns - at > MAX_JUMP_NS {
            // one wild stamp is refused; a second that follows it on moves the clock there
            // (a plant that truly jumped), without driving the time between
            self.jumps += 1;
            let confirmed = self
                .pending
                .is_some_and(|c| t_ns >= c && t_ns - c <= MAX_JUMP_NS);
            self.pending = Some(t_ns);
            if confirmed {
                self.at_ns = Some(t_ns);
                self.pending = None;
            }
            return 0;
        }
        self.pending = None;
        let steps = (t_ns - at) / STEP_NS;
        let dt = STEP_NS as f64 * 1e-9;
        for _ in 0..steps {
            self.rover.step(dt);
        }
        self.at_ns = Some(at + steps * STEP_NS);
        steps
    }

    /// The simulated instant stepped to, ns.
    pub fn at_ns(&self) -> Option<u64> {
        self.at_ns
    }

    /// The robot.
    pub fn rover(&self) -> &Rover {
        &self.rover
    }

    /// The state to publish, as the `seq`-th.
    pub fn state(&self, seq: u64, stamp_ns: u64) -> RoverState {
        RoverState {
            seq,
            sim_time_ns: self.at_ns.unwrap_or(0),
            stamp_ns,
            truth: RoverMotion::from(self.rover.truth()),
            odometry: RoverMotion::from(self.rover.odometry()),
            distance_m: self.rover.distance(),
            platform: {
                let s = self.rover.spec();
                [s.platform_size[0], s.platform_size[1], s.platform_z]
            },
            truth_known: 1,
        }
    }
}

/// A rotor's force under this is a stopped motor, N (hover is 1.4 N a rotor).
pub const MOTOR_OFF_N: f64 = 1e-3;

/// The vehicle's first touchdown after it flew.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Touchdown {
    /// Simulated time, s.
    pub t_s: f64,
    /// Vertical speed into the surface, m/s (positive down).
    pub speed_m_s: f64,
    /// The surface's own horizontal speed there (the robot driving the platform), m/s.
    pub surface_speed_m_s: f64,
    /// On the platform (not the floor).
    pub on_platform: bool,
}

/// What the robot saw of the vehicle, for the summary.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Seen {
    /// The vehicle's last position in R, m.
    pub position_in_r: [f64; 3],
    /// Its horizontal distance from the platform's centre, m.
    pub offset_m: f64,
    /// Its height above what is under it (the platform's top or the floor), m.
    pub clearance_m: f64,
    /// What is under it is the platform.
    pub over_platform: bool,
    /// Its motors were stopped (under [`MOTOR_OFF_N`] on every rotor: a rotor's lag lets its
    /// force decay, never reach zero).
    pub motors_off: bool,
    /// It has flown (been 10 cm clear of every surface).
    pub flew: bool,
    /// It touched the floor after it flew (it fell off, or landed beside the platform).
    pub floor_contact: bool,
    pub touchdown: Option<Touchdown>,
}

impl Seen {
    /// It came down on the platform and rests there with its motors stopped.
    pub fn landed_on_platform(&self) -> bool {
        self.flew
            && !self.floor_contact
            && self.touchdown.is_some_and(|t| t.on_platform)
            && self.over_platform
            && self.motors_off
            && self.clearance_m < 0.01
    }
}

/// Watches the vehicle from the robot.
pub struct Watch {
    spec: RoverSpec,
    pub seen: Seen,
}

impl Watch {
    /// For a robot of `spec`.
    pub fn new(spec: RoverSpec) -> Self {
        Self {
            spec,
            seen: Seen::default(),
        }
    }

    /// The vehicle at `t_s` (simulated), at `p_w` moving at `v_w` in W with its rotors'
    /// `forces`, while R truly is at `r`.
    pub fn observe(
        &mut self,
        t_s: f64,
        r: &Motion,
        p_w: &Vector3<f64>,
        v_w: &Vector3<f64>,
        forces: &[f64; 4],
    ) {
        let under = dualcam_rover::surface(&self.spec, r, p_w);
        let rel = r.point_to_rover(p_w);
        let clear = p_w.z - under.z;
        let s = &mut self.seen;
        if clear > 0.1 {
            s.flew = true;
        }
        if s.flew && clear < 0.003 {
            if !under.platform {
                s.floor_contact = true;
            }
            if s.touchdown.is_none() {
                s.touchdown = Some(Touchdown {
                    t_s,
                    speed_m_s: -(v_w - under.velocity).z,
                    surface_speed_m_s: under.velocity.xy().norm(),
                    on_platform: under.platform,
                });
            }
        }
        s.position_in_r = rel.into();
        s.offset_m = rel.x.hypot(rel.y);
        s.clearance_m = clear;
        s.over_platform = under.platform;
        s.motors_off = forces.iter().all(|f| f.abs() < MOTOR_OFF_N);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualcam_rover::{Planar, Route};

    fn driving() -> Rover {
        let route = Route::parse(
            "[[segment]]\nkind = \"straight\"\nlength = 100.0\nspeed = 0.3\n",
            "r.toml",
        )
        .unwrap();
        let spec = RoverSpec {
            slip: 0.02,
            slip_noise: 0.01,
            odometry_scale_error: 0.001,
            ..RoverSpec::default()
        };
        Rover::new(spec, route, Planar::default(), 1)
    }

    #[test]
    fn the_robot_is_stepped_in_the_plants_time_and_holds_when_it_goes_back() {
        let mut d = Drive::new(driving());
        assert_eq!(
            d.advance_to(5_000_000_000),
            0,
            "the first instant starts the clock"
        );
        // 4.1666 ms: four whole steps, the rest carried to the next instant
        assert_eq!(d.advance_to(5_004_166_666), 4);
        assert_eq!(d.advance_to(5_008_333_333), 4);
        assert_eq!(d.at_ns(), Some(5_008_000_000));
        assert_eq!(d.advance_to(1_000), 0);
        assert_eq!(d.back_in_time, 1);
        // a stamp years on is refused, counted, and the robot goes on from where it was
        assert_eq!(d.advance_to(u64::MAX / 2), 0);
        assert_eq!((d.jumps, d.at_ns()), (1, Some(5_008_000_000)));
        assert_eq!(d.advance_to(5_012_000_000), 4);
        // two in a row (a plant that truly jumped) move the clock there
        d.advance_to(100_000_000_000);
        d.advance_to(100_004_000_000);
        assert_eq!((d.jumps, d.at_ns()), (3, Some(100_004_000_000)));
        assert_eq!(d.advance_to(100_008_000_000), 4);
        let mut d = Drive::new(driving());
        d.advance_to(5_000_000_000);
        d.advance_to(15_000_000_000);
        let s = d.state(7, 42);
        assert_eq!((s.seq, s.stamp_ns, s.truth_known), (7, 42, 1));
        assert!(s.truth.velocity[0] > 0.25 && s.distance_m > 1.0, "{s:?}");
        // the odometry drifts from the truth with the wheels' slip
        assert_ne!(s.truth.origin, s.odometry.origin);
    }

    #[test]
    fn the_same_instants_drive_the_same_robot() {
        let run = || {
            let mut d = Drive::new(driving());
            for k in 0..2400u64 {
                d.advance_to(k * 4_166_667);
            }
            d.state(1, 0)
        };
        assert_eq!(run(), run());
    }

    #[test]
    fn a_landing_on_the_platform_is_seen_and_one_beside_it_is_not() {
        let spec = RoverSpec::default();
        let r = Motion {
            velocity: Vector3::new(0.3, 0.0, 0.0),
            ..Motion::still(Vector3::new(1.0, 0.0, spec.camera_height), 0.0)
        };
        let top = spec.camera_height + spec.platform_z;
        let hover = [1.4; 4];
        let mut w = Watch::new(spec);
        w.observe(
            0.0,
            &r,
            &Vector3::new(1.02, 0.0, top + 0.5),
            &Vector3::zeros(),
            &hover,
        );
        assert!(w.seen.flew && w.seen.touchdown.is_none());
        w.observe(
            1.0,
            &r,
            &Vector3::new(1.02, 0.0, top),
            &Vector3::new(0.0, 0.0, -0.12),
            &hover,
        );
        assert!(!w.seen.landed_on_platform(), "the motors still run");
        w.observe(
            1.5,
            &r,
            &Vector3::new(1.02, 0.0, top),
            &Vector3::zeros(),
            &[2e-4; 4],
        );
        assert!(w.seen.landed_on_platform(), "{:?}", w.seen);
        let t = w.seen.touchdown.unwrap();
        assert!((t.speed_m_s - 0.12).abs() < 1e-12 && t.on_platform);
        assert!((t.surface_speed_m_s - 0.3).abs() < 1e-12, "{t:?}");
        assert!((w.seen.offset_m - 0.02).abs() < 1e-9);

        let mut beside = Watch::new(spec);
        beside.observe(
            0.0,
            &r,
            &Vector3::new(2.0, 0.0, 1.0),
            &Vector3::zeros(),
            &hover,
        );
        beside.observe(
            2.0,
            &r,
            &Vector3::new(2.0, 0.0, 0.0),
            &Vector3::zeros(),
            &[0.0; 4],
        );
        assert!(beside.seen.floor_contact && !beside.seen.landed_on_platform());
    }
}
