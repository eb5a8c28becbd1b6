//! What the viewer decides without I/O: which frames' images are served (a rate limit on
//! an injected clock), and the latency sample it makes of an actuation's trace.

use dualcam_ipc::{Trace, stage};
use serde::Serialize;

/// The channel of the per-actuation latency samples.
pub const LATENCY_CHANNEL: &str = "/latency";

/// The schema name of [`LatencySample`].
pub const LATENCY_SCHEMA: &str = "dualcam.LatencySample";

/// One actuation's latency, µs: end to end and per stage (absent when a stamp is).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, schemars::JsonSchema)]
pub struct LatencySample {
    /// The frame's sequence number.
    pub seq: u64,
    /// Capture to the write to the vehicle link.
    pub end_to_end_us: f64,
    /// Capture to the camera's publish.
    pub camera_us: Option<f64>,
    /// Publish to the blob list.
    pub tracker_us: Option<f64>,
    /// Blobs to the pose.
    pub estimator_us: Option<f64>,
    /// Pose to the command.
    pub controller_us: Option<f64>,
    /// Command to the link.
    pub transmitter_us: Option<f64>,
}

impl LatencySample {
    /// The sample of `t`, when it has both ends (a failsafe tick has no capture).
    pub fn of(t: &Trace) -> Option<Self> {
        let us = |a, b| stage(a, b).map(|ns| ns as f64 / 1e3);
        Some(Self {
            seq: t.seq,
            end_to_end_us: us(t.capture_ns, t.transmitted_ns)?,
            camera_us: us(t.capture_ns, t.publish_ns),
            tracker_us: us(t.publish_ns, t.tracked_ns),
            estimator_us: us(t.tracked_ns, t.estimated_ns),
            controller_us: us(t.estimated_ns, t.controlled_ns),
            transmitter_us: us(t.controlled_ns, t.transmitted_ns),
        })
    }
}

/// The JSON Schema of [`LatencySample`].
pub fn latency_schema() -> Vec<u8> {
    serde_json::to_vec(&schemars::schema_for!(LatencySample)).unwrap_or_else(|_| b"{}".to_vec())
}

/// A rate limit: at most one item per `period` on average (two items may come closer than
/// a period when the first was late), never a burst after a gap.
#[derive(Debug, Clone)]
pub struct Decimator {
    period_ns: u64,
    next_ns: Option<u64>,
}

impl Decimator {
    /// One item per `period`.
    pub fn new(period: std::time::Duration) -> Self {
        Self {
            period_ns: period.as_nanos().min(u128::from(u64::MAX)) as u64,
            next_ns: None,
        }
    }

    /// Whether an item at `now_ns` is served (and, if so, counts it).
    pub fn due(&mut self, now_ns: u64) -> bool {
        match self.next_ns {
            Some(next) if now_ns < next => false,
            Some(next) => {
                // on schedule: the next slot one period on (keeps the mean rate under
                // jitter); after a gap: one period from now
                let after = next.saturating_add(self.period_ns);
                self.next_ns = Some(if after <= now_ns {
                    now_ns.saturating_add(self.period_ns)
                } else {
                    after
                });
                true
            }
            None => {
                self.next_ns = Some(now_ns.saturating_add(self.period_ns));
                true
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::time::Duration;

    #[test]
    fn thirty_hz_frames_at_ten_hz_keep_every_third_even_with_jitter() {
        let mut d = Decimator::new(Duration::from_millis(100));
        let mut kept = 0;
        for i in 0..300u64 {
            // 33.3 ms frames, ±2 ms jitter alternating
            let jitter = if i % 2 == 0 { 2_000_000 } else { 0 };
            if d.due(i * 33_333_333 + jitter) {
                kept += 1;
            }
        }
        // 10 s of frames: 100 images, give or take the edges
        assert!((95..=101).contains(&kept), "kept {kept}");
    }

    #[test]
    fn no_burst_after_a_gap() {
        let mut d = Decimator::new(Duration::from_millis(100));
        assert!(d.due(0));
        // nothing for 5 s, then frames every 10 ms: one now, the next 100 ms on
        assert!(d.due(5_000_000_000));
        assert!(!d.due(5_010_000_000));
        assert!(!d.due(5_090_000_000));
        assert!(d.due(5_100_000_000));
    }

    #[test]
    fn a_sample_needs_both_ends_and_names_each_stage() {
        let mut t = Trace::new(7, 1_000_000);
        assert_eq!(LatencySample::of(&t), None);
        t.publish_ns = 1_100_000;
        t.tracked_ns = 1_300_000;
        t.estimated_ns = 1_350_000;
        t.controlled_ns = 1_360_000;
        t.transmitted_ns = 1_400_000;
        let s = LatencySample::of(&t).unwrap();
        assert_eq!(s.seq, 7);
        assert_eq!(s.end_to_end_us, 400.0);
        assert_eq!(s.camera_us, Some(100.0));
        assert_eq!(s.tracker_us, Some(200.0));
        assert_eq!(s.transmitter_us, Some(40.0));
        // a stamp out of order is no stage
        t.estimated_ns = 1_200_000;
        assert_eq!(LatencySample::of(&t).unwrap().estimator_us, None);
        let schema = String::from_utf8(latency_schema()).unwrap();
        assert!(schema.contains("end_to_end_us"), "{schema}");
    }

    proptest! {
        #[test]
        fn the_mean_rate_is_never_above_one_per_period(gaps in proptest::collection::vec(0u64..300_000_000, 1..200)) {
            let mut d = Decimator::new(Duration::from_millis(100));
            let mut now = 0u64;
            let mut last: Option<u64> = None;
            let mut served = 0u64;
            for g in gaps {
                now += g;
                if d.due(now) {
                    served += 1;
                    last = Some(now);
                }
            }
            // at most one per period over the span, plus the first
            let span = last.unwrap_or(0);
            prop_assert!(served <= span / 100_000_000 + 1, "{served} in {span} ns");
        }
    }
}
