//! A serial output's frame schedule: its configured rate, exactly, whatever the wake-ups do.
//!
//! Time is cut into slots of one frame period; each slot carries one frame on average:
//! - a **command** goes out at once (no latency added) while the output has credit; a slot
//!   whose frame was already sent lends the next slot's, so that slot sends nothing more;
//! - a **keep-alive** (the current values again) goes out in the second half of a slot that
//!   has had no frame yet, at the first tick that falls there (the caller ticks at a third
//!   of the period or faster, so a wake a little early or late still lands in it);
//! - a command with no credit left (commands faster than the rate) waits, and the newest
//!   values go out at the next slot.
//!
//! Before, a keep-alive was sent when a full period had passed since the last write, at a
//! tick equal to the period: a tick that woke a little early found the period not yet over,
//! and the frame waited a whole tick (CRSF at 102–109 frames/s for 150 configured). Time is
//! passed in; a slot that passes without its frame (the host stalled) is counted, and no
//! burst makes up for it.

/// The schedule of one output.
#[derive(Debug, Clone)]
pub struct FrameClock {
    period_ns: u64,
    /// Start of the current slot.
    slot_ns: u64,
    /// Frames the current slot may still send: 1, 0, or −1 (it lent the next slot's).
    credit: i8,
    /// A command is waiting for credit.
    pending: bool,
    /// Slots that passed without a frame.
    pub missed: u64,
    /// Frames sent.
    pub frames: u64,
}

impl FrameClock {
    /// A schedule of one frame per `period_ns`, its first slot starting at `now`.
    pub fn new(period_ns: u64, now: u64) -> Self {
        Self {
            period_ns: period_ns.max(1),
            slot_ns: now,
            credit: 1,
            pending: false,
            missed: 0,
            frames: 0,
        }
    }

    /// The period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Moves to the slot of `now`.
    fn advance(&mut self, now: u64) {
        if now < self.slot_ns + self.period_ns {
            return;
        }
        let k = (now - self.slot_ns) / self.period_ns;
        // the slot being left had no frame; those skipped whole had none either
        if self.credit > 0 {
            self.missed += 1;
        }
        self.missed += k - 1;
        self.slot_ns += k * self.period_ns;
        // a new slot's one frame, less what the last one lent (k ≥ 2: nothing is owed)
        self.credit = if k == 1 { (self.credit + 1).min(1) } else { 1 };
    }

    fn send(&mut self) -> bool {
        self.credit -= 1;
        self.frames += 1;
        true
    }

    /// A command's values at `now`: true to write them now; false when they must wait for
    /// the next slot (then [`FrameClock::on_tick`] sends the newest values).
    pub fn on_command(&mut self, now: u64) -> bool {
        self.advance(now);
        if self.credit >= 0 {
            self.pending = false;
            return self.send();
        }
        self.pending = true;
        false
    }

    /// A tick at `now`: true to write the current values now (a waiting command, or the
    /// slot's keep-alive).
    pub fn on_tick(&mut self, now: u64) -> bool {
        self.advance(now);
        if self.credit <= 0 {
            return false;
        }
        if self.pending || now >= self.slot_ns + self.period_ns / 2 {
            self.pending = false;
            return self.send();
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    const P: u64 = 6_666_667; // 150 Hz

    /// Ticks at a third of the period, each early or late by up to `jitter` of the tick, for
    /// `secs`; commands at `cmd_hz` at random phases. (frames, commands written at once,
    /// commands, the clock).
    fn run(secs: f64, jitter: f64, cmd_hz: f64, seed: u64) -> (u64, u64, u64, FrameClock) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let mut c = FrameClock::new(P, 0);
        let end = (secs * 1e9) as u64;
        let tick = P / 3;
        let mut next_tick = tick;
        let mut next_cmd = if cmd_hz > 0.0 {
            rng.gen_range(0..P)
        } else {
            u64::MAX
        };
        let (mut at_once, mut cmds) = (0, 0);
        while next_tick < end || next_cmd < end {
            if next_cmd <= next_tick {
                cmds += 1;
                if c.on_command(next_cmd) {
                    at_once += 1;
                }
                next_cmd += (1e9 / cmd_hz) as u64;
            } else {
                let j = rng.gen_range(-jitter..=jitter) * tick as f64;
                c.on_tick((next_tick as f64 + j) as u64);
                next_tick += tick;
            }
        }
        (c.frames, at_once, cmds, c)
    }

    #[test]
    fn keep_alives_alone_keep_the_rate_whatever_the_wake_jitter() {
        for jitter in [0.0, 0.2, 0.45] {
            let (frames, _, _, c) = run(10.0, jitter, 0.0, 1);
            assert!(
                (1499..=1500).contains(&frames),
                "jitter {jitter}: {frames} frames in 10 s"
            );
            assert_eq!(c.missed, 0, "jitter {jitter}");
        }
    }

    #[test]
    fn commands_go_out_at_once_and_the_rate_stays_exact() {
        for seed in 0..5 {
            let (frames, at_once, cmds, c) = run(10.0, 0.3, 30.0, seed);
            assert!((1499..=1501).contains(&frames), "{frames} frames in 10 s");
            assert_eq!(at_once, cmds, "no command waits at 30 Hz");
            assert_eq!(c.missed, 0);
        }
    }

    #[test]
    fn commands_faster_than_the_rate_never_raise_it() {
        let (frames, at_once, cmds, _) = run(5.0, 0.3, 400.0, 7);
        assert!(frames <= 751, "{frames} frames in 5 s at 150 Hz");
        assert!(frames >= 745, "{frames}");
        assert!(at_once < cmds / 2, "most wait: {at_once} of {cmds}");
    }

    #[test]
    fn a_stall_is_counted_and_no_burst_follows() {
        let mut c = FrameClock::new(P, 0);
        assert!(c.on_command(1_000));
        assert!(!c.on_tick(2_000_000), "the slot had its frame");
        // the host stalls 10 periods
        let after = 11 * P + 100;
        assert!(
            c.on_tick(after + P / 2),
            "one frame in the slot of the wake"
        );
        assert!(!c.on_tick(after + P / 2 + 1_000), "not two");
        assert_eq!(c.missed, 10);
        assert_eq!(c.frames, 2);
        // a command after its slot's keep-alive borrows the next slot's frame
        let mut c = FrameClock::new(P, 0);
        assert!(c.on_tick(P / 2 + 10));
        assert!(c.on_command(P / 2 + 20), "commands are never held at 30 Hz");
        assert!(!c.on_tick(P + P / 2 + 10), "the next slot lent its frame");
        assert!(c.on_tick(2 * P + P / 2 + 10));
        assert_eq!(c.missed, 0);
    }
}
