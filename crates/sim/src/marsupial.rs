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

use nalgebra::Vector3;

use dualcam_controller::landing::Phase;
use dualcam_model::estimate::Estimate;
use dualcam_model::rover::RoverSpec;
use dualcam_model::vehicle::QuadParams;
use dualcam_plant::State;
use dualcam_rover::{InRover, Motion, Planar, Relative, Route, Rover, Surface};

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

/// An estimate in R as the robot's relative terms take it.
fn in_rover(est: &Estimate) -> InRover {
    InRover {
        position: est.position,
        velocity: est.velocity,
        attitude: dualcam_model::frames::rotation(est.euler.z, est.euler.y, est.euler.x),
    }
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
    /// The robot's part of the flight in R (the feed-forward, the IMU in R).
    relative: Relative,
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
            relative: Relative::new(vehicle, fused_tau),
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
        dualcam_plant::carried::to_world(&self.truth(), s)
    }

    /// The state of W as R sees it: what the cameras on the robot measure.
    pub fn to_rover(&self, s: &State) -> State {
        dualcam_plant::carried::to_rover(&self.truth(), s)
    }

    /// The surface under a vehicle at `s` (W).
    pub fn surface(&self, s: &State) -> Surface {
        dualcam_rover::surface(&self.spec, &self.truth(), &s.position)
    }

    /// The robot's motion as the controller feeds it forward (from the odometry), for an
    /// estimate in R.
    pub fn feedforward(&self, est: &Estimate) -> Vector3<f64> {
        self.relative.feedforward(&self.odometry(), &in_rover(est))
    }

    /// The IMU's sample as the fusing estimator takes it in R (see [`Relative::imu`]).
    /// `dt` is the time since the previous sample.
    pub fn imu_in_rover(
        &mut self,
        est: &Estimate,
        gyro: Vector3<f64>,
        accel: Vector3<f64>,
        dt: f64,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let odo = self.odometry();
        self.relative.imu(&odo, &in_rover(est), gyro, accel, dt)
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
