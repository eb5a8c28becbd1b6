//! One direction of a topic carried between hosts: what the receiving side makes of the
//! sequence numbers it gets — duplicates, reordering, loss, a sender that restarted — and
//! whether the link is up.
//!
//! The topics a bridge carries (blob lists, heartbeats, status) are latest-wins: a message
//! older than one already delivered is of no use, so it is dropped as late rather than
//! delivered out of order. Every number the peer sent up to the newest received ends in
//! exactly one count: delivered, late, lost (skipped, never received), or before-first (sent
//! before the first one received); duplicates are counted apart. So a run's counts add up.
//!
//! Each sender stamps a session (a number it draws at start) beside its sequence number;
//! a new session is a restarted sender, and its numbers start again without counting the
//! jump as loss. Pure: the time is passed in.

/// The link's settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkConfig {
    /// Silence (ns) after which the link is down.
    pub down_after_ns: u64,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            down_after_ns: 500_000_000,
        }
    }
}

/// What to do with a received message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Newer than anything delivered: deliver it.
    Deliver,
    /// The same number again.
    Duplicate,
    /// Older than one already delivered.
    Late,
    /// Of a session the sender has left (a newer one came since): a replay, or a message
    /// of the sender's earlier life, never delivered.
    Replayed,
}

/// A change of the link's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transition {
    /// A message came after silence (or the first one).
    Up,
    /// Nothing came for [`LinkConfig::down_after_ns`].
    Down,
}

/// The link's counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct LinkCounts {
    pub received: u64,
    pub delivered: u64,
    pub duplicates: u64,
    pub late: u64,
    /// Numbers skipped and not (yet) received.
    pub lost: u64,
    /// Numbers a session had sent before its first one received here (sent before this
    /// side listened, or lost on the way): known to exist, never seen.
    pub before_first: u64,
    /// Sessions after the first (restarted senders).
    pub restarts: u64,
    /// Times the link went down.
    pub downs: u64,
    /// Messages of a session a newer one had replaced ([`Verdict::Replayed`]).
    #[serde(default)]
    pub replayed: u64,
}

/// One receiving end.
#[derive(Debug, Clone)]
pub struct Link {
    cfg: LinkConfig,
    session: Option<u64>,
    /// The newest number delivered in the session.
    newest: Option<u64>,
    /// The session's first number received (those below it were never counted as lost).
    first: u64,
    /// Numbers below `newest` that were skipped, not yet received (bounded: the oldest are
    /// given up on and stay lost).
    missing: std::collections::BTreeSet<u64>,
    last_heard_ns: Option<u64>,
    up: bool,
    counts: LinkCounts,
    /// Sessions replaced by a newer one, the newest last (bounded).
    retired: std::collections::VecDeque<u64>,
}

/// Replaced sessions remembered, per link.
const RETIRED_KEPT: usize = 64;

/// Skipped numbers remembered, per link, so a late arrival is told from a duplicate.
const MISSING_KEPT: usize = 4096;

impl Link {
    pub fn new(cfg: LinkConfig) -> Self {
        Self {
            cfg,
            session: None,
            newest: None,
            first: 0,
            missing: Default::default(),
            last_heard_ns: None,
            up: false,
            counts: LinkCounts::default(),
            retired: Default::default(),
        }
    }

    /// The counts so far.
    pub fn counts(&self) -> LinkCounts {
        self.counts
    }

    /// Whether the link is up.
    pub fn is_up(&self) -> bool {
        self.up
    }

    /// A message `seq` of sender session `session` arrived at `now_ns`; the verdict, and
    /// the transition it made (up, after silence).
    pub fn receive(
        &mut self,
        session: u64,
        seq: u64,
        now_ns: u64,
    ) -> (Verdict, Option<Transition>) {
        self.counts.received += 1;
        self.last_heard_ns = Some(now_ns);
        let transition = (!self.up).then(|| {
            self.up = true;
            Transition::Up
        });
        if self.retired.contains(&session) {
            self.counts.replayed += 1;
            return (Verdict::Replayed, transition);
        }
        if self.session != Some(session) {
            if let Some(old) = self.session {
                self.counts.restarts += 1;
                self.retired.push_back(old);
                if self.retired.len() > RETIRED_KEPT {
                    self.retired.pop_front();
                }
            }
            self.session = Some(session);
            self.newest = None;
            self.first = seq;
            self.counts.before_first += seq;
            self.missing.clear();
        }
        let verdict = match self.newest {
            None => Verdict::Deliver,
            Some(n) if seq > n => {
                for s in n + 1..seq {
                    self.missing.insert(s);
                    if self.missing.len() > MISSING_KEPT {
                        self.missing.pop_first();
                    }
                }
                self.counts.lost += seq - n - 1;
                Verdict::Deliver
            }
            Some(n) if seq == n => Verdict::Duplicate,
            Some(_) => {
                if self.missing.remove(&seq) {
                    // it came after all: late, not lost
                    self.counts.lost -= 1;
                    Verdict::Late
                } else if seq < self.first {
                    // sent before the first one received: never counted, late all the same
                    Verdict::Late
                } else {
                    Verdict::Duplicate
                }
            }
        };
        match verdict {
            Verdict::Deliver => {
                self.newest = Some(seq);
                self.counts.delivered += 1;
            }
            Verdict::Duplicate => self.counts.duplicates += 1,
            Verdict::Late => self.counts.late += 1,
            Verdict::Replayed => {}
        }
        (verdict, transition)
    }

    /// Checks the silence at `now_ns`: `Down` once, when the link has been silent too long.
    pub fn poll(&mut self, now_ns: u64) -> Option<Transition> {
        let heard = self.last_heard_ns?;
        if self.up && now_ns.saturating_sub(heard) > self.cfg.down_after_ns {
            self.up = false;
            self.counts.downs += 1;
            return Some(Transition::Down);
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn link() -> Link {
        Link::new(LinkConfig::default())
    }

    #[test]
    fn in_order_messages_are_delivered_and_the_link_comes_up_once() {
        let mut l = link();
        assert_eq!(
            l.receive(1, 0, 10),
            (Verdict::Deliver, Some(Transition::Up))
        );
        for s in 1..10 {
            assert_eq!(l.receive(1, s, 10 + s), (Verdict::Deliver, None));
        }
        assert_eq!(l.counts().delivered, 10);
        assert_eq!(l.counts().lost, 0);
    }

    #[test]
    fn duplicates_late_and_lost_are_told_apart() {
        let mut l = link();
        l.receive(7, 0, 0);
        l.receive(7, 1, 0);
        assert_eq!(l.receive(7, 1, 0).0, Verdict::Duplicate);
        assert_eq!(l.receive(7, 5, 0).0, Verdict::Deliver);
        assert_eq!(l.counts().lost, 3);
        // 3 comes after 5: late, and no longer lost
        assert_eq!(l.receive(7, 3, 0).0, Verdict::Late);
        assert_eq!(l.counts().lost, 2);
        // 3 again: a duplicate of a late one
        assert_eq!(l.receive(7, 3, 0).0, Verdict::Duplicate);
        let c = l.counts();
        assert_eq!(
            (c.received, c.delivered, c.duplicates, c.late, c.lost),
            (6, 3, 2, 1, 2)
        );
    }

    #[test]
    fn numbers_sent_before_the_first_received_are_counted_apart() {
        let mut l = link();
        l.receive(3, 10, 0);
        l.receive(3, 11, 0);
        let c = l.counts();
        assert_eq!((c.before_first, c.lost, c.delivered), (10, 0, 2));
        assert_eq!(c.delivered + c.lost + c.late + c.before_first, 12);
    }

    #[test]
    fn a_restarted_sender_starts_again_without_loss() {
        let mut l = link();
        for s in 0..100 {
            l.receive(1, s, 0);
        }
        assert_eq!(l.receive(2, 0, 0).0, Verdict::Deliver);
        assert_eq!(l.receive(2, 1, 0).0, Verdict::Deliver);
        let c = l.counts();
        assert_eq!((c.restarts, c.lost, c.delivered), (1, 0, 102));
    }

    #[test]
    fn a_replaced_session_is_refused_as_a_replay() {
        let mut l = link();
        for s in 0..10 {
            l.receive(1, s, 0);
        }
        l.receive(2, 0, 0);
        // the old session again, even with numbers it never sent: refused, nothing moved
        assert_eq!(l.receive(1, 10, 0).0, Verdict::Replayed);
        assert_eq!(l.receive(1, 5, 0).0, Verdict::Replayed);
        assert_eq!(l.receive(2, 1, 0).0, Verdict::Deliver);
        let c = l.counts();
        assert_eq!((c.replayed, c.restarts, c.delivered, c.lost), (2, 1, 12, 0));
        // a third session retires the second
        l.receive(3, 0, 0);
        assert_eq!(l.receive(2, 2, 0).0, Verdict::Replayed);
    }

    #[test]
    fn silence_takes_the_link_down_once_and_a_message_brings_it_back() {
        let mut l = link();
        assert_eq!(
            l.poll(1_000_000_000),
            None,
            "never heard: not down, just not up"
        );
        l.receive(1, 0, 0);
        assert_eq!(l.poll(400_000_000), None);
        assert_eq!(l.poll(600_000_000), Some(Transition::Down));
        assert_eq!(l.poll(700_000_000), None);
        assert!(!l.is_up());
        // the link returns: numbers skipped meanwhile are lost, delivery goes on
        assert_eq!(
            l.receive(1, 60, 2_000_000_000),
            (Verdict::Deliver, Some(Transition::Up))
        );
        assert_eq!(l.counts().lost, 59);
        assert_eq!(l.counts().downs, 1);
    }

    #[test]
    fn over_a_lossy_reordering_duplicating_channel_every_message_is_counted_once() {
        // a deterministic channel: each message dropped (1 in 7), duplicated (1 in 11), or
        // held back behind up to 3 later ones
        let sent = 5_000u64;
        let mut wire: Vec<u64> = Vec::new();
        for s in 0..sent {
            let h = s.wrapping_mul(2654435761) % 1000;
            if s > 0 && h % 7 == 0 {
                continue;
            }
            wire.push(s);
            if h % 11 == 0 {
                wire.push(s);
            }
        }
        for i in (1..wire.len().saturating_sub(3)).step_by(5) {
            wire.swap(i, i + 3);
        }
        let mut l = link();
        for s in &wire {
            l.receive(9, *s, 0);
        }
        let c = l.counts();
        assert_eq!(c.before_first, 0);
        assert_eq!(c.received, wire.len() as u64);
        assert_eq!(c.received, c.delivered + c.duplicates + c.late);
        // every number sent, up to the newest, is delivered, late or lost
        let newest = *wire.iter().max().unwrap();
        assert_eq!(c.delivered + c.late + c.lost, newest + 1);
        let dropped = (0..=newest).filter(|s| !wire.contains(s)).count() as u64;
        assert_eq!(c.lost, dropped);
    }
}
