//! A controller's failover at the transmitter: the switch to a promoted standby's generation,
//! asked for until the transmitter's status says it flies that generation. No I/O: the
//! driver feeds it the status and the newest command seqs, with the time.
//!
//! The switch names the frame after the newest one the dead generation sent (it cannot have
//! been forwarded a later one), so that no frame gets two commands; the transmitter forwards
//! the standby's command for that frame at once if it is already in. A refusal (the frame was
//! forwarded after all: a command in flight when the active died) is answered by the next
//! frame; an unanswered request is sent again every [`RESEND`].

use std::time::{Duration, Instant};

use dualcam_ipc::{ControlOp, TransmitterControl, TransmitterStatus};

/// An unanswered request is sent again after this long.
pub const RESEND: Duration = Duration::from_millis(20);
/// A failover the transmitter has not taken by then is given up (and said).
pub const GIVE_UP: Duration = Duration::from_secs(2);

/// One failover in progress.
#[derive(Debug, Clone)]
pub struct Failover {
    pub service: usize,
    pub generation: u32,
    pub from_seq: u64,
    pub request_id: u64,
    pub started: Instant,
    sent: Option<Instant>,
    /// Requests sent (resends included).
    pub requests: u32,
}

/// What the driver must do next.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// Nothing now.
    Wait,
    /// Send this on the transmitter's control channel.
    Send(TransmitterControl),
    /// The transmitter flies the generation; after this long.
    Done(Duration),
    /// The transmitter never took it.
    GiveUp(String),
}

impl Failover {
    /// The switch to `generation`, from the frame after `dead_newest` (the newest seq the
    /// dead generation sent, if any); `request_id` is the first request's (odd, never 0).
    pub fn new(
        service: usize,
        generation: u32,
        dead_newest: Option<u64>,
        request_id: u64,
        now: Instant,
    ) -> Self {
        Self {
            service,
            generation,
            from_seq: dead_newest.map_or(0, |s| s + 1),
            request_id: request_id | 1,
            started: now,
            sent: None,
            requests: 0,
        }
    }

    fn request(&mut self, now: Instant) -> Step {
        self.sent = Some(now);
        self.requests += 1;
        Step::Send(TransmitterControl {
            request_id: self.request_id,
            op: ControlOp::SwitchAt as u8,
            generation: self.generation,
            from_seq: self.from_seq,
        })
    }

    /// The next step at `now`, given the transmitter's latest status and the newest command
    /// seq seen of any generation.
    pub fn poll(&mut self, now: Instant, st: Option<&TransmitterStatus>, newest_seq: u64) -> Step {
        if let Some(st) = st
            && st.active_generation == self.generation
        {
            return Step::Done(now.duration_since(self.started));
        }
        if now.duration_since(self.started) > GIVE_UP {
            return Step::GiveUp(format!(
                "the transmitter did not switch to generation {} within {} ms ({} requests; last status: active {}, last request {} refused {})",
                self.generation,
                GIVE_UP.as_millis(),
                self.requests,
                st.map_or(0, |s| s.active_generation),
                st.map_or(0, |s| s.last_request_id),
                st.map_or(0, |s| s.last_request_refused),
            ));
        }
        let Some(sent) = self.sent else {
            return self.request(now);
        };
        if let Some(st) = st
            && st.last_request_id == self.request_id
        {
            if st.last_request_refused == 1 {
                // the named frame was forwarded after all: the next one, as a new request
                self.from_seq = self.from_seq.max(st.last_seq).max(newest_seq) + 1;
                self.request_id = self.request_id.wrapping_add(2) | 1;
                return self.request(now);
            }
            // accepted and pending: the standby's command for the frame takes it
            return Step::Wait;
        }
        if now.duration_since(sent) >= RESEND {
            return self.request(now);
        }
        Step::Wait
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn status(active: u32, id: u64, refused: bool, last_seq: u64) -> TransmitterStatus {
        TransmitterStatus {
            active_generation: active,
            last_request_id: id,
            last_request_refused: u8::from(refused),
            last_seq,
            ..Default::default()
        }
    }

    fn sent(step: Step) -> TransmitterControl {
        match step {
            Step::Send(c) => c,
            other => panic!("expected a request, got {other:?}"),
        }
    }

    #[test]
    fn the_switch_names_the_frame_after_the_dead_ones_newest_and_ends_when_taken() {
        let t0 = Instant::now();
        let mut f = Failover::new(0, 3, Some(41), 10, t0);
        let c = sent(f.poll(t0, Some(&status(1, 0, false, 41)), 42));
        assert_eq!(
            (c.generation, c.from_seq, c.op),
            (3, 42, ControlOp::SwitchAt as u8)
        );
        assert_eq!(c.request_id % 2, 1);
        // acknowledged and pending: nothing to resend
        let st = status(1, c.request_id, false, 41);
        assert_eq!(f.poll(t0 + RESEND * 3, Some(&st), 42), Step::Wait);
        // the standby's command flew: done
        let st = status(3, c.request_id, false, 42);
        assert_eq!(
            f.poll(t0 + 5 * Duration::from_millis(1), Some(&st), 42),
            Step::Done(Duration::from_millis(5))
        );
    }

    #[test]
    fn an_unanswered_request_is_resent_and_a_refused_one_names_a_later_frame() {
        let t0 = Instant::now();
        let mut f = Failover::new(0, 2, Some(9), 4, t0);
        let first = sent(f.poll(t0, None, 9));
        assert_eq!(f.poll(t0 + Duration::from_millis(5), None, 9), Step::Wait);
        let again = sent(f.poll(t0 + RESEND, None, 9));
        assert_eq!(again, first, "the same request, sent again");
        // refused: frame 10 was forwarded (a command in flight when the active died)
        let st = status(1, first.request_id, true, 10);
        let next = sent(f.poll(t0 + RESEND * 2, Some(&st), 10));
        assert_eq!(next.from_seq, 11);
        assert_ne!(next.request_id, first.request_id);
        assert_eq!(f.requests, 3);
    }

    #[test]
    fn a_transmitter_that_never_switches_is_given_up_and_said() {
        let t0 = Instant::now();
        let mut f = Failover::new(0, 2, None, 1, t0);
        assert_eq!(sent(f.poll(t0, None, 0)).from_seq, 0);
        match f.poll(t0 + GIVE_UP + RESEND, Some(&status(1, 0, false, 5)), 5) {
            Step::GiveUp(m) => assert!(m.contains("generation 2"), "{m}"),
            other => panic!("{other:?}"),
        }
    }
}
