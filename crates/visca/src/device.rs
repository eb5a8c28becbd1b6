//! A simulated EVI-D30: the head's motion within its limits, and the VISCA device that
//! answers like the real unit. Time is passed in (seconds since any origin), so the tests
//! need no clock and no serial port; the pty device of the simulation wraps this.
//!
//! The head moves each axis toward its target at the commanded speed, accelerating and
//! braking at a fixed rate, and stops at the mechanical limits. A position inquiry reports
//! where the head was `reply_lag_s` before (the unit's encoders are read before the reply
//! is built and sent at 9600 baud).

use std::collections::VecDeque;

use crate::{Command, Direction, ErrorCode, Reply, ViscaError, evi_d30};

/// One axis: position and rate in degrees, its limits and its acceleration.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Axis {
    pos: f64,
    rate: f64,
    limit: f64,
    accel: f64,
    /// Where it is going: a position, or a direction at a speed (°/s, signed).
    goal: Goal,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Goal {
    Hold,
    To { pos: f64, speed: f64 },
    Drive { rate: f64 },
}

impl Axis {
    fn new(limit: f64, accel: f64) -> Self {
        Self {
            pos: 0.0,
            rate: 0.0,
            limit,
            accel,
            goal: Goal::Hold,
        }
    }

    /// Advances by `dt` seconds.
    fn step(&mut self, dt: f64) {
        let want = match self.goal {
            Goal::Hold => 0.0,
            Goal::Drive { rate } => rate,
            Goal::To { pos, speed } => {
                let d = pos - self.pos;
                // the fastest rate from which the head still stops at the target
                let brake = (2.0 * self.accel * d.abs()).sqrt();
                d.signum() * speed.min(brake)
            }
        };
        let dv = (want - self.rate).clamp(-self.accel * dt, self.accel * dt);
        self.rate += dv;
        let mut next = self.pos + self.rate * dt;
        if let Goal::To { pos, .. } = self.goal
            && (next - pos) * (self.pos - pos) <= 0.0
        {
            // reached (or crossed) the target this step
            next = pos;
            self.rate = 0.0;
            self.goal = Goal::Hold;
        }
        if next.abs() >= self.limit {
            next = next.clamp(-self.limit, self.limit);
            self.rate = 0.0;
        }
        self.pos = next;
    }

    fn moving(&self) -> bool {
        self.rate != 0.0 || matches!(self.goal, Goal::To { .. } | Goal::Drive { .. })
    }
}

/// The simulated head.
#[derive(Debug, Clone)]
pub struct Head {
    pan: Axis,
    tilt: Axis,
    t: f64,
    /// (time, pan °, tilt °), newest last: what the encoders read.
    history: VecDeque<(f64, f64, f64)>,
    /// How old a reported position is, s.
    pub reply_lag_s: f64,
}

/// Accelerations of the simulated head, °/s² (not in the manual: chosen so that the
/// fastest pan is reached in a quarter of a second).
pub const PAN_ACCEL: f64 = 320.0;
/// Its tilt acceleration, °/s².
pub const TILT_ACCEL: f64 = 200.0;

impl Default for Head {
    fn default() -> Self {
        Self::new()
    }
}

impl Head {
    /// A head at home, still.
    pub fn new() -> Self {
        Self {
            pan: Axis::new(evi_d30::PAN_LIMIT_DEG, PAN_ACCEL),
            tilt: Axis::new(evi_d30::TILT_LIMIT_DEG, TILT_ACCEL),
            t: 0.0,
            history: VecDeque::from([(0.0, 0.0, 0.0)]),
            reply_lag_s: 0.03,
        }
    }

    /// Advances the head to time `t` (s) in steps of at most 1 ms.
    pub fn advance(&mut self, t: f64) {
        while self.t < t {
            let dt = (t - self.t).min(1e-3);
            self.pan.step(dt);
            self.tilt.step(dt);
            self.t += dt;
            self.history
                .push_back((self.t, self.pan.pos, self.tilt.pos));
        }
        // keep a second of encoder history
        while self
            .history
            .front()
            .is_some_and(|(at, _, _)| *at < self.t - 1.0)
            && self.history.len() > 1
        {
            self.history.pop_front();
        }
    }

    /// Pan and tilt now, degrees.
    pub fn angles(&self) -> (f64, f64) {
        (self.pan.pos, self.tilt.pos)
    }

    /// Pan and tilt as a position reply reports them: `reply_lag_s` old.
    pub fn reported(&self) -> (f64, f64) {
        self.angles_at(self.t - self.reply_lag_s)
    }

    /// Pan and tilt at time `at` (s) of the last second, degrees: linear between the encoder
    /// readings either side (the oldest or newest kept outside them; advance first for a
    /// later time).
    pub fn angles_at(&self, at: f64) -> (f64, f64) {
        let after = self.history.iter().position(|(t, _, _)| *t >= at);
        match after {
            Some(0) | None => self
                .history
                .get(if after.is_none() {
                    self.history.len().saturating_sub(1)
                } else {
                    0
                })
                .map_or((0.0, 0.0), |(_, p, q)| (*p, *q)),
            Some(i) => {
                let (t0, p0, q0) = self.history[i - 1];
                let (t1, p1, q1) = self.history[i];
                let w = if t1 > t0 { (at - t0) / (t1 - t0) } else { 1.0 };
                (p0 + w * (p1 - p0), q0 + w * (q1 - q0))
            }
        }
    }

    /// The head's clock, s.
    pub fn time(&self) -> f64 {
        self.t
    }

    /// Whether either axis is moving or has somewhere to go.
    pub fn moving(&self) -> bool {
        self.pan.moving() || self.tilt.moving()
    }

    fn drive(&mut self, s: crate::Speed, d: Direction) {
        let pr = evi_d30::pan_speed_deg_s(s.pan);
        let tr = evi_d30::tilt_speed_deg_s(s.tilt);
        let (p, t) = match d {
            Direction::Up => (0.0, tr),
            Direction::Down => (0.0, -tr),
            Direction::Left => (-pr, 0.0),
            Direction::Right => (pr, 0.0),
            Direction::UpLeft => (-pr, tr),
            Direction::UpRight => (pr, tr),
            Direction::DownLeft => (-pr, -tr),
            Direction::DownRight => (pr, -tr),
            Direction::Stop => (0.0, 0.0),
        };
        let goal = |rate: f64| {
            if rate == 0.0 {
                Goal::Hold
            } else {
                Goal::Drive { rate }
            }
        };
        self.pan.goal = goal(p);
        self.tilt.goal = goal(t);
    }

    fn go_to(&mut self, s: crate::Speed, pan: f64, tilt: f64) {
        self.pan.goal = Goal::To {
            pos: pan.clamp(-self.pan.limit, self.pan.limit),
            speed: evi_d30::pan_speed_deg_s(s.pan),
        };
        self.tilt.goal = Goal::To {
            pos: tilt.clamp(-self.tilt.limit, self.tilt.limit),
            speed: evi_d30::tilt_speed_deg_s(s.tilt),
        };
    }
}

/// A command running in a socket, to be completed when the head gets there.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Running {
    socket: u8,
    /// Completed when the head stops moving (a position command), or at once (a drive).
    until_still: bool,
}

/// The simulated VISCA device: packets in, packets out, the head behind it.
#[derive(Debug, Clone)]
pub struct Device {
    /// Its address once numbered (address set), 1 until then.
    pub address: u8,
    pub head: Head,
    running: Vec<Running>,
    /// Replies waiting to be sent, in order.
    out: VecDeque<Vec<u8>>,
    /// Answer nothing (a unit switched off, a cable pulled).
    pub silent: bool,
}

impl Default for Device {
    fn default() -> Self {
        Self::new()
    }
}

impl Device {
    /// A unit at home.
    pub fn new() -> Self {
        Self {
            address: 1,
            head: Head::new(),
            running: Vec::new(),
            out: VecDeque::new(),
            silent: false,
        }
    }

    fn reply(&mut self, r: Reply) {
        if !self.silent {
            self.out.push_back(r.encode(self.address));
        }
    }

    fn free_socket(&self) -> Option<u8> {
        [1u8, 2]
            .into_iter()
            .find(|z| self.running.iter().all(|r| r.socket != *z))
    }

    /// One packet from the controller at time `t`.
    pub fn receive(&mut self, packet: &[u8], t: f64) {
        self.head.advance(t);
        let (to, cmd) = match Command::decode(packet) {
            Ok(x) => x,
            Err(ViscaError::Syntax(_)) => {
                self.reply(Reply::Error(0, ErrorCode::Syntax));
                return;
            }
            // not for a camera at all: a real unit ignores it
            Err(_) => return,
        };
        if to != 8 && to != self.address {
            return;
        }
        match cmd {
            Command::AddressSet => {
                self.address = 1;
                if !self.silent {
                    self.out.push_back(Reply::AddressSet(2).encode(1));
                }
            }
            Command::IfClear => {
                self.running.clear();
                if to == 8 {
                    if !self.silent {
                        self.out.push_back(Reply::IfClearEcho.encode(8));
                    }
                } else {
                    self.reply(Reply::Completion(0));
                }
            }
            Command::PositionInquiry => {
                let (p, q) = self.head.reported();
                self.reply(Reply::Position(
                    evi_d30::pan_units(p),
                    evi_d30::tilt_units(q),
                ));
            }
            Command::Cancel(z) => {
                if let Some(i) = self.running.iter().position(|r| r.socket == z) {
                    self.running.remove(i);
                    let (p, q) = self.head.angles();
                    self.head.go_to(crate::Speed::MAX, p, q);
                    self.reply(Reply::Error(z, ErrorCode::Cancelled));
                } else {
                    self.reply(Reply::Error(z, ErrorCode::NoSocket));
                }
            }
            _ => {
                let Some(z) = self.free_socket() else {
                    self.reply(Reply::Error(0, ErrorCode::BufferFull));
                    return;
                };
                // a new motion replaces the one running: that one completes now
                let replaced: Vec<u8> = self.running.drain(..).map(|r| r.socket).collect();
                self.reply(Reply::Ack(z));
                for s in replaced {
                    self.reply(Reply::Completion(s));
                }
                let until_still = match cmd {
                    Command::Drive(s, d) => {
                        self.head.drive(s, d);
                        false
                    }
                    Command::Absolute(s, p, q) => {
                        self.head
                            .go_to(s, evi_d30::pan_deg(p), evi_d30::tilt_deg(q));
                        true
                    }
                    Command::Relative(s, p, q) => {
                        let (p0, q0) = self.head.angles();
                        self.head
                            .go_to(s, p0 + evi_d30::pan_deg(p), q0 + evi_d30::tilt_deg(q));
                        true
                    }
                    Command::Home | Command::Reset => {
                        self.head.go_to(crate::Speed::MAX, 0.0, 0.0);
                        true
                    }
                    _ => false,
                };
                if until_still {
                    self.running.push(Running {
                        socket: z,
                        until_still,
                    });
                } else {
                    self.reply(Reply::Completion(z));
                }
            }
        }
    }

    /// Advances to time `t` and returns the packets to send now (completions of motions
    /// that ended, replies queued by [`Device::receive`]).
    pub fn poll(&mut self, t: f64) -> Vec<Vec<u8>> {
        self.head.advance(t);
        if !self.head.moving() {
            let done: Vec<u8> = self
                .running
                .iter()
                .filter(|r| r.until_still)
                .map(|r| r.socket)
                .collect();
            self.running.retain(|r| !r.until_still);
            for z in done {
                self.reply(Reply::Completion(z));
            }
        }
        self.out.drain(..).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Speed;

    fn replies(d: &mut Device, t: f64) -> Vec<Reply> {
        d.poll(t)
            .iter()
            .map(|p| Reply::decode(p).unwrap().1)
            .collect()
    }

    #[test]
    fn an_absolute_move_is_acked_then_completed_where_it_was_sent() {
        let mut d = Device::new();
        d.receive(&Command::Absolute(Speed::MAX, 396, -120).encode(1), 0.0);
        assert_eq!(replies(&mut d, 0.0), vec![Reply::Ack(1)]);
        // 45° at 80°/s with the acceleration: under a second, more than half of one
        assert_eq!(replies(&mut d, 0.5), vec![]);
        let mut t = 0.5;
        let done = loop {
            t += 0.01;
            let r = replies(&mut d, t);
            if !r.is_empty() {
                break (t, r);
            }
            assert!(t < 3.0, "never completed");
        };
        assert_eq!(done.1, vec![Reply::Completion(1)]);
        assert!((0.55..1.2).contains(&done.0), "completed at {} s", done.0);
        let (p, q) = d.head.angles();
        assert!(
            (p - 45.0).abs() < 1e-9 && (q + 10.0).abs() < 1e-9,
            "{p} {q}"
        );
        // the position reply says so, in units
        d.receive(&Command::PositionInquiry.encode(1), t + 0.5);
        assert_eq!(replies(&mut d, t + 0.5), vec![Reply::Position(396, -120)]);
    }

    #[test]
    fn the_head_keeps_its_limits_and_its_speed() {
        let mut h = Head::new();
        h.drive(Speed::MAX, Direction::Right);
        h.advance(0.25);
        // a quarter second to full speed
        assert!((h.pan.rate - 80.0).abs() < 1e-6, "{}", h.pan.rate);
        h.advance(10.0);
        assert_eq!(h.angles().0, 100.0);
        h.drive(Speed::new(1, 0x14), Direction::Down);
        h.advance(20.0);
        assert_eq!(h.angles().1, -25.0);
        // never faster than 80°/s, however long
        let mut h = Head::new();
        h.go_to(Speed::MAX, -100.0, 0.0);
        let mut last = 0.0;
        for i in 1..=300 {
            h.advance(f64::from(i) * 0.01);
            let p = h.angles().0;
            assert!((p - last).abs() <= 0.8 + 1e-9, "{} °/s", (p - last) / 0.01);
            last = p;
        }
        assert_eq!(last, -100.0);
    }

    #[test]
    fn a_position_reply_lags_the_head() {
        let mut h = Head::new();
        h.drive(Speed::MAX, Direction::Right);
        h.advance(1.0);
        let now = h.angles().0;
        let told = h.reported().0;
        // 30 ms at 80°/s: 2.4° behind
        assert!((now - told - 2.4).abs() < 1e-6, "{now} {told}");
    }

    #[test]
    fn a_drive_completes_at_once_a_new_move_replaces_the_running_one() {
        let mut d = Device::new();
        d.receive(&Command::Absolute(Speed::new(1, 1), 880, 0).encode(1), 0.0);
        d.receive(&Command::Drive(Speed::MAX, Direction::Stop).encode(1), 0.1);
        // the second takes socket 2; the first completes, replaced; the drive completes
        assert_eq!(
            replies(&mut d, 0.1),
            vec![
                Reply::Ack(1),
                Reply::Ack(2),
                Reply::Completion(1),
                Reply::Completion(2)
            ]
        );
    }

    #[test]
    fn nonsense_gets_a_syntax_error_other_addresses_nothing_and_a_silent_unit_nothing() {
        let mut d = Device::new();
        d.receive(&[0x81, 0x01, 0x7E, 0x7E, 0xFF], 0.0);
        assert_eq!(
            replies(&mut d, 0.0),
            vec![Reply::Error(0, ErrorCode::Syntax)]
        );
        d.receive(&Command::Home.encode(3), 0.0);
        assert_eq!(replies(&mut d, 0.0), vec![]);
        d.receive(&Command::Cancel(1).encode(1), 0.0);
        assert_eq!(
            replies(&mut d, 0.0),
            vec![Reply::Error(1, ErrorCode::NoSocket)]
        );
        d.silent = true;
        d.receive(&Command::PositionInquiry.encode(1), 0.0);
        assert!(d.poll(0.0).is_empty());
    }

    #[test]
    fn address_set_and_if_clear_answer_as_the_unit_does() {
        let mut d = Device::new();
        d.receive(&Command::AddressSet.encode(8), 0.0);
        d.receive(&Command::IfClear.encode(8), 0.0);
        d.receive(&Command::IfClear.encode(1), 0.0);
        let out = d.poll(0.0);
        assert_eq!(
            out,
            vec![
                vec![0x88, 0x30, 0x02, 0xFF],
                vec![0x88, 0x01, 0x00, 0x01, 0xFF],
                vec![0x90, 0x50, 0xFF]
            ]
        );
    }
}
