//! How a firmware is armed: the arm switch (AUX1) and the throttle through the sequence the
//! firmware accepts.
//!
//! A flight controller refuses to arm when its arm switch is already on as its receiver comes
//! up (Betaflight: `NOT_DISARMED`), when the throttle is not low (`THROTTLE`), and while it
//! calibrates its sensors or waits out its boot (`CALIB`, `BOOTGRACE`). A radio's pilot waits,
//! throttle down, switch off, until the board is ready, flips the switch, and only then raises
//! the throttle. [`ArmSequence`] does that for an output configured `arming = "fc-status"`,
//! reading the firmware's state from `fc/status` (`dualcam-fc` reads it back over MSP):
//!
//! - **off**: switch off, throttle low, sticks centred; until the firmware is ready (nothing
//!   but the switch keeps it from arming, read back within [`SequenceConfig::stale_ns`]);
//! - **arming**: switch on, throttle still low; until the firmware reports itself armed, or
//!   back to off after [`SequenceConfig::arm_timeout_ns`] (the switch is cycled: a retry);
//! - **on**: the commands' sticks; when the firmware disarms itself (its failsafe dropped
//!   it, say) the switch goes off and stays off: the sequence does not re-arm a vehicle the
//!   firmware gave up, until the transmitter is disarmed and armed again (`dualcam tx`).
//!
//! A firmware found already armed (this transmitter restarted in flight) is taken as on at
//! once: the switch never goes low under a flying vehicle. Policy only: no I/O, the clock is
//! the caller's.

/// What the arm switch and the throttle carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arm {
    /// Switch off, throttle low.
    Off,
    /// Switch on, throttle low, sticks centred: the firmware is asked to arm.
    Arming,
    /// Switch on, the commands' sticks.
    On,
}

impl From<bool> for Arm {
    fn from(armed: bool) -> Self {
        if armed { Arm::On } else { Arm::Off }
    }
}

/// How an output arms its flight controller (`arming` in a `[[serial]]` section).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Arming {
    /// The switch follows the transmitter's armed state (a firmware that needs no sequence,
    /// or one armed by hand).
    #[default]
    Switch,
    /// The sequence of [`ArmSequence`], paced by the firmware's state read back
    /// (`fc/status`).
    FcStatus,
}

/// The firmware as read back (a copy of the fields of `fc/status` the sequence needs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FcView {
    /// CLOCK_MONOTONIC of the reading.
    pub stamp_ns: u64,
    pub link_up: bool,
    pub armed: bool,
    /// Betaflight's arming-disable flags.
    pub flags: u32,
}

/// Betaflight's `ARM_SWITCH` arming-disable flag: set while the switch is on and another
/// flag blocks arming; not a reason to wait.
pub const ARM_SWITCH_FLAG: u32 = 1 << 28;

impl FcView {
    /// Nothing but the arm switch keeps the firmware from arming.
    pub fn ready(&self) -> bool {
        self.link_up && !self.armed && self.flags & !ARM_SWITCH_FLAG == 0
    }
}

/// The sequence's timing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SequenceConfig {
    /// A reading older than this is not trusted (the read-back runs at 20 Hz).
    pub stale_ns: u64,
    /// The switch is cycled when the firmware has not armed this long after it went on.
    pub arm_timeout_ns: u64,
}

impl Default for SequenceConfig {
    fn default() -> Self {
        Self {
            stale_ns: 500_000_000,
            arm_timeout_ns: 1_000_000_000,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Off,
    Arming {
        since_ns: u64,
    },
    On,
    /// The firmware disarmed itself: off until the transmitter is disarmed.
    Latched,
}

/// The sequence; see the module's documentation.
#[derive(Debug, Clone)]
pub struct ArmSequence {
    cfg: SequenceConfig,
    state: State,
    /// Times the switch went on to ask the firmware to arm.
    pub attempts: u64,
    /// Times the firmware disarmed itself while the transmitter wanted it armed.
    pub firmware_disarms: u64,
}

impl ArmSequence {
    pub fn new(cfg: SequenceConfig) -> Self {
        Self {
            cfg,
            state: State::Off,
            attempts: 0,
            firmware_disarms: 0,
        }
    }

    /// The sequence's current output.
    pub fn arm(&self) -> Arm {
        match self.state {
            State::Off | State::Latched => Arm::Off,
            State::Arming { .. } => Arm::Arming,
            State::On => Arm::On,
        }
    }

    /// Advances the sequence: `want` is the transmitter's armed state, `fc` the newest
    /// reading of the firmware (if any), `now_ns` the caller's clock (CLOCK_MONOTONIC, as
    /// the readings' stamps).
    pub fn update(&mut self, want: bool, fc: Option<&FcView>, now_ns: u64) -> Arm {
        let fresh = fc.filter(|f| now_ns.saturating_sub(f.stamp_ns) <= self.cfg.stale_ns);
        self.state = match (self.state, want, fresh) {
            (_, false, _) => State::Off,
            (State::Latched, true, _) => State::Latched,
            (_, true, Some(f)) if f.armed => State::On,
            (State::Off, true, Some(f)) if f.ready() => {
                self.attempts += 1;
                State::Arming { since_ns: now_ns }
            }
            (State::Arming { since_ns }, true, _)
                if now_ns.saturating_sub(since_ns) > self.cfg.arm_timeout_ns =>
            {
                State::Off
            }
            (State::On, true, Some(f)) if f.link_up => {
                // it was armed, it reads disarmed: it disarmed itself
                self.firmware_disarms += 1;
                State::Latched
            }
            (s, true, _) => s,
        };
        self.arm()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn fc(at_ms: u64, armed: bool, flags: u32) -> FcView {
        FcView {
            stamp_ns: at_ms * MS,
            link_up: true,
            armed,
            flags,
        }
    }

    const CALIB: u32 = 1 << 12;
    const NOT_DISARMED: u32 = 1 << 3;

    #[test]
    fn waits_for_the_firmware_then_arms_with_the_throttle_low() {
        let mut s = ArmSequence::new(SequenceConfig::default());
        // no reading yet, or a firmware still calibrating: the switch stays off
        assert_eq!(s.update(true, None, 0), Arm::Off);
        assert_eq!(
            s.update(true, Some(&fc(10, false, CALIB)), 10 * MS),
            Arm::Off
        );
        // a stale "ready" is not trusted
        assert_eq!(s.update(true, Some(&fc(10, false, 0)), 600 * MS), Arm::Off);
        // ready (the ARM_SWITCH flag alone does not block): the switch goes on
        let ready = fc(700, false, ARM_SWITCH_FLAG);
        assert_eq!(s.update(true, Some(&ready), 700 * MS), Arm::Arming);
        assert_eq!(s.update(true, Some(&ready), 750 * MS), Arm::Arming);
        // armed: the commands' sticks
        assert_eq!(s.update(true, Some(&fc(800, true, 0)), 800 * MS), Arm::On);
        assert_eq!(s.attempts, 1);
        // the transmitter disarms: off at once, whatever the firmware says
        assert_eq!(s.update(false, Some(&fc(800, true, 0)), 810 * MS), Arm::Off);
    }

    #[test]
    fn cycles_the_switch_when_the_firmware_does_not_arm() {
        let mut s = ArmSequence::new(SequenceConfig::default());
        assert_eq!(s.update(true, Some(&fc(0, false, 0)), 0), Arm::Arming);
        // it refuses (the switch was seen on as its receiver came up)
        let refused = fc(900, false, NOT_DISARMED | ARM_SWITCH_FLAG);
        assert_eq!(s.update(true, Some(&refused), 900 * MS), Arm::Arming);
        assert_eq!(s.update(true, Some(&refused), 1001 * MS), Arm::Off);
        // the switch off clears it; ready again: a second attempt
        assert_eq!(s.update(true, Some(&refused), 1050 * MS), Arm::Off);
        let ready = fc(1100, false, 0);
        assert_eq!(s.update(true, Some(&ready), 1100 * MS), Arm::Arming);
        assert_eq!(s.attempts, 2);
    }

    #[test]
    fn a_firmware_found_armed_stays_armed_and_one_that_disarms_is_cycled() {
        // a restarted transmitter: the firmware is still armed, in the air
        let mut s = ArmSequence::new(SequenceConfig::default());
        assert_eq!(s.update(true, Some(&fc(0, true, 0)), 0), Arm::On);
        // the firmware's status stops coming (its bridge died): the sticks stay on
        assert_eq!(s.update(true, Some(&fc(0, true, 0)), 5_000 * MS), Arm::On);
        assert_eq!(s.update(true, None, 5_000 * MS), Arm::On);
        // it disarmed itself (its failsafe dropped it): switch off, and no re-arming, even
        // once the firmware is ready again
        let dropped = fc(6_000, false, 1 << 1);
        assert_eq!(s.update(true, Some(&dropped), 6_000 * MS), Arm::Off);
        assert_eq!(s.firmware_disarms, 1);
        assert_eq!(
            s.update(true, Some(&fc(9_000, false, 0)), 9_000 * MS),
            Arm::Off
        );
        // until the transmitter is disarmed and armed again
        assert_eq!(
            s.update(false, Some(&fc(9_100, false, 0)), 9_100 * MS),
            Arm::Off
        );
        assert_eq!(
            s.update(true, Some(&fc(9_200, false, 0)), 9_200 * MS),
            Arm::Arming
        );
        // and a firmware whose MSP link is down is not taken as disarmed
        let mut s = ArmSequence::new(SequenceConfig::default());
        s.update(true, Some(&fc(0, true, 0)), 0);
        let down = FcView {
            link_up: false,
            ..fc(10, false, 0)
        };
        assert_eq!(s.update(true, Some(&down), 10 * MS), Arm::On);
    }
}
