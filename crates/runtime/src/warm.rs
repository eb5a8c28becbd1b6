//! When to keep a core awake (issue 21): the policy of the keep-warm service, without I/O.
//!
//! A loop at 30 Hz sleeps 33 ms between frames. On a virtual machine an idle vCPU halts and
//! its host thread blocks; the next frame's wake-up then waits for the host to run that thread
//! again, which is where the pipeline's tail at 30 Hz comes from (at 400 Hz the cores never
//! get that far into idle). The keep-warm service runs, on each core, a thread of the idle
//! scheduling class (`SCHED_IDLE`: it runs only when nothing else wants the core, and is
//! preempted at once when something does) that spins through a window around each trigger
//! and sleeps the rest of the period.
//!
//! [`Phase`] learns the trigger's period and phase from the trigger stamps; [`Window`] says,
//! for an instant, whether to spin and until when, or to sleep and until when. Both take the
//! time as an argument: no clock is read here.

/// The trigger's period and phase, learned from its stamps.
#[derive(Debug, Clone, PartialEq)]
pub struct Phase {
    nominal_ns: u64,
    last_ns: Option<u64>,
    /// The last intervals between stamps (at most [`Phase::KEEP`]), ns.
    intervals: Vec<u64>,
}

impl Phase {
    /// Intervals kept for the period's median.
    pub const KEEP: usize = 15;

    /// A phase whose period is `nominal_ns` until stamps say otherwise.
    pub fn new(nominal_ns: u64) -> Self {
        Self {
            nominal_ns: nominal_ns.max(1),
            last_ns: None,
            intervals: Vec::with_capacity(Self::KEEP),
        }
    }

    /// A trigger stamped `t_ns`. A stamp not after the last one (a restarted plant, a
    /// reordered delivery) restarts the phase from it; an interval longer than four nominal
    /// periods (a pause) sets the phase without entering the period's median.
    pub fn on_trigger(&mut self, t_ns: u64) {
        match self.last_ns {
            Some(last) if t_ns > last => {
                let dt = t_ns - last;
                if dt <= 4 * self.nominal_ns {
                    if self.intervals.len() == Self::KEEP {
                        self.intervals.remove(0);
                    }
                    self.intervals.push(dt);
                }
            }
            Some(_) => self.intervals.clear(),
            None => {}
        }
        self.last_ns = Some(t_ns);
    }

    /// The period: the median of the recent intervals, or the nominal one before three.
    pub fn period_ns(&self) -> u64 {
        if self.intervals.len() < 3 {
            return self.nominal_ns;
        }
        let mut v = self.intervals.clone();
        v.sort_unstable();
        v[v.len() / 2]
    }

    /// The last trigger's stamp.
    pub fn last_ns(&self) -> Option<u64> {
        self.last_ns
    }
}

/// What a keep-warm thread does now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// Spin until this instant, ns.
    Spin { until_ns: u64 },
    /// Sleep until this instant, ns.
    Sleep { until_ns: u64 },
}

/// The window kept warm around each trigger: from `lead_ns` before it to `hold_ns` after it
/// (the frame's way through the pipeline).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    pub lead_ns: u64,
    pub hold_ns: u64,
}

impl Window {
    /// With no trigger seen for this many periods, the threads stop spinning and look again
    /// every period (the set is paused or stopped).
    pub const STALE_PERIODS: u64 = 8;

    /// The share of each period spent spinning.
    pub fn duty(&self, period_ns: u64) -> f64 {
        ((self.lead_ns + self.hold_ns) as f64 / period_ns.max(1) as f64).min(1.0)
    }

    /// What to do at `now_ns` given the trigger's `phase`.
    pub fn step(&self, phase: &Phase, now_ns: u64) -> Step {
        let period = phase.period_ns();
        let Some(last) = phase.last_ns() else {
            return Step::Sleep {
                until_ns: now_ns + period,
            };
        };
        if now_ns < last {
            // a stamp from the future (clocks of another host): wait for it
            return Step::Sleep { until_ns: last };
        }
        let since = now_ns - last;
        if since > Self::STALE_PERIODS * period {
            return Step::Sleep {
                until_ns: now_ns + period,
            };
        }
        if self.lead_ns + self.hold_ns >= period {
            // the windows overlap: spin through the whole period
            return Step::Spin {
                until_ns: now_ns + period,
            };
        }
        // the trigger of this window: the last one, or one predicted after it
        let k = since / period;
        let due = last + k * period;
        if now_ns < due + self.hold_ns {
            return Step::Spin {
                until_ns: due + self.hold_ns,
            };
        }
        let next = due + period;
        if now_ns + self.lead_ns >= next {
            Step::Spin {
                until_ns: next + self.hold_ns,
            }
        } else {
            Step::Sleep {
                until_ns: next - self.lead_ns,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const P: u64 = 33_333_333;

    fn learned(from: u64, n: u64, period: u64) -> Phase {
        let mut p = Phase::new(P);
        for i in 0..n {
            p.on_trigger(from + i * period);
        }
        p
    }

    #[test]
    fn the_period_is_the_median_of_the_stamps_and_survives_pauses_and_restarts() {
        let mut p = Phase::new(P);
        assert_eq!(p.period_ns(), P);
        // a plant at 29.8 Hz, one stamp 2 ms late
        let period = 33_557_047;
        for i in 0..10 {
            p.on_trigger(1_000 * MS + i * period + if i == 5 { 2 * MS } else { 0 });
        }
        assert_eq!(p.period_ns(), period);
        // a pause: the phase moves, the period stays
        p.on_trigger(5_000 * MS);
        assert_eq!(p.period_ns(), period);
        assert_eq!(p.last_ns(), Some(5_000 * MS));
        // a restarted plant stamping earlier: the phase restarts, the nominal period returns
        p.on_trigger(10 * MS);
        assert_eq!((p.period_ns(), p.last_ns()), (P, Some(10 * MS)));
    }

    #[test]
    fn threads_spin_around_each_trigger_and_sleep_between() {
        let w = Window {
            lead_ns: MS,
            hold_ns: 4 * MS,
        };
        let t0 = 1_000 * MS;
        let p = learned(t0, 5, P);
        let last = t0 + 4 * P;
        // just after the last trigger: spin out its window
        assert_eq!(
            w.step(&p, last + MS),
            Step::Spin {
                until_ns: last + 4 * MS
            }
        );
        // between triggers: sleep to the next one's lead
        assert_eq!(
            w.step(&p, last + 10 * MS),
            Step::Sleep {
                until_ns: last + P - MS
            }
        );
        // inside the lead: spin through the next trigger's window
        assert_eq!(
            w.step(&p, last + P - MS / 2),
            Step::Spin {
                until_ns: last + P + 4 * MS
            }
        );
        // a trigger not yet seen is predicted: three periods on, the same windows
        assert_eq!(
            w.step(&p, last + 3 * P + 2 * MS),
            Step::Spin {
                until_ns: last + 3 * P + 4 * MS
            }
        );
        // the duty: 5 ms of each 33.3
        assert!((w.duty(P) - 0.15).abs() < 1e-6);
    }

    #[test]
    fn no_trigger_or_a_stopped_one_means_no_spinning() {
        let w = Window {
            lead_ns: MS,
            hold_ns: 4 * MS,
        };
        let p = Phase::new(P);
        assert_eq!(
            w.step(&p, 7 * MS),
            Step::Sleep {
                until_ns: 7 * MS + P
            }
        );
        let p = learned(1_000 * MS, 5, P);
        let stale = 1_000 * MS + 4 * P + 9 * P;
        assert_eq!(
            w.step(&p, stale),
            Step::Sleep {
                until_ns: stale + P
            }
        );
        // a stamp ahead of this clock is waited for
        assert_eq!(
            w.step(&p, 500 * MS),
            Step::Sleep {
                until_ns: 1_000 * MS + 4 * P
            }
        );
        // windows that cover the period: spin throughout
        let wide = Window {
            lead_ns: 20 * MS,
            hold_ns: 20 * MS,
        };
        assert!(matches!(
            wide.step(&p, 1_000 * MS + 4 * P + MS),
            Step::Spin { .. }
        ));
        assert_eq!(wide.duty(P), 1.0);
    }
}
