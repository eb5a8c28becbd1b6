//! What the viewer decides without I/O: which frames' images are served (a rate limit on
//! an injected clock). The latency sample it makes of an actuation's trace is the
//! recorder's too ([`dualcam_schemas::fox::LatencySample`]).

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
