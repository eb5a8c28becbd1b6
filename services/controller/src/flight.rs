//! The mode-based flight controller of §3.1: a mission executor that moves the setpoint
//! mode by mode, with explicit switching conditions, in front of one of the controllers.
//!
//! Switching conditions:
//! - `take-off`, `climb-descend`, `left-right`, `forward-reverse`: the setpoint ramps to the
//!   target at the mission's rate; the step is done when the ramp has arrived and the error on
//!   the axis is below `position-tolerance` with the speed below `speed-tolerance`.
//! - `hover`: done after `duration` seconds.
//! - `land`: the z setpoint descends at `land-rate`; done (motors stopped, mode Idle) when the
//!   vehicle is within 5 cm of the ground and slower than 0.2 m/s.
//! - `take-off-from`: as `take-off`, off the robot's platform (set-points are in R).
//! - `follow`: the set-point ramps to (x, y, z) of R; done after `duration` seconds.
//! - `land-on`: see `crate::landing`; done when down (motors stopped) or given up (the
//!   mission goes on with its next step, or past its timeout).
//! - any move: past its `timeout`, the mission skips to its landing (a hover ends by its
//!   duration, however long).
//!
//! Everything the executor and its controller know is exported as a `ControllerState`; a
//! fresh executor restored from it continues with the same commands.

use dualcam_ipc::{CONTROLLER_STATE_SLOTS, ControllerKind, ControllerState, FlightMode};
use dualcam_model::QuadParams;
use nalgebra::Vector3;

use crate::landing::{Landing, LandingConfig, Observed, Phase, ramp};
use crate::mission::{Mission, StepKind};
use crate::{Controller, Estimate, RestoreError, Setpoint};

/// Height above the landing surface under which a landing is complete, m.
const GROUND_Z: f64 = 0.05;

/// The state slots the executor keeps before the controller's own: started, and the
/// landing's phase, held time and aborts.
const OWN_SLOTS: usize = 4;

/// One step's output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlightOutput {
    /// u1..u4, inside eq. (32).
    pub u: [f64; 4],
    /// Rotor forces for `u`, saturated to [0, Fmax].
    pub forces: [f64; 4],
    /// The mode that produced them.
    pub mode: FlightMode,
    /// The same as a flight controller's set-point.
    pub attitude: dualcam_ipc::AttitudeSetpoint,
}

/// Mission executor plus controller.
pub struct Flight {
    p: QuadParams,
    mission: Mission,
    controller: Box<dyn Controller + Send>,
    step: usize,
    elapsed: f64,
    setpoint: Setpoint,
    mode: FlightMode,
    last_u: [f64; 4],
    started: bool,
    landing: Landing,
}

impl Flight {
    /// A flight of `mission` flown by `controller`.
    pub fn new(p: QuadParams, mission: Mission, controller: Box<dyn Controller + Send>) -> Self {
        Self {
            p,
            mission,
            controller,
            step: 0,
            elapsed: 0.0,
            setpoint: Setpoint::default(),
            mode: FlightMode::Idle,
            last_u: [0.0; 4],
            started: false,
            landing: Landing::default(),
        }
    }

    /// The `land-on` step's progress (its phase and aborts; `Align` and 0 before one).
    pub fn landing(&self) -> &Landing {
        &self.landing
    }

    /// The current flight mode.
    pub fn mode(&self) -> FlightMode {
        self.mode
    }
    /// The current (ramped) setpoint.
    pub fn setpoint(&self) -> &Setpoint {
        &self.setpoint
    }
    /// Index of the step being flown (= number of steps when done).
    pub fn step_index(&self) -> usize {
        self.step
    }
    /// True when the mission has ended (landed, motors off).
    pub fn done(&self) -> bool {
        self.step >= self.mission.steps.len()
    }
    /// Which controller flies.
    pub fn controller_kind(&self) -> ControllerKind {
        self.controller.kind()
    }

    fn mode_of(kind: &StepKind) -> FlightMode {
        match kind {
            StepKind::TakeOff { .. } => FlightMode::TakeOff,
            StepKind::Hover { .. } => FlightMode::Hover,
            StepKind::ClimbDescend { .. } => FlightMode::ClimbDescend,
            StepKind::LeftRight { .. } => FlightMode::LeftRight,
            StepKind::ForwardReverse { .. } => FlightMode::ForwardReverse,
            StepKind::Land => FlightMode::Land,
            StepKind::TakeOffFrom { .. } => FlightMode::TakeOff,
            StepKind::Follow { .. } => FlightMode::Follow,
            StepKind::LandOn { .. } => FlightMode::LandOn,
        }
    }

    fn next_step(&mut self) {
        self.step += 1;
        self.elapsed = 0.0;
        self.landing = Landing::default();
    }

    /// One control step on estimate `est` taken `dt` after the previous one.
    pub fn step(&mut self, est: &Estimate, dt: f64) -> FlightOutput {
        if !self.started {
            // the mission starts from where the vehicle is
            self.setpoint =
                Setpoint::hold(est.position.x, est.position.y, est.position.z, est.euler.z);
            self.started = true;
        }
        let s = self.mission.settings;
        let dt = if dt.is_finite() && dt > 0.0 { dt } else { 0.0 };
        if let Some(step) = self.mission.steps.get(self.step).copied() {
            self.mode = Self::mode_of(&step.kind);
            self.elapsed += dt;
            if let Some(yaw) = step.yaw {
                let rate = s.yaw_rate_deg.to_radians();
                ramp(&mut self.setpoint.yaw, yaw, rate, dt);
            }
            let settled = |axis: usize, target: f64| {
                (est.position[axis] - target).abs() < s.position_tolerance
                    && est.velocity[axis].abs() < s.speed_tolerance
            };
            let done = match step.kind {
                StepKind::TakeOff { z }
                | StepKind::ClimbDescend { z }
                | StepKind::TakeOffFrom { z } => {
                    ramp(&mut self.setpoint.position.z, z, s.climb_rate, dt) && settled(2, z)
                }
                StepKind::LeftRight { y } => {
                    ramp(&mut self.setpoint.position.y, y, s.move_rate, dt) && settled(1, y)
                }
                StepKind::ForwardReverse { x } => {
                    ramp(&mut self.setpoint.position.x, x, s.move_rate, dt) && settled(0, x)
                }
                StepKind::Hover { duration } => self.elapsed >= duration,
                StepKind::Follow { x, y, z, duration } => {
                    let sp = &mut self.setpoint.position;
                    ramp(&mut sp.x, x, s.move_rate, dt);
                    ramp(&mut sp.y, y, s.move_rate, dt);
                    ramp(&mut sp.z, z, s.climb_rate, dt);
                    self.elapsed >= duration
                }
                StepKind::LandOn { x, y } => {
                    let sp = &mut self.setpoint.position;
                    ramp(&mut sp.x, x, s.move_rate, dt);
                    ramp(&mut sp.y, y, s.move_rate, dt);
                    let cfg = LandingConfig {
                        surface_z: s.ground_z,
                        approach_height: s.approach_height,
                        abort_error: s.abort_error,
                        touchdown_speed: s.touchdown_speed,
                        descent_rate: s.land_rate,
                        climb_rate: s.climb_rate,
                        retries: s.retries,
                    };
                    let obs = Observed {
                        horizontal_error: (est.position.x - x).hypot(est.position.y - y),
                        height: est.position.z - s.ground_z,
                        vertical_speed: est.velocity.z,
                    };
                    let phase = self.landing.step(&cfg, &obs, dt, &mut sp.z);
                    // a landing given up as the last step holds where it is: the motors must
                    // not stop in the air
                    let last = self.step + 1 == self.mission.steps.len();
                    phase == Phase::Down || (phase == Phase::GaveUp && !last)
                }
                StepKind::Land => {
                    // aim a little below the landing surface so the vehicle settles onto it
                    ramp(
                        &mut self.setpoint.position.z,
                        s.ground_z - 0.2,
                        s.land_rate,
                        dt,
                    );
                    est.position.z < s.ground_z + GROUND_Z && est.velocity.z.abs() < 0.2
                }
            };
            if done {
                self.next_step();
            } else if self.elapsed > step.timeout && matches!(step.kind, StepKind::LandOn { .. }) {
                // a landing on the robot that never aligns gives up: the mission goes on (or,
                // at its end, holds at the approach height)
                self.landing.phase = Phase::GaveUp;
                if self.step + 1 < self.mission.steps.len() {
                    self.next_step();
                }
            } else if self.elapsed > step.timeout
                && !matches!(
                    step.kind,
                    StepKind::Land | StepKind::Hover { .. } | StepKind::Follow { .. }
                )
            {
                // a move that does not converge: go straight to the landing (a hover ends by
                // its duration, a landing on the ground: neither is a move that can stall)
                let land =
                    self.mission.steps.iter().rposition(|st| {
                        matches!(st.kind, StepKind::Land | StepKind::LandOn { .. })
                    });
                match land {
                    Some(i) if i > self.step => {
                        self.step = i;
                        self.elapsed = 0.0;
                    }
                    _ => self.next_step(),
                }
            }
        }
        if self.done() {
            self.mode = FlightMode::Idle;
            self.last_u = [0.0; 4];
            return FlightOutput {
                u: [0.0; 4],
                forces: [0.0; 4],
                mode: FlightMode::Idle,
                attitude: Default::default(),
            };
        }
        let u = self.controller.step(est, &self.setpoint, dt);
        self.last_u = u;
        let forces = dualcam_model::vehicle::saturate_forces(
            &self.p,
            dualcam_model::vehicle::forces_from_inputs(&self.p, u),
        );
        FlightOutput {
            u,
            forces,
            mode: self.mode,
            attitude: crate::attitude_setpoint(
                &u,
                self.controller.tilt_target(),
                est,
                &self.setpoint,
            ),
        }
    }

    /// Everything a successor needs, as a `ControllerState`.
    pub fn export(&self, generation: u32, last_seq: u64) -> ControllerState {
        let mut slots = [0.0; CONTROLLER_STATE_SLOTS];
        // slot 0: started flag; 1..4: the landing; then the controller's own
        slots[0] = if self.started { 1.0 } else { 0.0 };
        slots[1] = self.landing.phase.code();
        slots[2] = self.landing.held;
        slots[3] = self.landing.aborts as f64;
        let n = self.controller.export(&mut slots[OWN_SLOTS..]);
        ControllerState {
            generation,
            kind: self.controller.kind() as u8,
            mode: self.mode as u8,
            last_seq,
            mission_step: self.step as u32,
            step_elapsed_s: self.elapsed,
            setpoint: [
                self.setpoint.position.x,
                self.setpoint.position.y,
                self.setpoint.position.z,
                self.setpoint.yaw,
            ],
            last_u: self.last_u,
            slot_count: (n + OWN_SLOTS) as u32,
            slots,
        }
    }

    /// Takes over from `state` (exported by this or another kind of controller). The
    /// controller's own slots are used when the kinds match; otherwise it is seeded with the
    /// last command. Refuses states with non-finite numbers or an out-of-range step.
    pub fn restore(&mut self, state: &ControllerState) -> Result<(), RestoreError> {
        let finite = state
            .setpoint
            .iter()
            .chain(&state.last_u)
            .all(|v| v.is_finite())
            && state.step_elapsed_s.is_finite();
        if !finite {
            return Err(RestoreError::StateNotFinite);
        }
        if state.mission_step as usize > self.mission.steps.len() {
            return Err(RestoreError::StepOutOfRange {
                step: state.mission_step,
                steps: self.mission.steps.len(),
            });
        }
        let count = (state.slot_count as usize).clamp(OWN_SLOTS, CONTROLLER_STATE_SLOTS);
        let [_, code, held, aborts] = [0, 1, 2, 3].map(|i| state.slots[i]);
        let bad = RestoreError::BadLanding(code, held, aborts);
        let phase = Phase::from_code(code).ok_or(bad.clone())?;
        if !(held.is_finite() && held >= 0.0 && (0.0..=1000.0).contains(&aborts)) {
            return Err(bad);
        }
        // a landing is only under way at a land-on step, and never down (the step after it
        // would have begun)
        let at_land_on = matches!(
            self.mission
                .steps
                .get(state.mission_step as usize)
                .map(|s| s.kind),
            Some(StepKind::LandOn { .. })
        );
        if phase == Phase::Down || (phase != Phase::Align && !at_land_on) {
            return Err(bad);
        }
        let landing = Landing {
            phase,
            held,
            aborts: aborts as u32,
        };
        let own = &state.slots[OWN_SLOTS..count];
        if ControllerKind::from_u8(state.kind) == Some(self.controller.kind()) {
            self.controller.restore(own)?;
        } else {
            self.controller.seed(&state.last_u);
        }
        self.started = state.slots[0] != 0.0;
        self.landing = landing;
        self.step = state.mission_step as usize;
        self.elapsed = state.step_elapsed_s;
        self.setpoint = Setpoint {
            position: Vector3::new(state.setpoint[0], state.setpoint[1], state.setpoint[2]),
            yaw: state.setpoint[3],
            ..Setpoint::default()
        };
        self.mode = FlightMode::from_u8(state.mode).unwrap_or(FlightMode::Hover);
        self.last_u = state.last_u;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flight(kind: ControllerKind) -> Flight {
        let mission = Mission::parse(
            "[[step]]\nmode = \"take-off\"\nz = 1.0\n[[step]]\nmode = \"hover\"\nduration = 5.0\n",
            "hover.toml",
        )
        .unwrap();
        let p = QuadParams::default();
        Flight::new(p, mission, crate::make(kind, p))
    }

    #[test]
    fn a_state_is_refused_by_cause_and_a_good_one_is_taken_over() {
        let from = flight(ControllerKind::Pd);
        let good = from.export(1, 7);
        let mut to = flight(ControllerKind::Backstepping);
        let mut bad = good;
        bad.setpoint[2] = f64::NAN;
        assert_eq!(to.restore(&bad), Err(RestoreError::StateNotFinite));
        let mut bad = good;
        bad.mission_step = 3;
        assert_eq!(
            to.restore(&bad),
            Err(RestoreError::StepOutOfRange { step: 3, steps: 2 })
        );
        // the same kind reads its own slots, which must be finite too
        let mut same = flight(ControllerKind::Pd);
        let mut bad = good;
        bad.slot_count = OWN_SLOTS as u32 + 2;
        bad.slots[OWN_SLOTS + 1] = f64::INFINITY;
        assert!(matches!(
            same.restore(&bad),
            Err(RestoreError::NotFinite(_))
        ));
        let mut bad = good;
        bad.slots[1] = 9.0;
        assert_eq!(
            to.restore(&bad),
            Err(RestoreError::BadLanding(9.0, 0.0, 0.0))
        );
        // a landing's phase outside a land-on step is no state a controller exported
        let mut bad = good;
        bad.slots[1] = Phase::Descend.code();
        assert!(matches!(
            to.restore(&bad),
            Err(RestoreError::BadLanding(..))
        ));
        assert_eq!(to.restore(&good), Ok(()));
        assert_eq!(same.restore(&good), Ok(()));
    }

    #[test]
    fn a_landing_given_up_at_the_missions_end_holds_in_the_air() {
        let mission = Mission::parse(
            "[[step]]\nmode = \"take-off-from\"\nz = 0.6\n[[step]]\nmode = \"land-on\"\ntimeout = 5.0\n",
            "m.toml",
        )
        .unwrap();
        let p = QuadParams::default();
        let mut f = Flight::new(p, mission, crate::make(ControllerKind::Backstepping, p));
        // the vehicle stays 0.5 m off its set-point: the landing never aligns
        let mut est = Estimate::at_rest(0.0, 0.0, 0.0);
        let mut out = None;
        for _ in 0..3000 {
            out = Some(f.step(&est, 0.01));
            est.position = f.setpoint().position + Vector3::new(0.5, 0.0, 0.0);
        }
        assert_eq!(f.landing().phase, Phase::GaveUp);
        assert!(!f.done());
        assert_eq!(f.mode(), FlightMode::LandOn);
        assert!(out.unwrap().u[0] > 1.0, "the motors still carry it");
        assert!(
            (f.setpoint().position.z - 0.5).abs() < 1e-9,
            "at the approach height"
        );
    }

    #[test]
    fn a_landing_on_the_robot_is_handed_over_in_its_phase() {
        let mission = Mission::parse(
            "[[step]]\nmode = \"take-off-from\"\nz = 0.6\n[[step]]\nmode = \"land-on\"\n",
            "m.toml",
        )
        .unwrap();
        let p = QuadParams::default();
        let mut a = Flight::new(
            p,
            mission.clone(),
            crate::make(ControllerKind::Backstepping, p),
        );
        // an ideal vehicle at its set-point: through the take-off into the landing's descent
        let mut est = Estimate::at_rest(0.0, 0.0, 0.0);
        let mut t = 0.0;
        while a.landing().phase != Phase::Descend && t < 30.0 {
            a.step(&est, 0.01);
            est.position = a.setpoint().position;
            t += 0.01;
        }
        assert_eq!(a.mode(), FlightMode::LandOn);
        assert_eq!(a.landing().phase, Phase::Descend);
        let mut b = Flight::new(p, mission, crate::make(ControllerKind::Pd, p));
        b.restore(&a.export(2, 0)).unwrap();
        assert_eq!(b.landing(), a.landing());
        // both touch down, at the same step
        let (mut ta, mut tb) = (0, 0);
        let (mut ea, mut eb) = (est, est);
        for i in 0..2000 {
            if !a.done() {
                a.step(&ea, 0.01);
                ea.position = a.setpoint().position;
                ta = i;
            }
            if !b.done() {
                b.step(&eb, 0.01);
                eb.position = b.setpoint().position;
                tb = i;
            }
        }
        assert!(a.done() && b.done());
        assert_eq!(ta, tb);
    }
}
