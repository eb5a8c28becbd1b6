//! The flight recorder's ring (`dualcam up --ring S`): the last S seconds of every topic
//! kept in memory, bounded in bytes too, and written out as an MCAP of its own when a
//! trigger fires, with S seconds after the trigger as well. No I/O here: the writer thread
//! feeds it the items and the event lines with their times and asks what to write when.
//!
//! Triggers ([`trigger_of_event`], [`Saver`]): a supervisor's event that is worth keeping
//! (a restart, a hang, a stall, a standby promoted, a swap aborted or rolled back, the
//! vehicle down, the firmware rebooted, a restart budget given up), the transmitter entering
//! its failsafe (from its status), and a save asked for by hand (`dualcam record save`). A
//! trigger while a save is pending joins it: the file then ends S seconds after the last
//! one, at most [`MAX_AFTER_TRIGGERS`] triggers later, and is named by the first.

use std::collections::VecDeque;

/// The triggers a pending save takes in before it is written anyway.
pub const MAX_AFTER_TRIGGERS: usize = 8;

/// The ring: items in time order, the oldest dropped past the span or the byte budget.
#[derive(Debug)]
pub struct Ring<T> {
    span_ns: u64,
    max_bytes: usize,
    items: VecDeque<(u64, usize, T)>,
    bytes: usize,
    /// Items dropped for the byte budget before their span was over.
    pub dropped_for_bytes: u64,
}

impl<T> Ring<T> {
    /// A ring of `span_ns` and at most `max_bytes` of items.
    pub fn new(span_ns: u64, max_bytes: usize) -> Self {
        Self {
            span_ns,
            max_bytes,
            items: VecDeque::new(),
            bytes: 0,
            dropped_for_bytes: 0,
        }
    }

    /// Adds `item` of `bytes` at `t_ns` (times never go back: an older one is kept at the
    /// newest time), dropping what is older than the span before `t_ns` or over the budget.
    /// The items of a save in progress are not dropped for their age: `keep_from_ns`.
    pub fn push(&mut self, t_ns: u64, bytes: usize, item: T, keep_from_ns: Option<u64>) {
        let t = self.items.back().map_or(t_ns, |b| b.0.max(t_ns));
        self.items.push_back((t, bytes, item));
        self.bytes += bytes;
        let horizon = t.saturating_sub(self.span_ns);
        let horizon = keep_from_ns.map_or(horizon, |k| horizon.min(k));
        while let Some(front) = self.items.front() {
            let over_bytes = self.bytes > self.max_bytes && self.items.len() > 1;
            if front.0 >= horizon && !over_bytes {
                break;
            }
            if front.0 >= horizon {
                self.dropped_for_bytes += 1;
            }
            let (_, b, _) = self.items.pop_front().expect("a front item");
            self.bytes -= b;
        }
    }

    /// Every item from `from_ns` on, in time order; they stay in the ring (a later save
    /// may want its seconds before as well).
    pub fn from(&self, from_ns: u64) -> impl Iterator<Item = (u64, &T)> {
        let split = self.items.partition_point(|i| i.0 < from_ns);
        self.items.range(split..).map(|(t, _, i)| (*t, i))
    }

    /// Items held.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether it holds nothing.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.bytes
    }

    /// The span of time it holds, ns.
    pub fn held_ns(&self) -> u64 {
        match (self.items.front(), self.items.back()) {
            (Some(a), Some(b)) => b.0 - a.0,
            _ => 0,
        }
    }
}

/// The trigger an event line of the supervisor's log names, if it is one.
pub fn trigger_of_event(line: &str) -> Option<String> {
    let v: serde_json::Value = serde_json::from_str(line).ok()?;
    let kind = v["event"].as_str()?;
    let service = v["service"].as_str();
    let named = |what: &str| match service {
        Some(s) => format!("{what}-{s}"),
        None => what.to_string(),
    };
    match kind {
        "restart" | "hung" | "stalled" | "promoted" | "give_up" => Some(named(kind)),
        "vehicle_down" | "firmware_rebooted" => Some(kind.replace('_', "-")),
        "swap" => match v["phase"].as_str()? {
            "aborted" => Some(named("swap-aborted")),
            "rolled_back" => Some(named("swap-rolled-back")),
            _ => None,
        },
        _ => None,
    }
}

/// Whether an event line is the set's own stop (`dualcam stop`, a duration, a signal).
pub fn is_stop(line: &str) -> bool {
    serde_json::from_str::<serde_json::Value>(line).is_ok_and(|v| v["event"] == "stop")
}

/// A save to write: the trigger's name, and the items from `from_ns` to `until_ns`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Save {
    pub trigger: String,
    pub at_ns: u64,
    pub from_ns: u64,
    pub until_ns: u64,
    /// The triggers it took in (the first included).
    pub triggers: usize,
}

/// When to write: idle, or a save pending until its after-time is over.
#[derive(Debug, Clone)]
pub struct Saver {
    span_ns: u64,
    after_ns: u64,
    pending: Option<Save>,
    /// The set is stopping on purpose: its controllers stop and the failsafe lands the
    /// vehicle, which is no moment to keep.
    closed: bool,
    /// Saves written so far.
    pub written: u64,
}

impl Saver {
    /// Saves of `span_ns` before the trigger and `after_ns` after.
    pub fn new(span_ns: u64, after_ns: u64) -> Self {
        Self {
            span_ns,
            after_ns,
            pending: None,
            closed: false,
            written: 0,
        }
    }

    /// The set stops on purpose (its `stop` event): later triggers are not saves; a
    /// pending save is still written.
    pub fn close(&mut self) {
        self.closed = true;
    }

    /// A trigger at `t_ns`.
    pub fn trigger(&mut self, name: &str, t_ns: u64) {
        if self.closed {
            return;
        }
        match &mut self.pending {
            Some(p) if p.triggers < MAX_AFTER_TRIGGERS => {
                p.until_ns = p.until_ns.max(t_ns + self.after_ns);
                p.triggers += 1;
            }
            Some(_) => {}
            None => {
                self.pending = Some(Save {
                    trigger: name.to_string(),
                    at_ns: t_ns,
                    from_ns: t_ns.saturating_sub(self.span_ns),
                    until_ns: t_ns + self.after_ns,
                    triggers: 1,
                })
            }
        }
    }

    /// The oldest time a pending save still needs kept in the ring.
    pub fn keep_from(&self) -> Option<u64> {
        self.pending.as_ref().map(|p| p.from_ns)
    }

    /// The save due at `t_ns` (its after-time over), or at the end (`closing`: whatever
    /// is pending is written with what there is).
    pub fn due(&mut self, t_ns: u64, closing: bool) -> Option<Save> {
        if self
            .pending
            .as_ref()
            .is_some_and(|p| closing || t_ns >= p.until_ns)
        {
            self.written += 1;
            return self.pending.take();
        }
        None
    }
}

/// A file name for a save: `ring-<n>-<trigger>.mcap`, the trigger made safe for a path.
pub fn file_name(n: u64, trigger: &str) -> String {
    format!("ring-{n:03}-{}.mcap", safe_name(trigger))
}

/// A trigger's name as a file name may carry it: letters, digits and `-`, the rest `_`,
/// at most 64 characters.
pub fn safe_name(trigger: &str) -> String {
    trigger
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .take(64)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    #[test]
    fn the_ring_keeps_its_span_and_its_byte_budget() {
        let mut r = Ring::new(2 * S, 1000);
        for k in 0..50u64 {
            r.push(k * S / 10, 10, k, None);
        }
        // 2 s at 10 a second: the newest 21 (0.1 s steps, both ends)
        assert_eq!(r.len(), 21);
        assert_eq!(r.held_ns(), 2 * S);
        assert_eq!(r.bytes(), 210);
        // the budget: 100-byte items, 1000 bytes at most
        for k in 50..60u64 {
            r.push(k * S / 10, 100, k, None);
        }
        assert!(r.bytes() <= 1000, "{}", r.bytes());
        assert!(r.dropped_for_bytes > 0);
        // a time that goes back is kept at the newest
        r.push(0, 1, 99, None);
        assert_eq!(r.from(59 * S / 10).count(), 2);
    }

    #[test]
    fn a_pending_save_keeps_what_it_needs_past_the_span() {
        let mut r = Ring::new(S, usize::MAX);
        for k in 0..30u64 {
            r.push(k * S / 10, 1, k, Some(0));
        }
        assert_eq!(
            r.len(),
            30,
            "nothing from 0 on is dropped while a save needs it"
        );
        let saved: Vec<u64> = r.from(S).map(|(_, k)| *k).collect();
        assert_eq!(saved.first(), Some(&10));
        assert_eq!(saved.len(), 20);
        assert_eq!(r.len(), 30, "a save leaves the ring as it was");
        // once the save is written, the span applies again
        r.push(30 * S / 10, 1, 30, None);
        assert_eq!(r.len(), 11);
    }

    #[test]
    fn triggers_are_read_from_the_events_that_matter() {
        let t = |l: &str| trigger_of_event(l);
        assert_eq!(
            t(r#"{"t":1,"event":"restart","service":"estimator","pid":3}"#).as_deref(),
            Some("restart-estimator")
        );
        assert_eq!(
            t(r#"{"t":1,"event":"swap","service":"controller","phase":"aborted","message":"x"}"#)
                .as_deref(),
            Some("swap-aborted-controller")
        );
        assert_eq!(
            t(r#"{"t":1,"event":"vehicle_down","cause":"x"}"#).as_deref(),
            Some("vehicle-down")
        );
        for quiet in [
            r#"{"t":1,"event":"ready","service":"x","after_ms":1}"#,
            r#"{"t":1,"event":"swap","service":"c","phase":"done","message":""}"#,
            "not json",
            r#"{"no":"event"}"#,
        ] {
            assert_eq!(t(quiet), None, "{quiet}");
        }
    }

    #[test]
    fn a_save_waits_its_after_time_and_later_triggers_join_it() {
        let mut s = Saver::new(30 * S, 5 * S);
        assert_eq!(s.due(100 * S, false), None);
        s.trigger("restart-estimator", 100 * S);
        assert_eq!(s.keep_from(), Some(70 * S));
        assert_eq!(s.due(104 * S, false), None);
        s.trigger("hung-controller", 103 * S);
        assert_eq!(s.due(107 * S, false), None, "extended to 108 s");
        let save = s.due(108 * S, false).unwrap();
        assert_eq!(
            save,
            Save {
                trigger: "restart-estimator".into(),
                at_ns: 100 * S,
                from_ns: 70 * S,
                until_ns: 108 * S,
                triggers: 2
            }
        );
        assert_eq!(s.due(200 * S, false), None);
        assert_eq!(s.written, 1);
        // at the end, whatever is pending is written
        s.trigger("save", 300 * S);
        assert!(s.due(300 * S, true).is_some());
        // a storm of triggers does not hold a save open for ever
        s.trigger("a", 0);
        for k in 1..100 {
            s.trigger("b", k * S);
        }
        let save = s.due(u64::MAX, false).unwrap();
        assert_eq!(save.triggers, MAX_AFTER_TRIGGERS);
        assert_eq!(save.until_ns, (MAX_AFTER_TRIGGERS as u64 - 1) * S + 5 * S);
        // a set stopping on purpose: its landing is no trigger, what is pending is written
        s.trigger("hung-x", 500 * S);
        s.close();
        s.trigger("vehicle-down", 501 * S);
        let save = s.due(600 * S, false).unwrap();
        assert_eq!((save.trigger.as_str(), save.triggers), ("hung-x", 1));
        s.trigger("failsafe", 700 * S);
        assert_eq!(s.due(800 * S, true), None);
    }

    #[test]
    fn file_names_carry_the_trigger_safely() {
        assert_eq!(
            file_name(1, "restart-estimator"),
            "ring-001-restart-estimator.mcap"
        );
        assert_eq!(file_name(12, "../x y"), "ring-012-___x_y.mcap");
    }
}
