//! The `land-on` step's logic: landing on the ground robot's platform while it moves, in the
//! robot's frame R (where the estimator's poses are). No I/O; its clock is the control
//! steps' `dt`.
//!
//! Phases and their switching conditions:
//! - **align**: hold `approach-height` above the platform's centre; when the horizontal
//!   error has stayed under half of `abort-error` for [`ALIGN_HOLD_S`], descend;
//! - **descend**: the height set-point falls at `land-rate`, and at `touchdown-speed` over
//!   the last [`FINAL_HEIGHT`]; it pauses while the horizontal error is over half of
//!   `abort-error` (the platform moved under the vehicle: let it catch up rather than touch
//!   down off centre), and an error over `abort-error`, both above [`COMMIT_HEIGHT`], aborts:
//!   climb;
//! - **climb**: back up to `approach-height` at `climb-rate`, then align again; the abort
//!   after `retries` retries gives up: it climbs back to `approach-height` and holds there
//!   (the mission goes on to its next step, if it has one);
//! - **down**: within [`TOUCH_HEIGHT`] of the platform's top (above or below it) and still
//!   (slower than [`SETTLED_SPEED`]) for [`SETTLE_S`]: resting on it, the motors stop.
//!   (Stopping them as soon as the height reads small would drop the vehicle the height
//!   estimate's error; a vehicle with no platform under it sinks past the top towards its
//!   set-point, 0.1 m under it, and is never down.)

/// Height above the platform under which an abort is no longer possible (the skids touch), m.
pub const COMMIT_HEIGHT: f64 = 0.06;
/// Height above the platform over which the descent slows to the touchdown speed, m.
pub const FINAL_HEIGHT: f64 = 0.25;
/// Height above the platform under which the vehicle is down, m.
pub const TOUCH_HEIGHT: f64 = 0.05;
/// How long the alignment must hold before the descent, s.
pub const ALIGN_HOLD_S: f64 = 0.5;
/// Vertical speed under which a vehicle at the platform rests on it, m/s.
pub const SETTLED_SPEED: f64 = 0.05;
/// How long it must rest before the motors stop, s.
pub const SETTLE_S: f64 = 0.3;

/// Moves `cur` towards `target` by at most `rate·dt`; true when it has arrived (every
/// set-point ramp of the mission executor).
pub fn ramp(cur: &mut f64, target: f64, rate: f64, dt: f64) -> bool {
    let d = target - *cur;
    let max = rate * dt;
    if d.abs() <= max {
        *cur = target;
        true
    } else {
        *cur += max.copysign(d);
        false
    }
}

/// The numbers of a landing (from the mission's `[settings]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LandingConfig {
    /// The platform's top in R, m.
    pub surface_z: f64,
    /// Height above the platform to align at, m.
    pub approach_height: f64,
    /// Horizontal error that aborts a descent, m.
    pub abort_error: f64,
    /// Descent rate over the last `FINAL_HEIGHT`, m/s.
    pub touchdown_speed: f64,
    /// Descent rate above it, m/s.
    pub descent_rate: f64,
    /// Climb rate of an abort, m/s.
    pub climb_rate: f64,
    /// Aborts before the step gives up.
    pub retries: u32,
}

/// Where a landing is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Align,
    Descend,
    Climb,
    Down,
    GaveUp,
}

impl Phase {
    /// As a number (a controller state's slot).
    pub fn code(self) -> f64 {
        match self {
            Phase::Align => 0.0,
            Phase::Descend => 1.0,
            Phase::Climb => 2.0,
            Phase::Down => 3.0,
            Phase::GaveUp => 4.0,
        }
    }

    /// From a number ([`Phase::code`]); None for any other.
    pub fn from_code(c: f64) -> Option<Self> {
        [
            Phase::Align,
            Phase::Descend,
            Phase::Climb,
            Phase::Down,
            Phase::GaveUp,
        ]
        .into_iter()
        .find(|p| p.code() == c)
    }
}

/// A landing in progress.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Landing {
    pub phase: Phase,
    /// Time the alignment has held (aligning), or the vehicle has rested (descending), s.
    pub held: f64,
    /// Aborts so far.
    pub aborts: u32,
}

impl Default for Landing {
    fn default() -> Self {
        Self {
            phase: Phase::Align,
            held: 0.0,
            aborts: 0,
        }
    }
}

/// What the vehicle is doing, in R.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observed {
    /// Horizontal distance from the landing point, m.
    pub horizontal_error: f64,
    /// Height above the platform, m.
    pub height: f64,
    /// Vertical speed, m/s.
    pub vertical_speed: f64,
}

impl Landing {
    /// One step of `dt` s: moves the height set-point `z_sp` (in R) and returns the phase.
    pub fn step(&mut self, cfg: &LandingConfig, obs: &Observed, dt: f64, z_sp: &mut f64) -> Phase {
        let approach = cfg.surface_z + cfg.approach_height;
        let toward = |cur: &mut f64, target: f64, rate: f64| ramp(cur, target, rate, dt);
        match self.phase {
            Phase::Align => {
                let there = toward(z_sp, approach, cfg.climb_rate.max(cfg.descent_rate));
                if there && obs.horizontal_error < cfg.abort_error / 2.0 {
                    self.held += dt;
                } else {
                    self.held = 0.0;
                }
                if self.held >= ALIGN_HOLD_S {
                    self.phase = Phase::Descend;
                    self.held = 0.0;
                }
            }
            Phase::Descend => {
                if obs.horizontal_error > cfg.abort_error && obs.height > COMMIT_HEIGHT {
                    self.aborts += 1;
                    self.phase = Phase::Climb;
                } else {
                    if obs.height.abs() < TOUCH_HEIGHT && obs.vertical_speed.abs() < SETTLED_SPEED {
                        self.held += dt;
                    } else {
                        self.held = 0.0;
                    }
                    if self.held >= SETTLE_S {
                        self.phase = Phase::Down;
                    }
                    // aim under the surface so that the vehicle settles on it; slow at the end;
                    // pause while off centre
                    let rate = if *z_sp - cfg.surface_z > FINAL_HEIGHT {
                        cfg.descent_rate
                    } else {
                        cfg.touchdown_speed
                    };
                    let paused =
                        obs.horizontal_error > cfg.abort_error / 2.0 && obs.height > COMMIT_HEIGHT;
                    if !paused {
                        toward(z_sp, cfg.surface_z - 0.1, rate);
                    }
                }
            }
            Phase::Climb => {
                if toward(z_sp, approach, cfg.climb_rate) {
                    self.held = 0.0;
                    self.phase = if self.aborts > cfg.retries {
                        Phase::GaveUp
                    } else {
                        Phase::Align
                    };
                }
            }
            Phase::GaveUp => {
                toward(z_sp, approach, cfg.climb_rate);
            }
            Phase::Down => {}
        }
        self.phase
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CFG: LandingConfig = LandingConfig {
        surface_z: 0.0,
        approach_height: 0.5,
        abort_error: 0.08,
        touchdown_speed: 0.15,
        descent_rate: 0.3,
        climb_rate: 0.5,
        retries: 2,
    };

    /// Flies an ideal vehicle that is where its set-point is (but rests on the platform
    /// when the set-point is under its top), with the horizontal error `error(t)`; returns
    /// the phases seen with their first instants, and the final state.
    fn fly(error: impl Fn(f64) -> f64, until: f64) -> (Vec<(Phase, f64)>, Landing, f64) {
        let mut l = Landing::default();
        let mut z: f64 = 0.8;
        let mut seen = vec![(Phase::Align, 0.0)];
        let dt = 0.01;
        let mut t = 0.0;
        let mut prev_z = z;
        while t < until {
            let at = z.max(CFG.surface_z);
            let obs = Observed {
                horizontal_error: error(t),
                height: at - CFG.surface_z,
                vertical_speed: (at - prev_z) / dt,
            };
            prev_z = at;
            let p = l.step(&CFG, &obs, dt, &mut z);
            if seen.last().map(|s| s.0) != Some(p) {
                seen.push((p, t));
            }
            if matches!(p, Phase::Down | Phase::GaveUp) {
                break;
            }
            t += dt;
        }
        (seen, l, t)
    }

    #[test]
    fn an_aligned_vehicle_descends_slows_and_touches_down() {
        let (seen, l, t) = fly(|_| 0.01, 60.0);
        let phases: Vec<Phase> = seen.iter().map(|s| s.0).collect();
        assert_eq!(phases, [Phase::Align, Phase::Descend, Phase::Down]);
        assert_eq!(l.aborts, 0);
        // from 0.8 m: down to 0.5 m at 0.5 m/s, aligned 0.5 s, 0.25 m at 0.3 and the last
        // 0.25 m at 0.15 m/s, and rests on the platform
        let expect = 0.3 / 0.5 + ALIGN_HOLD_S + 0.25 / 0.3 + 0.25 / 0.15 + SETTLE_S;
        assert!((t - expect).abs() < 0.2, "{t} vs {expect}");
    }

    #[test]
    fn a_gust_mid_descent_aborts_climbs_and_lands_on_the_retry() {
        // pushed off the platform for a second at t = 2 s
        let (seen, l, _) = fly(|t| if (2.0..3.0).contains(&t) { 0.2 } else { 0.0 }, 60.0);
        let phases: Vec<Phase> = seen.iter().map(|s| s.0).collect();
        assert_eq!(
            phases,
            [
                Phase::Align,
                Phase::Descend,
                Phase::Climb,
                Phase::Align,
                Phase::Descend,
                Phase::Down
            ]
        );
        assert_eq!(l.aborts, 1);
        assert!((seen[2].1 - 2.0).abs() < 0.02, "aborted at {}", seen[2].1);
    }

    #[test]
    fn an_error_under_the_abort_pauses_the_descent_until_the_platform_is_back() {
        let mut l = Landing {
            phase: Phase::Descend,
            ..Landing::default()
        };
        let mut z = 0.4;
        let off = Observed {
            horizontal_error: 0.05,
            height: 0.4,
            vertical_speed: 0.0,
        };
        for _ in 0..100 {
            assert_eq!(l.step(&CFG, &off, 0.01, &mut z), Phase::Descend);
        }
        assert_eq!(z, 0.4, "held while off centre");
        let back = Observed {
            horizontal_error: 0.01,
            ..off
        };
        l.step(&CFG, &back, 0.01, &mut z);
        assert!(z < 0.4 && l.aborts == 0);
    }

    #[test]
    fn a_platform_never_held_gives_up_after_its_retries_and_below_the_commit_height_nothing_aborts()
    {
        // aligned only for short moments: every descent is aborted
        let (seen, l, _) = fly(|t| if t % 3.0 < 1.2 { 0.0 } else { 0.2 }, 600.0);
        assert_eq!(seen.last().unwrap().0, Phase::GaveUp);
        assert_eq!(l.aborts, CFG.retries + 1);
        // touching: an error no longer aborts, and the motors stop only once it rests
        let mut l = Landing {
            phase: Phase::Descend,
            ..Landing::default()
        };
        let mut z = 0.0;
        let moving = Observed {
            horizontal_error: 0.5,
            height: 0.04,
            vertical_speed: -0.1,
        };
        for _ in 0..100 {
            assert_eq!(l.step(&CFG, &moving, 0.01, &mut z), Phase::Descend);
        }
        let resting = Observed {
            vertical_speed: 0.01,
            ..moving
        };
        let steps = (0..100)
            .position(|_| l.step(&CFG, &resting, 0.01, &mut z) == Phase::Down)
            .unwrap();
        assert!((steps as f64 * 0.01 - SETTLE_S).abs() < 0.015, "{steps}");
        // no platform under it: it sinks to its set-point under the top and rests there in
        // the air; that is not down
        let mut l = Landing {
            phase: Phase::Descend,
            ..Landing::default()
        };
        let sunk = Observed {
            horizontal_error: 0.0,
            height: -0.1,
            vertical_speed: 0.0,
        };
        for _ in 0..1000 {
            assert_eq!(l.step(&CFG, &sunk, 0.01, &mut z), Phase::Descend);
        }
    }

    #[test]
    fn a_phase_goes_through_its_code() {
        for p in [
            Phase::Align,
            Phase::Descend,
            Phase::Climb,
            Phase::Down,
            Phase::GaveUp,
        ] {
            assert_eq!(Phase::from_code(p.code()), Some(p));
        }
        assert_eq!(Phase::from_code(7.0), None);
    }
}
