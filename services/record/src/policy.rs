//! What the recorder keeps and how it counts what it could not: pure, no I/O, unit-tested.
//!
//! - [`FramePolicy`] and [`Compress`], the settings a manifest names (in `dualcam-schemas`,
//!   which the supervisor reads without the recorder);
//! - [`Tally`]: per topic, messages recorded, and missed: dropped because the writer's queue
//!   was full (the recorder never waits for its disk), and seq numbers that never arrived on
//!   a topic whose seq counts up by one (the subscriber's queue overflowed while the
//!   recorder was not scheduled).

use std::collections::BTreeMap;

pub use dualcam_schemas::settings::{Compress, FramePolicy};

use serde::{Deserialize, Serialize};

/// One topic's counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TopicCount {
    /// Messages written.
    pub recorded: u64,
    /// Messages lost: queue full plus seq gaps.
    pub missed: u64,
    /// Of `missed`, those the writer's full queue refused.
    pub queue_full: u64,
    /// Of `missed`, seq numbers that never arrived.
    pub seq_gaps: u64,
    /// Frames only: images written, and images not written for want of a free buffer.
    pub images: u64,
    /// Frames only: images lost for want of a free buffer (their header was recorded).
    pub images_missed: u64,
}

/// The per-topic counts, and each seq-counted topic's last seq.
#[derive(Debug, Clone, Default)]
pub struct Tally {
    counts: BTreeMap<String, TopicCount>,
    last_seq: BTreeMap<String, u64>,
}

impl Tally {
    /// A message of `topic` arrived; `seq` when the topic's seq counts up by one per
    /// message. Gaps since the last one are counted as missed (a seq that goes back, a
    /// restarted publisher, starts afresh).
    pub fn arrived(&mut self, topic: &str, seq: Option<u64>) {
        self.arrived_from(topic, None, seq);
    }

    /// As [`Tally::arrived`], where `source` (a process of many that share the topic, as
    /// heartbeats do) counts the seq: gaps are a source's, counted to the topic.
    pub fn arrived_from(&mut self, topic: &str, source: Option<&str>, seq: Option<u64>) {
        let Some(seq) = seq else { return };
        let key = match source {
            Some(s) => format!("{topic} {s}"),
            None => topic.to_string(),
        };
        let gap = match self.last_seq.insert(key, seq) {
            Some(last) if seq > last => seq - last - 1,
            _ => 0,
        };
        if gap > 0 {
            let c = self.entry(topic);
            c.seq_gaps += gap;
            c.missed += gap;
        }
    }

    /// The writer's queue took the message (`true`) or was full (`false`).
    pub fn queued(&mut self, topic: &str, taken: bool) {
        if !taken {
            let c = self.entry(topic);
            c.queue_full += 1;
            c.missed += 1;
        }
    }

    /// A frame's image was handed to the writer (`true`) or lost for want of a buffer.
    pub fn image(&mut self, topic: &str, kept: bool) {
        let c = self.entry(topic);
        if kept {
            c.images += 1;
        } else {
            c.images_missed += 1;
        }
    }

    /// The writer wrote a message of `topic`.
    pub fn written(&mut self, topic: &str) {
        self.entry(topic).recorded += 1;
    }

    fn entry(&mut self, topic: &str) -> &mut TopicCount {
        self.counts.entry(topic.to_string()).or_default()
    }

    /// The counts, by topic.
    pub fn counts(&self) -> &BTreeMap<String, TopicCount> {
        &self.counts
    }

    /// Folds in another tally's counts (the writer's recorded counts into the receiver's).
    pub fn merge(&mut self, other: &Tally) {
        for (t, o) in &other.counts {
            let c = self.entry(t);
            c.recorded += o.recorded;
            c.missed += o.missed;
            c.queue_full += o.queue_full;
            c.seq_gaps += o.seq_gaps;
            c.images += o.images;
            c.images_missed += o.images_missed;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_policies_parse_and_choose() {
        assert_eq!("all".parse(), Ok(FramePolicy::All));
        assert_eq!("none".parse(), Ok(FramePolicy::None));
        assert_eq!("every:3".parse(), Ok(FramePolicy::Every(3)));
        assert_eq!("every:1".parse(), Ok(FramePolicy::All));
        for bad in ["every:0", "every:", "every:x", "some", "every:-2", ""] {
            let e = bad.parse::<FramePolicy>().unwrap_err();
            assert!(e.contains("every:N"), "{bad}: {e}");
        }
        let kept: Vec<u64> = (1..=9)
            .filter(|&s| FramePolicy::Every(3).keeps(s))
            .collect();
        assert_eq!(kept, [3, 6, 9]);
        assert!((1..100).all(|s| FramePolicy::All.keeps(s)));
        assert!(!(1..100).any(|s| FramePolicy::None.keeps(s)));
        assert_eq!(FramePolicy::Every(4).to_string(), "every:4");
    }

    #[test]
    fn compress_names_round_trip() {
        for c in [Compress::None, Compress::Lz4, Compress::Zstd] {
            assert_eq!(c.as_str().parse(), Ok(c));
        }
        assert!("gzip".parse::<Compress>().unwrap_err().contains("zstd"));
    }

    #[test]
    fn gaps_and_refusals_are_missed_and_restarts_are_not() {
        let mut t = Tally::default();
        for s in [1, 2, 3, 6, 7] {
            t.arrived("pose", Some(s));
        }
        // a restarted publisher starts again at 1: not a gap
        t.arrived("pose", Some(1));
        t.arrived("pose", Some(2));
        t.queued("pose", false);
        t.queued("pose", true);
        // no seq: never a gap
        t.arrived("heartbeat", None);
        t.arrived("heartbeat", None);
        let c = t.counts()["pose"];
        assert_eq!((c.seq_gaps, c.queue_full, c.missed), (2, 1, 3));
        assert!(!t.counts().contains_key("heartbeat"));
    }

    #[test]
    fn a_shared_topics_gaps_are_each_sources_own() {
        let mut t = Tally::default();
        // two processes beat on one topic, interleaved: no gap
        for s in 1..=3 {
            t.arrived_from("heartbeat", Some("camera@ground 10"), Some(s));
            t.arrived_from("heartbeat", Some("tracker@ground 11"), Some(s));
        }
        assert!(!t.counts().contains_key("heartbeat"));
        // one of them loses two
        t.arrived_from("heartbeat", Some("tracker@ground 11"), Some(6));
        t.arrived_from("heartbeat", Some("camera@ground 10"), Some(4));
        let c = t.counts()["heartbeat"];
        assert_eq!((c.seq_gaps, c.missed), (2, 2));
    }

    #[test]
    fn merged_tallies_add_up() {
        let mut a = Tally::default();
        a.queued("frames/ground", false);
        a.image("frames/ground", false);
        let mut b = Tally::default();
        b.written("frames/ground");
        b.written("frames/ground");
        b.image("frames/ground", true);
        a.merge(&b);
        let c = a.counts()["frames/ground"];
        assert_eq!(
            (c.recorded, c.missed, c.images, c.images_missed),
            (2, 1, 1, 1)
        );
    }
}
