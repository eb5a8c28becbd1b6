//! The flight recorder's ring (`dualcam up --ring S`): the last S seconds of every topic
//! kept in memory, bounded in bytes too, and written out as an MCAP of its own when a
//! trigger fires, with S seconds after the trigger as well. No I/O here: the writer thread
//! feeds it the items and the event lines with their times and asks what to write when.
//!
//! Triggers ([`trigger_of_event`], [`Saver`]): a supervisor's event that is worth keeping
//! (a restart, a hang, a stall, a standby promoted, a swap aborted or rolled back, the
//! vehicle down but for the mission's own landing, the firmware rebooted, a restart budget
//! given up), a burst of deadline misses of a stage ([`MissBursts`]: a third of its
//! wake-ups in a second missed deadlines), the transmitter entering its failsafe (from its
//! status), and a save asked for by hand (`dualcam record save`). A trigger while a save is
//! pending joins it (listed in the save as `joined`): the file then ends S seconds after the
//! last one, at most [`MAX_AFTER_TRIGGERS`] triggers later, and is named by the first.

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
        // the mission's own landing is the flight's planned end, no moment to keep
        "vehicle_down"
            if v["cause"]
                .as_str()
                .is_some_and(|c| c.starts_with("landed (the mission's landing)")) =>
        {
            None
        }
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
    /// The later triggers it took in, in order (the first is `trigger`).
    pub joined: Vec<String>,
}

impl Save {
    /// The triggers it took in, the first included.
    pub fn triggers(&self) -> usize {
        1 + self.joined.len()
    }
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
            Some(p) if p.triggers() < MAX_AFTER_TRIGGERS => {
                p.until_ns = p.until_ns.max(t_ns + self.after_ns);
                p.joined.push(name.to_string());
            }
            Some(_) => {}
            None => {
                self.pending = Some(Save {
                    trigger: name.to_string(),
                    at_ns: t_ns,
                    from_ns: t_ns.saturating_sub(self.span_ns),
                    until_ns: t_ns + self.after_ns,
                    joined: Vec::new(),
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

/// The window over which a stage's deadline misses are judged.
pub const MISS_WINDOW_NS: u64 = 1_000_000_000;
/// Misses in the window below which nothing fires (a late frame or two is no burst).
pub const MISS_MIN: u64 = 5;
/// The share of the window's cycles that must be misses: a stage that starves (its wake-ups
/// are deadlines passed with no input), not one that is busy and a little late. A stage of
/// 30 Hz input and a 100 ms deadline reaches it with no input for about 0.56 s of the
/// second; a loaded one with a late frame in every five stays below. A rate alone is not it:
/// a fast stage misses more per second than a slow one for the same trouble.
pub const MISS_SHARE: f64 = 0.3;
/// After a burst, the same instance fires again only this much later (a stage starving for
/// a minute is one moment to keep, not sixty).
pub const MISS_QUIET_NS: u64 = 10_000_000_000;

/// One process's heartbeats in the window: (stamp, cycles, misses).
#[derive(Debug, Default, Clone)]
struct MissTrack {
    beats: VecDeque<(u64, u64, u64)>,
    quiet_until_ns: u64,
    /// When it was last heard from, in beats seen by [`MissBursts`].
    heard: u64,
}

/// Processes followed at most.
const MISS_TRACKS: usize = 256;

/// Deadline-miss bursts, from the heartbeats' counters ([`MISS_MIN`], [`MISS_SHARE`] over
/// [`MISS_WINDOW_NS`]), judged on the heartbeats' own stamps, per process (an instance's
/// standby or its restarted successor beats beside it or after it with counters of its own).
#[derive(Debug, Default, Clone)]
pub struct MissBursts {
    tracks: std::collections::BTreeMap<(String, u32), MissTrack>,
    beats_seen: u64,
}

impl MissBursts {
    /// A heartbeat of `instance` (process `pid`) stamped `stamp_ns` with its counters since
    /// the process started; the trigger's name when it shows a burst.
    pub fn beat(
        &mut self,
        instance: &str,
        pid: u32,
        stamp_ns: u64,
        cycles: u64,
        misses: u64,
    ) -> Option<String> {
        // bounded: past MISS_TRACKS processes, the one heard from longest ago goes (a
        // restarted or promoted-away process beats no more; stamps of two hosts are not
        // compared, only which process is the oldest of the map)
        let key = (instance.to_string(), pid);
        if self.tracks.len() >= MISS_TRACKS && !self.tracks.contains_key(&key) {
            let oldest = self
                .tracks
                .iter()
                .min_by_key(|(_, t)| t.heard)
                .map(|(k, _)| k.clone());
            if let Some(k) = oldest {
                self.tracks.remove(&k);
            }
        }
        self.beats_seen += 1;
        let heard = self.beats_seen;
        let t = self.tracks.entry(key).or_default();
        if t.beats
            .back()
            .is_some_and(|&(s, c, m)| stamp_ns < s || cycles < c || misses < m)
        {
            // counters that went back are another process's (a reused pid): start over
            t.beats.clear();
        }
        t.heard = heard;
        t.beats.push_back((stamp_ns, cycles, misses));
        // keep the newest beat at or before the window's start as the baseline
        let start = stamp_ns.saturating_sub(MISS_WINDOW_NS);
        while t.beats.len() > 2 && t.beats[1].0 <= start {
            t.beats.pop_front();
        }
        let &(s0, c0, m0) = t.beats.front()?;
        if s0 > start || stamp_ns < t.quiet_until_ns {
            // less than a window seen yet, or quiet after a burst
            return None;
        }
        let (dc, dm) = (cycles - c0, misses - m0);
        if dm >= MISS_MIN && dm as f64 >= MISS_SHARE * dc as f64 {
            t.quiet_until_ns = stamp_ns + MISS_QUIET_NS;
            return Some(format!("deadline-misses-{instance}"));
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
            r#"{"t":1,"event":"vehicle_down","cause":"landed (the mission's landing): still"}"#,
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
                joined: vec!["hung-controller".into()],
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
        assert_eq!(save.triggers(), MAX_AFTER_TRIGGERS);
        assert_eq!(save.until_ns, (MAX_AFTER_TRIGGERS as u64 - 1) * S + 5 * S);
        // a set stopping on purpose: its landing is no trigger, what is pending is written
        s.trigger("hung-x", 500 * S);
        s.close();
        s.trigger("vehicle-down", 501 * S);
        let save = s.due(600 * S, false).unwrap();
        assert_eq!((save.trigger.as_str(), save.triggers()), ("hung-x", 1));
        s.trigger("failsafe", 700 * S);
        assert_eq!(s.due(800 * S, true), None);
    }

    /// Heartbeats every 100 ms from `from_s` for `secs`, `cycles_per` and `misses_per`
    /// more each; the triggers fired, with their beat's time in ms.
    fn beats(
        m: &mut MissBursts,
        pid: u32,
        start: (u64, u64, u64),
        from_ms: u64,
        n: u64,
        per: (u64, u64),
    ) -> (Vec<(u64, String)>, (u64, u64, u64)) {
        let (mut c, mut k) = (start.1, start.2);
        let mut fired = Vec::new();
        let mut t = from_ms;
        for _ in 0..n {
            t += 100;
            c += per.0;
            k += per.1;
            if let Some(name) = m.beat("estimator", pid, t * 1_000_000, c, k) {
                fired.push((t, name));
            }
        }
        (fired, (t, c, k))
    }

    #[test]
    fn a_starving_stage_fires_once_and_a_busy_one_never() {
        let mut m = MissBursts::default();
        // 30 Hz of input, no miss, for 5 s: nothing
        let (f, end) = beats(&mut m, 7, (0, 0, 0), 0, 50, (3, 0));
        assert!(f.is_empty(), "{f:?}");
        // loaded: 60 cycles a second and 10 of them late, for 5 s: a share of 17 %, nothing
        let (f, end) = beats(&mut m, 7, end, end.0, 50, (6, 1));
        assert!(f.is_empty(), "{f:?}");
        // the input stops: every wake-up a deadline (10 a second), for 20 s
        let (f, _) = beats(&mut m, 7, end, end.0, 200, (1, 1));
        // fires within the window of its start, then once more after the quiet time
        assert_eq!(f.len(), 2, "{f:?}");
        assert_eq!(f[0].1, "deadline-misses-estimator");
        assert!(f[0].0 - end.0 <= 1000, "{f:?}");
        assert!(f[1].0 - f[0].0 >= 10_000, "{f:?}");
    }

    #[test]
    fn two_processes_of_one_instance_are_judged_apart_and_the_map_is_bounded() {
        let mut m = MissBursts::default();
        let ms = 1_000_000;
        let mut fired = Vec::new();
        // an active (pid 1) fed at 30 Hz and its standby (pid 2) starving, beating in turn
        for k in 1..=30u64 {
            let t = k * 100 * ms;
            if let Some(f) = m.beat("estimator", 1, t, 3 * k, 0) {
                fired.push((1, f));
            }
            if let Some(f) = m.beat("estimator", 2, t + ms, k, k) {
                fired.push((2, f));
            }
        }
        assert_eq!(fired, vec![(2, "deadline-misses-estimator".to_string())]);
        // a thousand short-lived processes: the map keeps at most MISS_TRACKS of them
        for pid in 10..1010 {
            m.beat("camera", pid, 4_000 * ms, 1, 0);
        }
        assert!(m.tracks.len() <= MISS_TRACKS, "{}", m.tracks.len());
    }

    #[test]
    fn a_fast_stage_missing_a_few_is_no_burst_and_a_restart_starts_over() {
        let mut m = MissBursts::default();
        // 500 Hz with 20 misses a second: a rate rule of 10/s would fire, the share (4 %) not
        let (f, end) = beats(&mut m, 1, (0, 0, 0), 0, 100, (50, 2));
        assert!(f.is_empty(), "{f:?}");
        // a new process (its counters from zero) is no negative difference and no burst
        let (f, end) = beats(&mut m, 2, (end.0, 0, 0), end.0, 30, (50, 0));
        assert!(f.is_empty(), "{f:?}");
        // a burst of 6 misses in a second of 12 cycles fires; 4 would not
        let (f, end) = beats(&mut m, 2, end, end.0, 10, (1, 0));
        assert!(f.is_empty());
        let mut m2 = m.clone();
        let (f4, _) = beats(&mut m2, 2, end, end.0, 4, (1, 1));
        assert!(f4.is_empty(), "{f4:?}");
        let (f6, _) = beats(&mut m, 2, end, end.0, 6, (1, 1));
        assert_eq!(f6.len(), 1, "{f6:?}");
        // the first beats of an instance never fire (no window yet)
        let mut fresh = MissBursts::default();
        assert_eq!(fresh.beat("x", 1, 1_000_000, 100, 100), None);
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
