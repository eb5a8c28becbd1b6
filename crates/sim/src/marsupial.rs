//! The ground camera on a robot, in lock-step (a scenario with `route`, on a rig with a
//! `[rover]`): the robot drives its route under the vehicle, the cameras see the scene
//! from the robot's moving frame R, the estimator's poses are in R, and a mission's
//! set-points are held in R. The plant flies in W; the robot's platform is the ground it
//! rests on when over it.
//!
//! What the robot tells the vehicle is its wheel odometry, never its truth: the controller
//! feeds forward the acceleration R's motion adds ([`dualcam_rover::Motion::frame_acceleration`]),
//! and the fusing estimator takes the IMU with R's motion taken out, both from the odometry.
//! Following the robot also means flying through the air at its speed: the feed-forward
//! adds the drag of eq. (9) at the vehicle's velocity in W (its velocity in R plus the
//! robot's). The fusing estimator's disturbance (what the IMU feels that the thrust does
//! not explain) holds both, low-passed: the feed-forward then adds only what its low-pass
//! has not caught up with yet, so that the sum is the disturbance and the robot's part of
//! now.

use nalgebra::{Matrix3, Vector3};

use dualcam_controller::landing::Phase;
use dualcam_model::estimate::Estimate;
use dualcam_model::rover::RoverSpec;
use dualcam_model::vehicle::QuadParams;
use dualcam_plant::State;
use dualcam_rover::{Motion, Planar, Route, Rover};

/// The vehicle's touchdown on the platform (or beside it).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Touchdown {
    /// Simulated time, s.
    pub t_s: f64,
    /// Horizontal distance from the platform's centre where the vehicle rests when its motors
    /// stop (at first contact if they never do), m.
    pub offset_m: f64,
    /// Vertical speed into the surface at first contact, m/s (positive down).
    pub speed_m_s: f64,
    /// It touched the platform (not the floor beside it).
    pub on_platform: bool,
}

/// What a robot run measured.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct RoverCounts {
    /// Relative hold error while following (after the first [`FOLLOW_SETTLE_S`] of a
    /// follow step): rms and worst, m, and the samples.
    pub follow_rms_m: f64,
    pub follow_max_m: f64,
    pub follow_samples: u64,
    /// The first touchdown after the land-on step began.
    pub touchdown: Option<Touchdown>,
    /// Land-on aborts (climbs), and whether it gave up.
    pub aborts: u32,
    pub gave_up: bool,
    /// When the land-on step began, s.
    pub land_started_s: Option<f64>,
    /// The robot's distance driven (truth), and how far its odometry had drifted at the end, m.
    pub distance_m: f64,
    pub odometry_drift_m: f64,
    /// The vehicle touched the floor (fell off the platform, or landed beside it).
    pub floor_contact: bool,
    /// The land-on ended with the motors stopped (the vehicle came to rest).
    pub rested: bool,
    /// The sum of the squared hold errors, m² (for the rms).
    #[serde(skip)]
    pub follow_sq: f64,
}

impl RoverCounts {
    /// The landing was on the platform.
    pub fn landed(&self) -> bool {
        self.rested
            && !self.gave_up
            && self.touchdown.is_some_and(|t| t.on_platform)
            && !self.floor_contact
    }

    /// Time from the land-on step to touchdown, s.
    pub fn landing_time_s(&self) -> Option<f64> {
        Some(self.touchdown?.t_s - self.land_started_s?)
    }
}

/// An estimate's attitude, body into R.
fn attitude(est: &Estimate) -> Matrix3<f64> {
    dualcam_model::frames::rotation(est.euler.z, est.euler.y, est.euler.x)
}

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

/// Seconds of a follow step before its hold is measured (the set-point ramps there).
pub const FOLLOW_SETTLE_S: f64 = 3.0;

/// The robot and its frame, beside the plant.
pub struct RoverRun {
    rover: Rover,
    spec: RoverSpec,
    pub counts: RoverCounts,
    /// The vehicle has been clear of every surface.
    airborne: bool,
    follow_since: Option<f64>,
    last_mode: dualcam_ipc::FlightMode,
    /// With the fusing estimator: its disturbance's time constant, s, and the frame's
    /// acceleration through the same low-pass.
    fused_tau: Option<f64>,
    frame_lp: Vector3<f64>,
    vehicle: QuadParams,
}

impl RoverRun {
    /// A robot of `spec` at the origin of W, heading along x, about to drive `route`.
    /// `fused_tau`: the fusing estimator's disturbance time constant (s), when it flies.
    pub fn new(
        spec: RoverSpec,
        route: Route,
        seed: u64,
        vehicle: QuadParams,
        fused_tau: Option<f64>,
    ) -> Self {
        Self {
            rover: Rover::new(spec, route, Planar::default(), seed),
            spec,
            counts: RoverCounts::default(),
            airborne: false,
            follow_since: None,
            last_mode: dualcam_ipc::FlightMode::Idle,
            fused_tau,
            frame_lp: Vector3::zeros(),
            vehicle,
        }
    }

    /// Where R truly is.
    pub fn truth(&self) -> Motion {
        self.rover.truth()
    }

    /// Where the robot believes R is.
    pub fn odometry(&self) -> Motion {
        self.rover.odometry()
    }

    /// Advances the robot by `dt`.
    pub fn step(&mut self, dt: f64) {
        self.rover.step(dt);
    }

    /// A state given in R (a scenario's start) as the state in W.
    pub fn to_world(&self, s: &State) -> State {
        let m = self.truth();
        let mut w = *s;
        w.position = m.point_to_world(&s.position);
        w.euler.z = dualcam_model::frames::wrap_angle(s.euler.z + m.yaw);
        let v_w = m.velocity_to_world(&s.position, &(s.rotation() * s.body_velocity));
        w.body_velocity = w.rotation().transpose() * v_w;
        w.body_rates = s.body_rates + w.rotation().transpose() * Vector3::new(0.0, 0.0, m.yaw_rate);
        w
    }

    /// The state of W as R sees it: what the cameras on the robot measure.
    pub fn to_rover(&self, s: &State) -> State {
        let m = self.truth();
        let mut r = *s;
        r.position = m.point_to_rover(&s.position);
        r.euler.z = m.yaw_to_rover(s.euler.z);
        let v_r = m.velocity_to_rover(&s.position, &s.world_velocity());
        r.body_velocity = r.rotation().transpose() * v_r;
        r.body_rates = s.body_rates - s.rotation().transpose() * Vector3::new(0.0, 0.0, m.yaw_rate);
        r
    }

    /// The surface under a vehicle at `s` (W): the platform's top when over it and not
    /// below it, else the floor.
    pub fn surface(&self, s: &State) -> Surface {
        let m = self.truth();
        let p = m.point_to_rover(&s.position);
        if self.spec.over_platform(p.x, p.y) && p.z >= self.spec.platform_z - 0.05 {
            let top = Vector3::new(p.x, p.y, self.spec.platform_z);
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

    /// The robot's motion as the controller feeds it forward (from the odometry), for an
    /// estimate in R.
    pub fn feedforward(&self, est: &Estimate) -> Vector3<f64> {
        let odo = self.odometry();
        let (frame, drag) = self.robot_terms(&odo, &attitude(est), est);
        let now = frame + drag;
        match self.fused_tau {
            Some(_) => now - self.frame_lp,
            None => now,
        }
    }

    /// What the robot's motion (the odometry `odo`) adds to the acceleration in R of a
    /// vehicle of estimate `est` and attitude `r_rb` (body into R): the frame's own
    /// acceleration, and the extra drag of flying at the robot's speed.
    fn robot_terms(
        &self,
        odo: &Motion,
        r_rb: &Matrix3<f64>,
        est: &Estimate,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let frame = odo.frame_acceleration(&est.position, &est.velocity);
        // the vehicle's velocity through still air, in R, then in the body's axes
        let v_w = odo.rotation().transpose() * odo.velocity_to_world(&est.position, &est.velocity);
        let drag_of = |v: &Vector3<f64>| {
            r_rb * self.vehicle.drag_force(&(r_rb.transpose() * v)) / self.vehicle.mass
        };
        // the drag the robot's motion adds: at the velocity in W less the one in R alone
        (frame, drag_of(&est.velocity) - drag_of(&v_w))
    }

    /// The IMU's sample as the fusing estimator takes it in R: the specific force with the
    /// acceleration of R's motion added, the gyro with R's turn taken out, both from the
    /// odometry and expressed in the body through the estimate's attitude.
    /// `dt` is the time since the previous sample.
    pub fn imu_in_rover(
        &mut self,
        est: &Estimate,
        gyro: Vector3<f64>,
        accel: Vector3<f64>,
        dt: f64,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let odo = self.odometry();
        let r_rb = attitude(est);
        let (frame, drag) = self.robot_terms(&odo, &r_rb, est);
        if let Some(tau) = self.fused_tau {
            self.frame_lp += (frame + drag - self.frame_lp) * (dt / tau).min(1.0);
        }
        (
            gyro - r_rb.transpose() * Vector3::new(0.0, 0.0, odo.yaw_rate),
            accel + r_rb.transpose() * frame,
        )
    }

    /// Counts what happened at `t`: the vehicle's true state `s` in W before the plant's
    /// step, the flight's mode and set-point (in R), and the land-on's phase and aborts.
    pub fn observe(
        &mut self,
        t: f64,
        s: &State,
        mode: dualcam_ipc::FlightMode,
        setpoint: &Vector3<f64>,
        landing: (Phase, u32),
    ) {
        use dualcam_ipc::FlightMode;
        let rel = self.to_rover(s);
        let surface = self.surface(s);
        let clear = s.position.z - surface.z;
        if clear > 0.1 {
            self.airborne = true;
        }
        let touching = clear <= 1e-6;
        if touching && !surface.platform && self.airborne {
            self.counts.floor_contact = true;
        }
        match mode {
            FlightMode::Follow => {
                let since = *self.follow_since.get_or_insert(t);
                if t - since >= FOLLOW_SETTLE_S {
                    let e = (rel.position - setpoint).norm();
                    self.counts.follow_sq += e * e;
                    self.counts.follow_samples += 1;
                    self.counts.follow_max_m = self.counts.follow_max_m.max(e);
                    self.counts.follow_rms_m =
                        (self.counts.follow_sq / self.counts.follow_samples as f64).sqrt();
                }
            }
            FlightMode::LandOn => {
                self.follow_since = None;
                self.counts.land_started_s.get_or_insert(t);
                self.counts.aborts = landing.1;
                self.counts.gave_up |= landing.0 == Phase::GaveUp;
            }
            _ => self.follow_since = None,
        }
        if self.counts.land_started_s.is_some()
            && self.counts.touchdown.is_none()
            && self.airborne
            && clear < 0.003
        {
            let v = s.world_velocity() - surface.velocity;
            self.counts.touchdown = Some(Touchdown {
                t_s: t,
                offset_m: rel.position.x.hypot(rel.position.y),
                speed_m_s: -v.z,
                on_platform: surface.platform,
            });
        }
        if self.last_mode == FlightMode::LandOn
            && mode == FlightMode::Idle
            && let Some(t) = self.counts.touchdown.as_mut()
        {
            // the motors stopped: where it rests is where it landed
            t.offset_m = rel.position.x.hypot(rel.position.y);
            t.on_platform = surface.platform;
            self.counts.rested = true;
        }
        self.last_mode = mode;
        self.counts.distance_m = self.rover.distance();
        self.counts.odometry_drift_m = (self.truth().origin - self.odometry().origin).norm();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn moving() -> RoverRun {
        let route = Route::parse(
            "[[segment]]\nkind = \"arc\"\nradius = 1.0\nangle-deg = 720\nspeed = 0.5\n",
            "r.toml",
        )
        .unwrap();
        let mut r = RoverRun::new(RoverSpec::default(), route, 1, QuadParams::PAPER, None);
        for _ in 0..3000 {
            r.step(0.001);
        }
        r
    }

    #[test]
    fn a_state_goes_to_the_robots_frame_and_back() {
        let r = moving();
        assert!(r.truth().yaw_rate > 0.3 && r.truth().velocity.norm() > 0.4);
        let s = State::at(0.3, -0.2, 1.1).with_attitude(0.4, 0.05, -0.03);
        let mut s = s;
        s.body_velocity = Vector3::new(0.2, -0.1, 0.05);
        s.body_rates = Vector3::new(0.1, 0.0, -0.2);
        let back = r.to_world(&r.to_rover(&s));
        assert!((back.position - s.position).norm() < 1e-12);
        assert!((back.euler - s.euler).norm() < 1e-12);
        assert!((back.body_velocity - s.body_velocity).norm() < 1e-12);
        assert!((back.body_rates - s.body_rates).norm() < 1e-12);
        // a vehicle held still in R moves in W as the robot does
        let held = r.to_world(&State::at(0.0, 0.0, 0.5));
        let v = held.world_velocity();
        let m = r.truth();
        assert!(
            (v - m.velocity_to_world(&Vector3::new(0.0, 0.0, 0.5), &Vector3::zeros())).norm()
                < 1e-12
        );
    }

    #[test]
    fn over_the_platform_the_ground_is_its_top_and_moves_with_it() {
        let r = moving();
        let spec = RoverSpec::default();
        let on = r.to_world(&State::at(0.1, 0.0, spec.platform_z + 0.3));
        let top = r.surface(&on);
        assert!((top.z - (spec.camera_height + spec.platform_z)).abs() < 1e-12);
        assert!(top.velocity.norm() > 0.3 && top.platform && top.yaw_rate > 0.3);
        let beside = r.to_world(&State::at(1.0, 0.0, 0.2));
        let floor = r.surface(&beside);
        assert!(!floor.platform && floor.z == 0.0 && floor.velocity == Vector3::zeros());
    }
}
