//! The driver's policy, without I/O: what to write to the head next, what its replies mean,
//! when a request has waited too long, when the head counts as lost and when to try it
//! again, and the head's angles at any instant from its stamped position replies. Time is
//! passed in (seconds on the caller's monotonic clock); the serial loop feeds it bytes and
//! writes what it returns.
//!
//! VISCA allows one request in flight before its first reply (the ACK of a command, the
//! answer of an inquiry, or an error). The session keeps to that: one motion waits (a newer
//! one replaces it: only the latest target matters), and between motions it asks for the
//! position every `inquiry_period`.

use std::collections::VecDeque;

use crate::visca::{Command, ErrorCode, Reply, Splitter, evi_d30};

/// How the session talks to the head.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Config {
    /// The camera's address on the chain (1 for a lone unit).
    pub address: u8,
    /// How long a request waits for its first reply, s.
    pub reply_timeout_s: f64,
    /// Sends of a request before it counts as unanswered.
    pub tries: u32,
    /// Unanswered requests in a row after which the head is lost.
    pub lost_after: u32,
    /// How often a lost head is tried again, s.
    pub reconnect_s: f64,
    /// How often the position is asked for, s.
    pub inquiry_period_s: f64,
    /// How old a position reply is when it arrives (the unit's encoder read to the reply's
    /// last byte), s: its stamp is the arrival minus this.
    pub reply_lag_s: f64,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            address: 1,
            // a reply is 3–11 bytes at 9600 baud (≈ 1 ms a byte) plus the unit's own time
            reply_timeout_s: 0.2,
            tries: 2,
            lost_after: 3,
            reconnect_s: 1.0,
            inquiry_period_s: 0.033,
            reply_lag_s: 0.03,
        }
    }
}

/// The link to the head.
#[derive(Debug, Clone, PartialEq)]
pub enum Link {
    /// Numbering the chain and clearing the buffers.
    Starting,
    /// Answering.
    Ready,
    /// Not answering; why, and when it is tried again.
    Lost { why: String, retry_at: f64 },
}

/// What a reply told.
#[derive(Debug, Clone, PartialEq)]
pub enum Note {
    /// The head answers (again).
    Ready,
    /// A position, degrees, stamped (s).
    Position { at: f64, pan: f64, tilt: f64 },
    /// A motion finished.
    Completed(u8),
    /// The head refused a request.
    Refused { request: Vec<u8>, error: ErrorCode },
    /// The head stopped answering.
    Lost(String),
    /// A reply that answers nothing asked (a socket never used, a stray answer).
    Unexpected(Vec<u8>),
}

#[derive(Debug, Clone, PartialEq)]
struct InFlight {
    bytes: Vec<u8>,
    kind: Kind,
    sent_at: f64,
    sends: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    AddressSet,
    IfClear,
    Motion,
    Inquiry,
}

/// Counts of what happened, for the service's summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    pub sent: u64,
    pub resent: u64,
    pub unanswered: u64,
    pub refused: u64,
    pub unexpected: u64,
    pub positions: u64,
    pub lost: u64,
}

/// The session.
#[derive(Debug)]
pub struct Session {
    cfg: Config,
    link: Link,
    splitter: Splitter,
    in_flight: Option<InFlight>,
    motion: Option<Command>,
    /// Sockets holding a motion that has not completed.
    busy: Vec<u8>,
    next_inquiry: f64,
    /// The address set was answered (the IF clear comes next).
    numbered: bool,
    unanswered_in_a_row: u32,
    /// (stamp, pan °, tilt °), oldest first, the last few seconds.
    positions: VecDeque<(f64, f64, f64)>,
    pub counts: Counts,
}

/// Seconds of position history kept for [`Session::angles_at`].
const HISTORY_S: f64 = 5.0;

impl Session {
    /// A session that starts by numbering the chain at `now`.
    pub fn new(cfg: Config) -> Self {
        Self {
            cfg,
            link: Link::Starting,
            splitter: Splitter::default(),
            in_flight: None,
            motion: None,
            busy: Vec::new(),
            next_inquiry: 0.0,
            numbered: false,
            unanswered_in_a_row: 0,
            positions: VecDeque::new(),
            counts: Counts::default(),
        }
    }

    /// The link's state.
    pub fn link(&self) -> &Link {
        &self.link
    }

    /// Asks for a motion; it replaces a motion not yet sent.
    pub fn command(&mut self, c: Command) {
        self.motion = Some(c);
    }

    /// The packet to write now, if any.
    pub fn poll(&mut self, now: f64) -> (Option<Vec<u8>>, Vec<Note>) {
        let mut notes = Vec::new();
        if let Link::Lost { retry_at, .. } = &self.link {
            if now < *retry_at {
                return (None, notes);
            }
            self.link = Link::Starting;
            self.in_flight = None;
        }
        if let Some(f) = &mut self.in_flight {
            if now - f.sent_at < self.cfg.reply_timeout_s {
                return (None, notes);
            }
            // a newer motion waits: the stale one is not sent again (the newer replaces it)
            let superseded = f.kind == Kind::Motion && self.motion.is_some();
            if f.sends < self.cfg.tries && !superseded {
                f.sends += 1;
                f.sent_at = now;
                self.counts.resent += 1;
                return (Some(f.bytes.clone()), notes);
            }
            // unanswered: the request is dropped (a motion is asked again by the caller)
            let kind = f.kind;
            self.in_flight = None;
            self.counts.unanswered += 1;
            self.unanswered_in_a_row += 1;
            if self.unanswered_in_a_row >= self.cfg.lost_after
                || matches!(kind, Kind::AddressSet | Kind::IfClear)
            {
                let why = format!(
                    "no reply to {} requests in a row ({} tries of {:.0} ms each)",
                    self.unanswered_in_a_row,
                    self.cfg.tries,
                    self.cfg.reply_timeout_s * 1e3
                );
                self.lose(why.clone(), now);
                notes.push(Note::Lost(why));
                return (None, notes);
            }
        }
        let next = match self.link {
            Link::Starting if self.numbered => Some((Command::IfClear, Kind::IfClear)),
            Link::Starting => Some((Command::AddressSet, Kind::AddressSet)),
            Link::Lost { .. } => None,
            Link::Ready => {
                if let Some(m) = self.motion.take() {
                    Some((m, Kind::Motion))
                } else if now >= self.next_inquiry {
                    self.next_inquiry = now + self.cfg.inquiry_period_s;
                    Some((Command::PositionInquiry, Kind::Inquiry))
                } else {
                    None
                }
            }
        };
        let Some((c, kind)) = next else {
            return (None, notes);
        };
        let bytes = c.encode(if kind == Kind::AddressSet {
            8
        } else {
            self.cfg.address
        });
        self.counts.sent += 1;
        self.in_flight = Some(InFlight {
            bytes: bytes.clone(),
            kind,
            sent_at: now,
            sends: 1,
        });
        (Some(bytes), notes)
    }

    fn lose(&mut self, why: String, now: f64) {
        self.counts.lost += 1;
        self.busy.clear();
        self.numbered = false;
        self.link = Link::Lost {
            why,
            retry_at: now + self.cfg.reconnect_s,
        };
    }

    /// The head's device went away (the port closed): lost until the reconnect.
    pub fn on_disconnect(&mut self, why: &str, now: f64) -> Note {
        self.in_flight = None;
        self.lose(why.to_string(), now);
        Note::Lost(why.to_string())
    }

    /// Bytes read from the head at `now`.
    pub fn on_bytes(&mut self, bytes: &[u8], now: f64) -> Vec<Note> {
        let mut packets = Vec::new();
        self.splitter.feed(bytes, |p| packets.push(p.to_vec()));
        let mut notes = Vec::new();
        for p in packets {
            self.on_packet(&p, now, &mut notes);
        }
        notes
    }

    fn answered(&mut self) {
        self.in_flight = None;
        self.unanswered_in_a_row = 0;
    }

    fn on_packet(&mut self, p: &[u8], now: f64, notes: &mut Vec<Note>) {
        let kind = self.in_flight.as_ref().map(|f| f.kind);
        let reply = match Reply::decode(p) {
            Ok((addr, r)) if addr == self.cfg.address || addr == 8 => r,
            _ => {
                self.counts.unexpected += 1;
                notes.push(Note::Unexpected(p.to_vec()));
                return;
            }
        };
        match (reply, kind) {
            (Reply::AddressSet(_), Some(Kind::AddressSet)) => {
                // numbered: the buffers are cleared next
                self.answered();
                self.numbered = true;
            }
            (Reply::Completion(0), Some(Kind::IfClear)) => {
                self.answered();
                self.busy.clear();
                self.link = Link::Ready;
                notes.push(Note::Ready);
            }
            (Reply::Ack(z), Some(Kind::Motion)) => {
                self.answered();
                if !self.busy.contains(&z) {
                    self.busy.push(z);
                }
            }
            (Reply::Completion(z), _) if self.busy.contains(&z) => {
                self.busy.retain(|s| *s != z);
                notes.push(Note::Completed(z));
            }
            // a motion the head completes at once (a drive) may complete before its ACK
            // is seen: nothing to track
            (Reply::Completion(z), Some(Kind::Motion)) if z != 0 => {
                notes.push(Note::Completed(z));
            }
            (Reply::Position(p, t), Some(Kind::Inquiry)) => {
                self.answered();
                let at = now - self.cfg.reply_lag_s;
                let (pan, tilt) = (evi_d30::pan_deg(p), evi_d30::tilt_deg(t));
                self.positions.push_back((at, pan, tilt));
                while self
                    .positions
                    .front()
                    .is_some_and(|(t0, _, _)| *t0 < at - HISTORY_S)
                {
                    self.positions.pop_front();
                }
                self.counts.positions += 1;
                notes.push(Note::Position { at, pan, tilt });
            }
            // an error in a socket holding a motion ends that motion, not the request in
            // flight
            (Reply::Error(z, e), _) if z != 0 && self.busy.contains(&z) => {
                self.busy.retain(|s| *s != z);
                self.counts.refused += 1;
                notes.push(Note::Refused {
                    request: Vec::new(),
                    error: e,
                });
            }
            (Reply::Error(_, e), Some(_)) => {
                let request = self.in_flight.take().map(|f| f.bytes).unwrap_or_default();
                self.unanswered_in_a_row = 0;
                self.counts.refused += 1;
                notes.push(Note::Refused { request, error: e });
            }
            (Reply::IfClearEcho, _) => {}
            _ => {
                self.counts.unexpected += 1;
                notes.push(Note::Unexpected(p.to_vec()));
            }
        }
    }

    /// The head's angles at `t` (s, the caller's clock), degrees: interpolated between the
    /// stamped position replies either side, `None` outside them (a frame's angles are
    /// measured, never guessed ahead).
    pub fn angles_at(&self, t: f64) -> Option<(f64, f64)> {
        let i = self.positions.iter().position(|(at, _, _)| *at >= t)?;
        let (t1, p1, q1) = self.positions[i];
        if i == 0 {
            return (t1 == t).then_some((p1, q1));
        }
        let (t0, p0, q0) = self.positions[i - 1];
        let w = if t1 > t0 { (t - t0) / (t1 - t0) } else { 1.0 };
        Some((p0 + w * (p1 - p0), q0 + w * (q1 - q0)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::Device;
    use crate::visca::Speed;

    /// Runs session and device together for `secs` in 1 ms steps (the line delivers in the
    /// same step); returns every note.
    fn run(s: &mut Session, d: &mut Device, t0: f64, secs: f64) -> Vec<Note> {
        let mut notes = Vec::new();
        let mut t = t0;
        while t < t0 + secs {
            let (out, n) = s.poll(t);
            notes.extend(n);
            if let Some(p) = out {
                d.receive(&p, t);
            }
            for p in d.poll(t) {
                notes.extend(s.on_bytes(&p, t));
            }
            t += 0.001;
        }
        notes
    }

    #[test]
    fn it_numbers_the_head_clears_it_and_then_follows_its_position() {
        let mut s = Session::new(Config::default());
        let mut d = Device::new();
        let notes = run(&mut s, &mut d, 0.0, 0.5);
        assert_eq!(s.link(), &Link::Ready);
        assert_eq!(notes.first(), Some(&Note::Ready));
        // about one position every 33 ms
        assert!((12..=16).contains(&s.counts.positions), "{:?}", s.counts);
        assert_eq!(s.counts.unexpected, 0);
        // a move, then the measured angles follow the head
        s.command(Command::Absolute(Speed::MAX, evi_d30::pan_units(30.0), 0));
        let notes = run(&mut s, &mut d, 0.5, 1.5);
        assert!(
            notes.iter().any(|n| matches!(n, Note::Completed(1))),
            "{notes:?}"
        );
        let (p, _) = s.angles_at(1.9).unwrap();
        assert!((p - 30.0).abs() < 0.2, "{p}");
        // mid-move, the interpolated angle is the head's at that instant, within the
        // encoder quantum and the interpolation
        s.command(Command::Absolute(Speed::MAX, evi_d30::pan_units(-30.0), 0));
        let mut t = 2.0;
        let mut worst: f64 = 0.0;
        let mut truth = Vec::new();
        while t < 2.8 {
            run(&mut s, &mut d, t, 0.01);
            t += 0.01;
            truth.push((t, d.head.angles().0));
        }
        let mut compared = 0;
        for (at, p) in truth.iter().take(truth.len() - 10) {
            if let Some((q, _)) = s.angles_at(*at - 0.001) {
                worst = worst.max((q - p).abs());
                compared += 1;
            }
        }
        assert!(
            compared > 50,
            "only {compared} instants had measured angles"
        );
        // 80°/s: 33 ms between replies is 2.6°; linear interpolation is far closer
        assert!(worst < 1.0, "worst {worst}°");
    }

    #[test]
    fn a_silent_head_is_retried_lost_and_found_again() {
        let cfg = Config::default();
        let mut s = Session::new(cfg);
        let mut d = Device::new();
        run(&mut s, &mut d, 0.0, 0.3);
        assert_eq!(s.link(), &Link::Ready);
        d.silent = true;
        let notes = run(&mut s, &mut d, 0.3, 2.0);
        let lost: Vec<&Note> = notes
            .iter()
            .filter(|n| matches!(n, Note::Lost(_)))
            .collect();
        assert_eq!(lost.len(), 1, "{notes:?}");
        assert!(matches!(s.link(), Link::Lost { .. }));
        assert!(s.counts.resent >= 3, "{:?}", s.counts);
        // it comes back: after the reconnect period the session finds it
        d.silent = false;
        let notes = run(&mut s, &mut d, 2.3, 2.0);
        assert!(notes.contains(&Note::Ready), "{notes:?}");
        assert_eq!(s.link(), &Link::Ready);
    }

    #[test]
    fn refusals_stray_replies_and_a_pulled_cable_are_named() {
        let mut s = Session::new(Config::default());
        let mut d = Device::new();
        run(&mut s, &mut d, 0.0, 0.3);
        // a completion for a socket never used, a reply from another camera, noise
        let mut notes = s.on_bytes(&Reply::Completion(2).encode(1), 0.31);
        notes.extend(s.on_bytes(&Reply::Ack(1).encode(3), 0.31));
        notes.extend(s.on_bytes(&[0x00, 0x13, 0x90, 0x7F, 0xFF], 0.31));
        assert_eq!(
            notes
                .iter()
                .filter(|n| matches!(n, Note::Unexpected(_)))
                .count(),
            3,
            "{notes:?}"
        );
        // a refusal ends the request and says which
        let (out, _) = loop {
            let r = s.poll(0.4);
            if r.0.is_some() {
                break r;
            }
            s.in_flight = None;
        };
        let sent = out.unwrap();
        let notes = s.on_bytes(&Reply::Error(0, ErrorCode::NotExecutable).encode(1), 0.41);
        assert_eq!(
            notes,
            vec![Note::Refused {
                request: sent,
                error: ErrorCode::NotExecutable
            }]
        );
        // the port went away mid-flight
        let n = s.on_disconnect("/dev/ttyUSB0 closed", 0.5);
        assert_eq!(n, Note::Lost("/dev/ttyUSB0 closed".into()));
        assert!(s.poll(0.6).0.is_none(), "nothing is written to a lost head");
    }

    #[test]
    fn an_error_in_a_motions_socket_ends_that_motion_not_the_inquiry_in_flight() {
        let mut s = Session::new(Config::default());
        let mut d = Device::new();
        run(&mut s, &mut d, 0.0, 0.3);
        s.busy.push(1);
        // an inquiry goes out
        s.in_flight = None;
        s.next_inquiry = 0.0;
        let (out, _) = s.poll(0.4);
        assert_eq!(out, Some(Command::PositionInquiry.encode(1)));
        let notes = s.on_bytes(&Reply::Error(1, ErrorCode::Cancelled).encode(1), 0.41);
        assert!(
            matches!(
                notes[..],
                [Note::Refused {
                    error: ErrorCode::Cancelled,
                    ..
                }]
            ),
            "{notes:?}"
        );
        assert!(s.busy.is_empty());
        // the inquiry's answer is still its answer
        let notes = s.on_bytes(&Reply::Position(88, 0).encode(1), 0.42);
        assert!(matches!(notes[..], [Note::Position { .. }]), "{notes:?}");
        assert_eq!(s.counts.unexpected, 0);
    }

    #[test]
    fn a_timed_out_motion_is_not_sent_again_when_a_newer_one_waits() {
        let mut s = Session::new(Config::default());
        let mut d = Device::new();
        run(&mut s, &mut d, 0.0, 0.3);
        s.in_flight = None;
        s.command(Command::Home);
        let (out, _) = s.poll(0.5);
        assert_eq!(out, Some(Command::Home.encode(1)));
        s.command(Command::Reset);
        // the Home is unanswered past the timeout: the Reset goes, not the Home again
        let (out, _) = s.poll(0.8);
        assert_eq!(
            out,
            Some(Command::Reset.encode(1)),
            "the stale motion is resent"
        );
        assert_eq!(s.counts.resent, 0);
    }

    #[test]
    fn angles_are_measured_never_guessed() {
        let mut s = Session::new(Config::default());
        s.positions.extend([(1.0, 10.0, 1.0), (1.1, 20.0, 2.0)]);
        assert_eq!(s.angles_at(1.05), Some((15.0, 1.5)));
        assert_eq!(s.angles_at(1.0), Some((10.0, 1.0)));
        assert_eq!(s.angles_at(0.9), None);
        assert_eq!(s.angles_at(1.2), None);
    }
}
