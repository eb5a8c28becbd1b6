//! The offset and drift between two hosts' clocks, from a two-way exchange, and the
//! conversion of the other host's stamps into ours.
//!
//! A probe leaves here at `t1` (our clock), reaches the peer at `t2` and its answer leaves at
//! `t3` (the peer's clock), and the answer arrives back at `t4` (ours). With θ the peer's
//! clock minus ours:
//!
//! - the measured offset is θ̂ = ((t2 − t1) + (t3 − t4)) / 2,
//! - the round trip's wire time is δ = (t4 − t1) − (t3 − t2),
//! - and whatever the split of δ between the two directions, θ lies within θ̂ ± δ/2.
//!
//! Queueing only lengthens δ, so the probes with the shortest round trips are the truest. The
//! estimator keeps a window of probes, takes the shortest-round-trip probe of each slice of
//! the window, and fits θ(t) = θ₀ + ρ·(t − t_ref) through them by least squares: ρ is the
//! drift. The uncertainty it reports is the half round trip of the best probe used plus the
//! fit's rms residual, plus the drift's error carried to the time asked about.
//!
//! Pure: every time is passed in (our clock's ns, the peer's ns), so the unit tests give one
//! side a known offset and drift and check the estimate and the conversion, with no network.

use std::collections::VecDeque;

/// One completed exchange, in ns: `t1`, `t4` on our clock, `t2`, `t3` on the peer's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Probe {
    pub t1: u64,
    pub t2: u64,
    pub t3: u64,
    pub t4: u64,
}

/// Why a probe was not taken.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ProbeError {
    #[error("the answer arrived before the probe left (t1 {t1} > t4 {t4}): stamps out of order")]
    BackInTime { t1: u64, t4: u64 },
    #[error(
        "the peer answered before it received (t2 {t2} > t3 {t3}): its stamps are out of order"
    )]
    PeerBackInTime { t2: u64, t3: u64 },
    #[error("the peer held the probe {held} ns, longer than the round trip {rtt} ns")]
    HeldLongerThanTrip { held: u64, rtt: u64 },
    #[error(
        "a probe older than the newest taken (t1 {t1} < {newest}): a duplicate or a late answer"
    )]
    Stale { t1: u64, newest: u64 },
}

impl Probe {
    /// The measured offset θ̂ (peer − ours) and the wire time δ, in ns; an error for stamps
    /// that cannot come from one exchange.
    pub fn measure(&self) -> Result<(i128, u64), ProbeError> {
        let Probe { t1, t2, t3, t4 } = *self;
        if t1 > t4 {
            return Err(ProbeError::BackInTime { t1, t4 });
        }
        if t2 > t3 {
            return Err(ProbeError::PeerBackInTime { t2, t3 });
        }
        let (rtt, held) = (t4 - t1, t3 - t2);
        if held > rtt {
            return Err(ProbeError::HeldLongerThanTrip { held, rtt });
        }
        let offset = ((t2 as i128 - t1 as i128) + (t3 as i128 - t4 as i128)) / 2;
        Ok((offset, rtt - held))
    }
}

/// The estimator's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyncConfig {
    /// How far back probes are kept (ns of our clock).
    pub window_ns: u64,
    /// Slices of the window; the best probe of each is fitted.
    pub slices: usize,
    /// At most this many probes are kept (a bound on memory whatever the probe rate).
    pub max_probes: usize,
    /// A drift is fitted only over at least this span (ns) between the first and last probe
    /// used; below it the drift is taken as 0.
    pub min_drift_span_ns: u64,
}

impl Default for SyncConfig {
    fn default() -> Self {
        Self {
            window_ns: 60_000_000_000,
            slices: 12,
            max_probes: 1024,
            min_drift_span_ns: 5_000_000_000,
        }
    }
}

/// The current estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// θ (peer − ours, ns) at `at_ns`.
    pub offset_ns: f64,
    /// Our clock's time the estimate refers to (the newest probe used).
    pub at_ns: u64,
    /// Drift: the rate θ changes at, in parts per million of our clock.
    pub drift_ppm: f64,
    /// Half width of the interval θ lies in at `at_ns`, ns.
    pub uncertainty_ns: f64,
    /// The best wire time of the probes used, ns.
    pub best_rtt_ns: u64,
    /// Probes the fit used.
    pub used: usize,
}

impl Estimate {
    /// The estimate of a peer that reads our own clock (two namespaces or containers of one
    /// machine): θ = 0 exactly, no drift, no uncertainty.
    pub fn same_clock(now_ns: u64) -> Self {
        Self {
            offset_ns: 0.0,
            at_ns: now_ns,
            drift_ppm: 0.0,
            uncertainty_ns: 0.0,
            best_rtt_ns: 0,
            used: 0,
        }
    }

    /// θ at our time `local_ns`, with its uncertainty there (the drift's error grows with the
    /// distance from the estimate's time).
    pub fn offset_at(&self, local_ns: u64) -> (f64, f64) {
        let dt = local_ns as f64 - self.at_ns as f64;
        let theta = self.offset_ns + self.drift_ppm * 1e-6 * dt;
        // a drift known to about 1 ppm over the window: its error is counted beyond it
        let spread = self.uncertainty_ns + 1e-6 * dt.abs();
        (theta, spread)
    }

    /// A peer stamp in our clock (0 stays 0: an unset stamp).
    pub fn to_local(&self, peer_ns: u64) -> u64 {
        if peer_ns == 0 {
            return 0;
        }
        // θ is evaluated at the stamp's own time in our clock; one correction step is exact
        // to a drift-times-offset term (sub-ns for any real clock)
        let guess = (peer_ns as f64 - self.offset_ns).max(0.0) as u64;
        let (theta, _) = self.offset_at(guess);
        (peer_ns as f64 - theta).round().max(1.0) as u64
    }
}

/// The estimator of one peer.
#[derive(Debug, Clone)]
pub struct ClockSync {
    cfg: SyncConfig,
    /// (t1, θ̂, δ), oldest first.
    probes: VecDeque<(u64, i128, u64)>,
    rejected: u64,
    estimate: Option<Estimate>,
}

impl ClockSync {
    pub fn new(cfg: SyncConfig) -> Self {
        Self {
            cfg,
            probes: VecDeque::new(),
            rejected: 0,
            estimate: None,
        }
    }

    /// Probes refused so far.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// Probes in the window.
    pub fn len(&self) -> usize {
        self.probes.len()
    }

    /// True before the first probe.
    pub fn is_empty(&self) -> bool {
        self.probes.is_empty()
    }

    /// The estimate, once a probe was taken.
    pub fn estimate(&self) -> Option<Estimate> {
        self.estimate
    }

    /// Takes one exchange; a refused one is counted and changes nothing.
    pub fn add(&mut self, p: Probe) -> Result<Estimate, ProbeError> {
        let measured = p.measure().and_then(|m| match self.probes.back() {
            Some(&(newest, _, _)) if p.t1 <= newest => Err(ProbeError::Stale { t1: p.t1, newest }),
            _ => Ok(m),
        });
        let (theta, rtt) = match measured {
            Ok(m) => m,
            Err(e) => {
                self.rejected += 1;
                return Err(e);
            }
        };
        self.probes.push_back((p.t1, theta, rtt));
        let oldest_kept = p.t1.saturating_sub(self.cfg.window_ns);
        while self
            .probes
            .front()
            .is_some_and(|&(t, _, _)| t < oldest_kept)
            || self.probes.len() > self.cfg.max_probes
        {
            self.probes.pop_front();
        }
        let e = self.fit();
        self.estimate = Some(e);
        Ok(e)
    }

    /// The best probe of each slice, then the least-squares line through them.
    fn fit(&self) -> Estimate {
        let first = self.probes.front().map_or(0, |p| p.0);
        let last = self.probes.back().map_or(0, |p| p.0);
        let slices = self.cfg.slices.max(1);
        let width = ((last - first) / slices as u64).max(1);
        let mut best: Vec<Option<(u64, i128, u64)>> = vec![None; slices];
        for &(t, theta, rtt) in &self.probes {
            let k = (((t - first) / width) as usize).min(slices - 1);
            if best[k].is_none_or(|b| rtt < b.2) {
                best[k] = Some((t, theta, rtt));
            }
        }
        let mut used: Vec<(u64, i128, u64)> = best.into_iter().flatten().collect();
        let best_rtt = used.iter().map(|u| u.2).min().unwrap_or(0);
        // a slice whose best probe was queued far beyond the best round trip (a cut link's
        // last queries, answered as it came back) says little of the offset and much of the
        // queue: left out, it neither bends the line nor widens the uncertainty
        let limit = (best_rtt.saturating_mul(4)).max(best_rtt + 1_000_000);
        used.retain(|u| u.2 <= limit);
        let span = used.last().map_or(0, |l| l.0) - used.first().map_or(0, |f| f.0);
        let at = used.last().map_or(last, |l| l.0);
        // fit about the newest probe's time, in f64 over differences (ns of 10^18 would
        // lose precision as absolute values)
        let xs: Vec<f64> = used.iter().map(|u| u.0 as f64 - at as f64).collect();
        let ys: Vec<f64> = used.iter().map(|u| u.1 as f64).collect();
        let n = used.len() as f64;
        let (offset, slope) = if used.len() >= 3 && span >= self.cfg.min_drift_span_ns {
            // weights: a probe's half round trip is its error bound
            let w: Vec<f64> = used
                .iter()
                .map(|u| 1.0 / (u.2 as f64 / 2.0 + 1.0).powi(2))
                .collect();
            let sw: f64 = w.iter().sum();
            let mx = w.iter().zip(&xs).map(|(w, x)| w * x).sum::<f64>() / sw;
            let my = w.iter().zip(&ys).map(|(w, y)| w * y).sum::<f64>() / sw;
            let sxx: f64 = w.iter().zip(&xs).map(|(w, x)| w * (x - mx).powi(2)).sum();
            let sxy: f64 = w
                .iter()
                .zip(xs.iter().zip(&ys))
                .map(|(w, (x, y))| w * (x - mx) * (y - my))
                .sum();
            let slope = if sxx > 0.0 { sxy / sxx } else { 0.0 };
            (my - slope * mx, slope)
        } else {
            // no drift yet: the best probe's offset (the tightest bound), not a mean
            let b = used.iter().min_by_key(|u| u.2).map_or(0.0, |u| u.1 as f64);
            (b, 0.0)
        };
        let rms = if used.is_empty() {
            0.0
        } else {
            (xs.iter()
                .zip(&ys)
                .map(|(x, y)| (y - (offset + slope * x)).powi(2))
                .sum::<f64>()
                / n)
                .sqrt()
        };
        Estimate {
            offset_ns: offset,
            at_ns: at,
            drift_ppm: slope * 1e6,
            uncertainty_ns: best_rtt as f64 / 2.0 + rms,
            best_rtt_ns: best_rtt,
            used: used.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A peer whose clock runs `offset` ns ahead of ours and gains `drift_ppm`; the wire
    /// takes `out` ns there and `back` ns back, and the peer holds the probe 20 µs.
    struct Peer {
        offset: f64,
        drift_ppm: f64,
    }

    impl Peer {
        fn clock(&self, local: u64) -> u64 {
            (local as f64 + self.offset + self.drift_ppm * 1e-6 * local as f64) as u64
        }
        fn exchange(&self, t1: u64, out: u64, back: u64) -> Probe {
            let t2 = self.clock(t1 + out);
            let t3 = self.clock(t1 + out + 20_000);
            Probe {
                t1,
                t2,
                t3,
                t4: t1 + out + 20_000 + back,
            }
        }
        fn true_offset(&self, local: u64) -> f64 {
            self.clock(local) as f64 - local as f64
        }
    }

    /// A small deterministic jitter source (no RNG crate in this one).
    fn jitter(i: u64, span: u64) -> u64 {
        (i.wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407)
            >> 33)
            % span
    }

    #[test]
    fn a_symmetric_exchange_gives_the_offset_within_half_the_round_trip() {
        let peer = Peer {
            offset: 3.2e9,
            drift_ppm: 0.0,
        };
        let mut s = ClockSync::new(SyncConfig::default());
        for i in 0..50u64 {
            let t1 = 1_000_000_000 + i * 200_000_000;
            let d = 150_000 + jitter(i, 100_000);
            s.add(peer.exchange(t1, d, d)).unwrap();
        }
        let e = s.estimate().unwrap();
        let truth = peer.true_offset(e.at_ns);
        assert!((e.offset_ns - truth).abs() < 1_000.0, "{e:?} vs {truth}");
        assert!(e.uncertainty_ns >= (e.offset_ns - truth).abs(), "{e:?}");
        assert!(e.drift_ppm.abs() < 0.5, "{e:?}");
    }

    #[test]
    fn queueing_on_one_way_is_outvoted_by_the_shortest_round_trips() {
        // most probes wait up to 5 ms in a queue on the way back; a few get through clean
        let peer = Peer {
            offset: -7.5e8,
            drift_ppm: 0.0,
        };
        let mut s = ClockSync::new(SyncConfig::default());
        for i in 0..240u64 {
            let t1 = 2_000_000_000 + i * 100_000_000;
            let back = if i % 10 == 3 {
                200_000
            } else {
                200_000 + 500_000 + jitter(i, 4_500_000)
            };
            s.add(peer.exchange(t1, 200_000, back)).unwrap();
        }
        let e = s.estimate().unwrap();
        let truth = peer.true_offset(e.at_ns);
        // a plain mean of the measured offsets would be ~1.4 ms off
        assert!((e.offset_ns - truth).abs() < 20_000.0, "{e:?} vs {truth}");
        assert!(e.best_rtt_ns <= 400_000, "{e:?}");
    }

    #[test]
    fn a_drifting_clock_is_followed_and_converted() {
        // 40 ppm: 2.4 ms a minute, far beyond the round trip
        let peer = Peer {
            offset: 1.0e9,
            drift_ppm: 40.0,
        };
        let mut s = ClockSync::new(SyncConfig::default());
        let mut at = 0;
        for i in 0..300u64 {
            at = 10_000_000_000 + i * 200_000_000;
            let d = 100_000 + jitter(i, 50_000);
            s.add(peer.exchange(at, d, d + jitter(i + 7, 20_000)))
                .unwrap();
        }
        let e = s.estimate().unwrap();
        assert!((e.drift_ppm - 40.0).abs() < 1.0, "{e:?}");
        // a stamp the peer makes a second after the last probe
        let local = at + 1_000_000_000;
        let converted = e.to_local(peer.clock(local));
        let err = converted as f64 - local as f64;
        assert!(
            err.abs() < 30_000.0,
            "converted {converted} for {local}: {err} ns"
        );
        let (theta, spread) = e.offset_at(local);
        assert!(
            (theta - peer.true_offset(local)).abs() <= spread,
            "{theta} ± {spread}"
        );
        // without the drift, the same stamp would be 2.4 ms off a minute later
        let later = at + 60_000_000_000;
        let flat = peer.clock(later) as f64 - e.offset_ns;
        assert!((flat - later as f64).abs() > 2_000_000.0);
        assert!((e.to_local(peer.clock(later)) as f64 - later as f64).abs() < 200_000.0);
    }

    #[test]
    fn impossible_and_stale_probes_are_refused_and_counted() {
        let mut s = ClockSync::new(SyncConfig::default());
        let good = Probe {
            t1: 100,
            t2: 5_000,
            t3: 5_010,
            t4: 300,
        };
        s.add(good).unwrap();
        let cases = [
            Probe { t4: 50, ..good },
            Probe {
                t2: 6_000,
                t3: 5_000,
                ..good
            },
            Probe {
                t1: 200,
                t2: 0,
                t3: 10_000,
                t4: 400,
            },
            // the same probe again (a duplicated answer)
            good,
        ];
        for p in cases {
            assert!(s.add(p).is_err(), "{p:?}");
        }
        assert_eq!(s.rejected(), 4);
        assert_eq!(s.len(), 1);
        assert_eq!(s.estimate().unwrap().used, 1);
    }

    #[test]
    fn old_probes_leave_the_window_and_memory_stays_bounded() {
        let cfg = SyncConfig {
            window_ns: 10_000_000_000,
            max_probes: 64,
            ..SyncConfig::default()
        };
        let peer = Peer {
            offset: 5e6,
            drift_ppm: 0.0,
        };
        let mut s = ClockSync::new(cfg);
        for i in 0..10_000u64 {
            s.add(peer.exchange(1 + i * 10_000_000, 50_000, 50_000))
                .unwrap();
        }
        assert!(s.len() <= 64);
        // a jump of the peer's clock (it was set) is followed within a window
        let jumped = Peer {
            offset: 9e6,
            drift_ppm: 0.0,
        };
        let start = 1 + 10_000 * 10_000_000;
        for i in 0..2_000u64 {
            s.add(jumped.exchange(start + i * 10_000_000, 50_000, 50_000))
                .unwrap();
        }
        let e = s.estimate().unwrap();
        assert!((e.offset_ns - 9e6).abs() < 1_000.0, "{e:?}");
    }

    #[test]
    fn unset_stamps_stay_unset() {
        let e = Estimate {
            offset_ns: 1e9,
            at_ns: 0,
            drift_ppm: 0.0,
            uncertainty_ns: 0.0,
            best_rtt_ns: 0,
            used: 1,
        };
        assert_eq!(e.to_local(0), 0);
        assert_eq!(e.to_local(1_000_000_123), 123);
    }

    #[test]
    fn the_same_clock_converts_nothing() {
        let e = Estimate::same_clock(1_000);
        // CLOCK_MONOTONIC stamps (up to 2^52 ns, 52 days) convert exactly
        for s in [0, 1, 12_345, 1 << 52] {
            assert_eq!(e.to_local(s), s);
        }
        assert_eq!(e.offset_at(9_999_999_999).0, 0.0);
    }

    #[test]
    fn a_slice_of_queued_probes_neither_moves_nor_widens_the_estimate() {
        let peer = Peer {
            offset: 2.5e9,
            drift_ppm: 0.0,
        };
        let mut c = ClockSync::new(SyncConfig::default());
        // 10 Hz for 8 s; from 3 s to 5 s the link is cut, and the one probe answered in that
        // time waited 200 ms one way
        for i in 0..80u64 {
            let t1 = 1_000_000_000 + i * 100_000_000;
            let (out, back) = match i {
                30..=49 if i != 40 => continue,
                40 => (200_000_000, 150_000),
                _ => (150_000, 150_000),
            };
            c.add(peer.exchange(t1, out, back)).unwrap();
        }
        let e = c.estimate().unwrap();
        assert!((e.offset_ns - 2.5e9).abs() < 1_000.0, "{e:?}");
        assert!(e.uncertainty_ns < 1_000_000.0, "{e:?}");
    }
}
