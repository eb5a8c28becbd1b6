//! The arbiter: which commands reach the vehicle.
//!
//! - Only the **active generation**'s commands are forwarded; every other generation's are
//!   counted as shadow and never emitted. A switch is requested for a named frame seq
//!   ([`Arbiter::switch_at`]): from that seq on, the new generation's commands are forwarded
//!   and the old one's become shadow, so exactly one command per pose is emitted across the
//!   switch.
//! - Commands with NaN or infinite numbers are dropped and counted; the previous safe
//!   command stands.
//! - Every forwarded command is clamped to eq. (32) and rate limited.
//! - **Watchdog**: no valid command for `watchdog_s` → failsafe: hold hover thrust level for
//!   `hold_s`, then descend open-loop (a thrust deficit whose drag-limited sink rate is
//!   `descend_rate`, eq. 9), then cut the motors after `max_descend_s` or when the last known
//!   altitude is below `ground_z`; the cut **disarms** (the arming channel goes low; arming
//!   again takes a request). Valid commands end the failsafe before the cut; the rate limit
//!   carries the vehicle from the failsafe command to the new one without a jump.
//! - Disarmed, nothing but the disarmed channel values is emitted (the caller asks
//!   [`Arbiter::armed`]).

use dualcam_ipc::ControlCommand;
use dualcam_model::InputLimits;
use dualcam_model::QuadParams;

/// Arbiter settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArbiterConfig {
    /// Longest gap between valid commands before the failsafe, s (default 3 frames at 30 Hz).
    pub watchdog_s: f64,
    /// Failsafe: time to hold hover thrust, s.
    pub hold_s: f64,
    /// Failsafe: sink rate while descending, m/s.
    pub descend_rate: f64,
    /// Failsafe: longest descent before the cut, s.
    pub max_descend_s: f64,
    /// Altitude under which the descent is cut, m.
    pub ground_z: f64,
    /// Largest change per second of u1..u4.
    pub rate_limit: [f64; 4],
    /// Oldest capture a command may come from, s: a command computed from older data (a
    /// stalled camera's backlog) is refused and counted, never acted on as current.
    pub max_capture_age_s: f64,
}

impl Default for ArbiterConfig {
    fn default() -> Self {
        Self {
            watchdog_s: 3.0 / 30.0,
            hold_s: 1.0,
            descend_rate: 0.3,
            max_descend_s: 10.0,
            ground_z: 0.05,
            rate_limit: [80.0, 600.0, 600.0, 200.0],
            max_capture_age_s: 0.15,
        }
    }
}

/// What the arbiter is doing (the wire enum, so the status message carries it unchanged).
pub use dualcam_ipc::TransmitterPhase as Phase;

/// Counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    pub forwarded: u64,
    pub shadow: u64,
    pub dropped_invalid: u64,
    pub failsafe_entries: u64,
    pub stale_seq: u64,
    /// Commands refused because their capture was older than `max_capture_age_s`.
    pub stale_capture: u64,
}

/// How far ahead of the transmitter's clock a command's capture stamp may be, s (none should
/// be at all: stamps and clock are the same CLOCK_MONOTONIC; this only absorbs rounding).
pub const MAX_CAPTURE_AHEAD_S: f64 = 0.05;

/// The arbiter state machine. Time is CLOCK_MONOTONIC seconds given by the caller.
#[derive(Debug, Clone)]
pub struct Arbiter {
    p: QuadParams,
    cfg: ArbiterConfig,
    limits: InputLimits,
    active: u32,
    pending: Option<(u32, u64)>,
    last_seq: Option<u64>,
    last_capture_ns: Option<u64>,
    last_valid_t: Option<f64>,
    failsafe_since: Option<f64>,
    phase: Phase,
    out: [f64; 4],
    out_t: Option<f64>,
    altitude: Option<f64>,
    armed: bool,
    /// The newest valid command of a generation other than the active one (a shadow's, a
    /// warm standby's): a switch to that generation from its frame on forwards it at once,
    /// so a failover loses no frame whose command the standby has already sent.
    held: Option<ControlCommand>,
    /// Counters.
    pub counters: Counters,
}

/// Why [`Arbiter::switch_at`] refused a switch (nothing changed).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SwitchRefused {
    #[error("generation {generation} is already active")]
    AlreadyActive { generation: u32 },
    #[error(
        "switch to generation {generation} at seq {from_seq}: frame {last} was already forwarded; name a later seq"
    )]
    InThePast {
        generation: u32,
        from_seq: u64,
        last: u64,
    },
}

impl Arbiter {
    /// An arbiter forwarding generation `active`, disarmed.
    pub fn new(p: QuadParams, cfg: ArbiterConfig, active: u32) -> Self {
        Self {
            p,
            cfg,
            limits: InputLimits::eq32(&p),
            active,
            pending: None,
            last_seq: None,
            last_capture_ns: None,
            last_valid_t: None,
            failsafe_since: None,
            phase: Phase::Waiting,
            out: [0.0; 4],
            out_t: None,
            altitude: None,
            armed: false,
            held: None,
            counters: Counters::default(),
        }
    }

    /// Arms or disarms. Arming restarts the watchdog: it engages only after the first valid
    /// command since arming stops coming, so arming on the ground with no controller running
    /// never spins the motors up to the failsafe's hover thrust.
    pub fn set_armed(&mut self, armed: bool) {
        if armed && !self.armed {
            self.last_valid_t = None;
            self.failsafe_since = None;
            self.phase = Phase::Waiting;
            self.out = [0.0; 4];
            self.out_t = None;
        }
        self.armed = armed;
    }
    /// A transmitter restarted in flight: the watchdog is engaged at once (the last valid
    /// command counts as a watchdog period ago), so the vehicle is held at hover thrust until
    /// the active generation's commands come, and then forwarded as usual.
    pub fn resume_in_flight(&mut self, t: f64) {
        self.last_valid_t = Some(t - self.cfg.watchdog_s - 1e-3);
        self.failsafe_since = None;
    }
    /// True when armed.
    pub fn armed(&self) -> bool {
        self.armed
    }
    /// The active generation.
    pub fn active(&self) -> u32 {
        self.active
    }
    /// The phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }
    /// The last emitted u.
    pub fn output(&self) -> [f64; 4] {
        self.out
    }
    /// The input limits in force.
    pub fn limits(&self) -> &InputLimits {
        &self.limits
    }

    /// The latest known altitude (from the pose stream), for the failsafe's cut.
    pub fn set_altitude(&mut self, z: f64) {
        if z.is_finite() {
            self.altitude = Some(z);
        }
    }

    /// The pending switch: (generation, first seq).
    pub fn pending(&self) -> Option<(u32, u64)> {
        self.pending
    }
    /// Seq of the last forwarded command.
    pub fn last_seq(&self) -> Option<u64> {
        self.last_seq
    }

    /// Makes `generation` active from frame `from_seq` on. Refused (and nothing changes) when
    /// `generation` is already active or `from_seq` is not after the last forwarded frame:
    /// a switch in the past could not be exact, so the requester must name a later frame.
    /// Naming the active generation while a switch is pending cancels that switch (an
    /// aborted swap), whatever `from_seq` says.
    pub fn switch_at(&mut self, generation: u32, from_seq: u64) -> Result<(), SwitchRefused> {
        if generation == self.active {
            // naming the active generation cancels a pending switch (an aborted swap)
            if self.pending.take().is_some() {
                return Ok(());
            }
            return Err(SwitchRefused::AlreadyActive { generation });
        }
        if let Some(last) = self.last_seq
            && from_seq <= last
        {
            return Err(SwitchRefused::InThePast {
                generation,
                from_seq,
                last,
            });
        }
        self.pending = Some((generation, from_seq));
        Ok(())
    }

    /// After a switch to `generation` was scheduled: its newest command already received,
    /// when it is of the switch's frame or later, for the caller to pass to
    /// [`Self::on_command`] now (every other rule still applies there).
    pub fn take_held(&mut self) -> Option<ControlCommand> {
        let (g, from) = self.pending?;
        self.held
            .take_if(|c| c.generation == g && c.trace.seq >= from)
    }

    fn is_active_for(&mut self, generation: u32, seq: u64) -> bool {
        if let Some((g, from)) = self.pending
            && seq >= from
        {
            if generation == g {
                self.active = g;
                self.pending = None;
                return true;
            }
            return false; // the old generation past the switch: shadow
        }
        generation == self.active
    }

    fn rate_limited(&mut self, target: [f64; 4], t: f64) -> [f64; 4] {
        let dt = self.out_t.map_or(f64::INFINITY, |t0| (t - t0).max(0.0));
        let mut u = [0.0; 4];
        for i in 0..4 {
            let max = self.cfg.rate_limit[i] * dt;
            let d = target[i] - self.out[i];
            u[i] = if d.abs() <= max {
                target[i]
            } else {
                self.out[i] + max.copysign(d)
            };
        }
        let u = self.limits.apply(u, self.p.g);
        self.out = u;
        self.out_t = Some(t);
        u
    }

    /// Takes a command at time `t`; returns the u to emit now, if any.
    pub fn on_command(&mut self, cmd: &ControlCommand, t: f64) -> Option<[f64; 4]> {
        let finite = cmd.u.iter().all(|v| v.is_finite());
        if !finite || cmd.valid == 0 {
            self.counters.dropped_invalid += 1;
            return None;
        }
        if !self.is_active_for(cmd.generation, cmd.trace.seq) {
            self.counters.shadow += 1;
            if cmd.generation != self.active
                && self
                    .held
                    .is_none_or(|h| h.generation != cmd.generation || h.trace.seq < cmd.trace.seq)
            {
                self.held = Some(*cmd);
            }
            return None;
        }
        // frames are ordered by their capture time (CLOCK_MONOTONIC, one clock for every
        // process of the host), not by seq: a frame source that restarts begins its seq at 0
        // again but never its capture time, so its commands keep flowing; a capture time in
        // the future is no frame of this host (forged, or a broken clock)
        let capture_s = cmd.trace.capture_ns as f64 * 1e-9;
        if capture_s > t + MAX_CAPTURE_AHEAD_S {
            self.counters.dropped_invalid += 1;
            return None;
        }
        if capture_s < t - self.cfg.max_capture_age_s {
            self.counters.stale_capture += 1;
            return None;
        }
        if self
            .last_capture_ns
            .is_some_and(|c| cmd.trace.capture_ns <= c)
        {
            // a repeat or an older command of the active generation: never emit twice
            self.counters.stale_seq += 1;
            return None;
        }
        self.last_capture_ns = Some(cmd.trace.capture_ns);
        self.last_seq = Some(cmd.trace.seq);
        self.last_valid_t = Some(t);
        self.failsafe_since = None;
        self.phase = Phase::Forwarding;
        self.counters.forwarded += 1;
        Some(self.rate_limited(cmd.u, t))
    }

    /// Advances the watchdog at time `t`; returns the failsafe u to emit when it is engaged.
    /// Disarmed, the watchdog is idle: there is no flight to save.
    pub fn tick(&mut self, t: f64) -> Option<[f64; 4]> {
        if !self.armed {
            return None;
        }
        // nothing flown since arming: nothing to save
        let last = self.last_valid_t?;
        if t - last < self.cfg.watchdog_s {
            return None;
        }
        let since = *self.failsafe_since.get_or_insert_with(|| {
            self.counters.failsafe_entries += 1;
            t
        });
        let in_fs = t - since;
        let hover = self.p.g;
        let descend = hover - self.p.drag[2] * self.cfg.descend_rate.powi(2) / self.p.mass;
        let below_ground = self.altitude.is_some_and(|z| z < self.cfg.ground_z);
        let target = if in_fs < self.cfg.hold_s && !below_ground {
            self.phase = Phase::FailsafeHold;
            [hover, 0.0, 0.0, 0.0]
        } else if in_fs < self.cfg.hold_s + self.cfg.max_descend_s && !below_ground {
            self.phase = Phase::FailsafeDescend;
            [descend, 0.0, 0.0, 0.0]
        } else {
            // the cut disarms: motors off and the arming channel low, so that the flight
            // controller cannot take a later value for a live throttle; arming again takes a
            // request
            self.phase = Phase::FailsafeCut;
            self.armed = false;
            self.out = [0.0; 4];
            self.out_t = Some(t);
            return Some(self.out);
        };
        Some(self.rate_limited(target, t))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualcam_ipc::Trace;

    /// A command for the frame `seq`, captured at seq / 30 s (the tests' clock).
    fn cmd(generation: u32, seq: u64, u: [f64; 4]) -> ControlCommand {
        ControlCommand {
            trace: Trace::new(seq, seq * 33_333_333 + 1),
            generation,
            valid: 1,
            u,
            ..Default::default()
        }
    }

    const P: QuadParams = QuadParams::PAPER;

    /// The defaults without the capture-age bound (these tests' captures are seq × 33 ms,
    /// whatever the arbiter's clock says).
    fn relaxed() -> ArbiterConfig {
        ArbiterConfig {
            max_capture_age_s: f64::INFINITY,
            ..ArbiterConfig::default()
        }
    }

    #[test]
    fn only_the_active_generation_is_forwarded_and_the_switch_is_exact() {
        let mut a = Arbiter::new(P, relaxed(), 1);
        let u = [9.81, 0.0, 0.0, 0.0];
        let mut emitted = Vec::new();
        a.switch_at(2, 10).unwrap();
        for seq in 0..20u64 {
            let t = seq as f64 / 30.0;
            // both generations answer every pose
            for g in [1, 2] {
                if a.on_command(&cmd(g, seq, u), t).is_some() {
                    emitted.push((seq, g));
                }
            }
        }
        let want: Vec<(u64, u32)> = (0..20).map(|s| (s, if s < 10 { 1 } else { 2 })).collect();
        assert_eq!(
            emitted, want,
            "exactly one command per pose, switching at seq 10"
        );
        assert_eq!(a.active(), 2);
        assert_eq!(a.counters.shadow, 20);
        // generation 3 was never made active: never emitted
        assert!(a.on_command(&cmd(3, 21, u), 1.0).is_none());
    }

    #[test]
    fn a_switch_in_the_past_or_to_the_active_generation_is_refused() {
        let mut a = Arbiter::new(P, relaxed(), 1);
        let u = [9.81, 0.0, 0.0, 0.0];
        a.on_command(&cmd(1, 7, u), 1.0).unwrap();
        let e = a.switch_at(2, 7).unwrap_err();
        assert_eq!(
            e,
            SwitchRefused::InThePast {
                generation: 2,
                from_seq: 7,
                last: 7
            }
        );
        assert!(
            e.to_string().contains("seq 7") && e.to_string().contains("later"),
            "{e}"
        );
        assert_eq!(
            a.switch_at(1, 100),
            Err(SwitchRefused::AlreadyActive { generation: 1 })
        );
        assert_eq!(a.pending(), None);
        a.switch_at(2, 8).unwrap();
        assert_eq!(a.pending(), Some((2, 8)));
    }

    /// A failover: the active generation died after frame 6; its standby's command for
    /// frame 7 came before the switch was asked for, and is forwarded at the switch.
    #[test]
    fn a_switch_forwards_the_standbys_command_already_received_for_its_frame() {
        let mut a = Arbiter::new(P, relaxed(), 1);
        let u = [9.81, 0.0, 0.0, 0.0];
        for seq in 0..7u64 {
            let t = seq as f64 / 30.0;
            assert!(a.on_command(&cmd(1, seq, u), t).is_some());
            assert!(a.on_command(&cmd(2, seq, u), t).is_none());
        }
        // generation 1 is gone; 2's answer to frame 7 is in
        let t7 = 7.0 / 30.0;
        assert!(a.on_command(&cmd(2, 7, u), t7).is_none());
        // nothing is held for another generation, nor before the switch is asked for
        assert_eq!(a.take_held(), None);
        a.switch_at(3, 7).unwrap();
        assert_eq!(
            a.take_held(),
            None,
            "held is generation 2's, the switch names 3"
        );
        a.switch_at(2, 7).unwrap();
        let held = a.take_held().expect("the standby's frame 7");
        assert_eq!((held.generation, held.trace.seq), (2, 7));
        assert!(a.on_command(&held, t7 + 0.001).is_some());
        assert_eq!(a.active(), 2);
        assert_eq!(a.take_held(), None, "taken once");
        // a held command older than the switch's frame is not forwarded
        let mut b = Arbiter::new(P, relaxed(), 1);
        b.on_command(&cmd(1, 0, u), 0.0).unwrap();
        assert!(b.on_command(&cmd(2, 1, u), 1.0 / 30.0).is_none());
        b.switch_at(2, 2).unwrap();
        assert_eq!(b.take_held(), None);
    }

    #[test]
    fn naming_the_active_generation_cancels_a_pending_switch() {
        let mut a = Arbiter::new(P, relaxed(), 1);
        let u = [9.81, 0.0, 0.0, 0.0];
        a.switch_at(2, 5).unwrap();
        a.switch_at(1, 0).unwrap();
        assert_eq!(a.pending(), None);
        for seq in 0..10u64 {
            let t = seq as f64 / 30.0;
            assert!(a.on_command(&cmd(1, seq, u), t).is_some(), "seq {seq}");
            assert!(a.on_command(&cmd(2, seq, u), t).is_none(), "seq {seq}");
        }
        assert_eq!(a.active(), 1);
        // nothing pending any more: the active generation is refused again
        assert!(a.switch_at(1, 20).is_err());
    }

    #[test]
    fn nan_commands_are_dropped_and_the_previous_one_stands() {
        let mut a = Arbiter::new(P, relaxed(), 1);
        a.on_command(&cmd(1, 0, [9.0, 1.0, 0.0, 0.0]), 0.0).unwrap();
        assert!(
            a.on_command(&cmd(1, 1, [f64::NAN, 0.0, 0.0, 0.0]), 0.03)
                .is_none()
        );
        assert!(
            a.on_command(&cmd(1, 2, [9.0, f64::INFINITY, 0.0, 0.0]), 0.06)
                .is_none()
        );
        assert_eq!(a.counters.dropped_invalid, 2);
        assert_eq!(a.output(), [9.0, 1.0, 0.0, 0.0]);
    }

    #[test]
    fn limits_and_rate_limit_apply() {
        let mut a = Arbiter::new(P, relaxed(), 1);
        let out = a
            .on_command(&cmd(1, 0, [1e6, -1e6, 0.0, 0.0]), 0.0)
            .unwrap();
        assert!(a.limits().contains(&out));
        let out2 = a
            .on_command(&cmd(1, 1, [0.0, 0.0, 0.0, 0.0]), 1.0 / 30.0)
            .unwrap();
        assert!(
            (out[0] - out2[0] - 80.0 / 30.0).abs() < 1e-9,
            "u1 moved by its rate limit: {out:?} → {out2:?}"
        );
    }

    #[test]
    fn a_command_from_a_capture_older_than_the_bound_is_refused_and_counted() {
        let mut a = Arbiter::new(QuadParams::PAPER, ArbiterConfig::default(), 1);
        a.set_armed(true);
        let at = |capture_s: f64, seq: u64| ControlCommand {
            trace: dualcam_ipc::Trace::new(seq, (capture_s * 1e9) as u64),
            generation: 1,
            valid: 1,
            u: [9.81, 0.0, 0.0, 0.0],
            ..ControlCommand::default()
        };
        assert!(a.on_command(&at(10.0, 1), 10.02).is_some());
        // a stalled camera's backlog: captured 0.4 s before it is acted on
        assert!(a.on_command(&at(10.1, 2), 10.5).is_none());
        assert!(
            a.on_command(&at(10.3, 3), 10.449).is_some(),
            "149 ms old: flown"
        );
        assert_eq!((a.counters.stale_capture, a.counters.forwarded), (1, 2));
    }

    #[test]
    fn watchdog_engages_descends_cuts_and_recovers() {
        let cfg = relaxed();
        let mut a = Arbiter::new(P, cfg, 1);
        a.set_armed(true);
        let hover = [P.g, 0.0, 0.0, 0.0];
        a.on_command(&cmd(1, 0, hover), 0.0);
        assert!(a.tick(0.05).is_none(), "within the watchdog");
        let hold = a.tick(0.2).unwrap();
        assert_eq!(a.phase(), Phase::FailsafeHold);
        assert!((hold[0] - P.g).abs() < 1e-9);
        let desc = a.tick(0.2 + cfg.hold_s + 0.5).unwrap();
        assert_eq!(a.phase(), Phase::FailsafeDescend);
        assert!(desc[0] < P.g && desc[0] > P.g * 0.9);
        a.set_altitude(0.01);
        assert_eq!(a.tick(2.0).unwrap(), [0.0; 4]);
        assert_eq!(a.phase(), Phase::FailsafeCut);
        // the cut disarms: the arming channel goes low, and nothing more is flown
        assert!(!a.armed(), "the cut must disarm");
        assert!(a.tick(2.5).is_none(), "disarmed: no failsafe output");
        // commands come back: forwarded, rate limited from the cut (the outputs send them
        // disarmed, motors off) until a request arms again
        let back = a.on_command(&cmd(1, 1, hover), 2.0 + 1.0 / 30.0).unwrap();
        assert_eq!(a.phase(), Phase::Forwarding);
        assert!(
            back[0] <= 80.0 / 30.0 + 1e-9,
            "no jump out of the failsafe: {back:?}"
        );
        assert!(!a.armed(), "a command never arms");
        assert_eq!(a.counters.failsafe_entries, 1);
    }

    #[test]
    fn a_failsafe_that_recovers_before_the_cut_stays_armed() {
        let mut a = Arbiter::new(P, relaxed(), 1);
        a.set_armed(true);
        let hover = [P.g, 0.0, 0.0, 0.0];
        a.on_command(&cmd(1, 0, hover), 0.0);
        assert!(a.tick(0.5).is_some());
        assert_eq!(a.phase(), Phase::FailsafeHold);
        assert!(a.on_command(&cmd(1, 1, hover), 0.6).is_some());
        assert!(a.armed() && a.phase() == Phase::Forwarding);
    }

    #[test]
    fn the_watchdog_sleeps_while_disarmed_and_restarts_at_arming() {
        let mut a = Arbiter::new(P, relaxed(), 1);
        a.on_command(&cmd(1, 0, [P.g, 0.0, 0.0, 0.0]), 0.0);
        assert!(a.tick(5.0).is_none(), "disarmed: no failsafe thrust");
        a.set_armed(true);
        assert!(
            a.tick(10.0).is_none(),
            "armed, no command since: nothing to save"
        );
        assert_eq!(a.phase(), Phase::Waiting);
        a.on_command(&cmd(1, 1, [P.g, 0.0, 0.0, 0.0]), 10.0);
        assert!(
            a.tick(10.5).is_some(),
            "armed and commands stopped: failsafe"
        );
    }

    #[test]
    fn repeated_seq_is_never_emitted_twice() {
        let mut a = Arbiter::new(P, relaxed(), 1);
        assert!(a.on_command(&cmd(1, 5, [9.0; 4]), 1.0).is_some());
        assert!(a.on_command(&cmd(1, 5, [9.0; 4]), 1.01).is_none());
        assert!(a.on_command(&cmd(1, 4, [9.0; 4]), 1.02).is_none());
        assert_eq!(a.counters.stale_seq, 2);
    }

    #[test]
    fn a_restarted_frame_source_starting_its_seq_again_keeps_its_commands_flowing() {
        let mut a = Arbiter::new(P, relaxed(), 1);
        let u = [P.g, 0.0, 0.0, 0.0];
        let at = |seq: u64, capture_s: f64| ControlCommand {
            trace: Trace::new(seq, (capture_s * 1e9) as u64),
            generation: 1,
            valid: 1,
            u,
            ..Default::default()
        };
        for seq in 100..110u64 {
            let t = 10.0 + seq as f64 / 30.0;
            assert!(a.on_command(&at(seq, t - 0.002), t).is_some());
        }
        // the source restarted: seq from 0, captured later
        for seq in 0..10u64 {
            let t = 20.0 + seq as f64 / 30.0;
            assert!(a.on_command(&at(seq, t - 0.002), t).is_some(), "seq {seq}");
        }
        assert_eq!(a.counters.stale_seq, 0);
        // a replay of an older frame is stale; a capture stamp from the future is refused,
        // so a forged command cannot lock the real ones out
        assert!(a.on_command(&at(5, 20.1), 21.0).is_none());
        assert_eq!(a.counters.stale_seq, 1);
        assert!(a.on_command(&at(1_000_000_000_000, 1e9), 21.0).is_none());
        assert_eq!(a.counters.dropped_invalid, 1);
        assert!(a.on_command(&at(11, 21.0), 21.01).is_some());
    }

    #[test]
    fn a_transmitter_resumed_in_flight_holds_at_once_and_forwards_when_commands_come() {
        let mut a = Arbiter::new(P, relaxed(), 2);
        a.set_armed(true);
        a.resume_in_flight(5.0);
        let u = a.tick(5.0).expect("the watchdog is engaged at once");
        assert_eq!(a.phase(), Phase::FailsafeHold);
        assert!(u[0] > 0.0, "hover thrust, not a cut: {u:?}");
        // generation 2 flies (the swap before the restart is kept): its commands go through
        assert!(
            a.on_command(&cmd(2, 160, [P.g, 0.0, 0.0, 0.0]), 5.4)
                .is_some()
        );
        assert_eq!(a.phase(), Phase::Forwarding);
        assert!(
            a.on_command(&cmd(1, 161, [P.g, 0.0, 0.0, 0.0]), 5.4)
                .is_none()
        );
    }
}
