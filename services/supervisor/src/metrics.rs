//! Metrics and status while the set runs: the tracking error of the poses against the
//! plant's truth, the latency histograms from what the transmitter sent (`transmitted`), each service's
//! loop rate, the control service's status table and the console's status line.

use std::collections::VecDeque;
use std::path::Path;
use std::time::Instant;

use dualcam_ipc::{Actuation, PlantState, PoseEstimate, ServiceStatus, fixed_name};
use dualcam_runtime::latency::{Latency, Percentiles};

use crate::policy::{Slot, StandbyState, State};

/// Truth and pose bookkeeping, latency, and per-service loop rates.
pub struct Metrics {
    truth: VecDeque<PlantState>,
    err_sum: f64,
    err_max: f64,
    pub err_n: u64,
    /// Errors since the last status line, cm.
    window: Vec<f64>,
    pub latency: Latency,
    /// The last status interval's end-to-end p50/p99, µs.
    pub last_e2e: (f32, f32),
    /// Per service: its loop rate, and (cycles, when) at the last status.
    loop_hz: Vec<f32>,
    prev_cycles: Vec<Option<(u64, Instant)>>,
}

/// How many truth states are kept to match poses against (a pose is a few frames old).
const TRUTH_RING: usize = 64;

impl Metrics {
    /// Metrics for `services` services; the latency interval log goes to `hlog`.
    pub fn new(services: usize, hlog: &Path, tag: &str) -> Result<Self, String> {
        Ok(Self {
            truth: VecDeque::with_capacity(TRUTH_RING),
            err_sum: 0.0,
            err_max: 0.0,
            err_n: 0,
            window: Vec::new(),
            latency: Latency::with_log(dualcam_runtime::now_ns(), hlog, tag)
                .map_err(|e| e.to_string())?,
            last_e2e: (0.0, 0.0),
            loop_hz: vec![0.0; services],
            prev_cycles: vec![None; services],
        })
    }

    /// A truth state of the plant.
    pub fn on_truth(&mut self, s: &PlantState) {
        self.truth.push_back(*s);
        if self.truth.len() > TRUTH_RING {
            self.truth.pop_front();
        }
    }

    /// A pose: compared with the truth of its instant, when that is still held.
    pub fn on_pose(&mut self, p: &PoseEstimate) {
        if p.valid != 1 {
            return;
        }
        if let Some(t) = self.truth.iter().find(|t| t.sim_time_ns == p.sim_time_ns) {
            let e = (0..3)
                .map(|k| (p.position[k] - t.position[k]).powi(2))
                .sum::<f64>()
                .sqrt()
                * 100.0;
            self.err_sum += e;
            self.err_max = self.err_max.max(e);
            self.err_n += 1;
            self.window.push(e);
        }
    }

    /// A command as the transmitter sent it: its trace goes into the latency histograms.
    pub fn on_actuation(&mut self, a: &Actuation) {
        if a.trace.capture_ns != 0 {
            self.latency.record(&a.trace);
        }
    }

    /// Mean and max tracking error, cm (0 when nothing was compared).
    pub fn tracking_error(&self) -> (f64, f64) {
        if self.err_n == 0 {
            (0.0, 0.0)
        } else {
            (self.err_sum / self.err_n as f64, self.err_max)
        }
    }

    /// The once-a-second bookkeeping: loop rates, the latency interval; returns the status
    /// line when `line` is asked for.
    pub fn second(
        &mut self,
        slots: &[Slot],
        now: Instant,
        elapsed_s: f64,
        line: bool,
    ) -> Option<String> {
        let iv = Percentiles::of(self.latency.interval(5));
        self.last_e2e = (iv.p50 as f32, iv.p99 as f32);
        for (i, s) in slots.iter().enumerate() {
            if let Some(hb) = s.beat {
                if let Some((c, t)) = self.prev_cycles[i] {
                    let dt = now.duration_since(t).as_secs_f64();
                    if dt > 0.0 && hb.cycles >= c {
                        self.loop_hz[i] = ((hb.cycles - c) as f64 / dt) as f32;
                    }
                }
                self.prev_cycles[i] = Some((hb.cycles, now));
            }
        }
        self.latency.end_interval(dualcam_runtime::now_ns());
        let text = line.then(|| {
            let up: Vec<String> = slots
                .iter()
                .map(|s| {
                    let mark = state_word(s.state);
                    if s.restarts > 0 {
                        format!("{} {mark} (restarts {})", s.plan.name, s.restarts)
                    } else {
                        format!("{} {mark}", s.plan.name)
                    }
                })
                .collect();
            let mean = if self.window.is_empty() {
                f64::NAN
            } else {
                self.window.iter().sum::<f64>() / self.window.len() as f64
            };
            let e2e = Percentiles::of(self.latency.total(5));
            format!(
                "t={elapsed_s:>4.0}s | {} | pose error {mean:.2} cm ({} poses) | end-to-end p50 {:.0} µs p99 {:.0} µs",
                up.join(", "),
                self.window.len(),
                e2e.p50,
                e2e.p99
            )
        });
        self.window.clear();
        text
    }

    /// Every service's row, in the set's order.
    pub fn rows(&self, slots: &[Slot]) -> Vec<ServiceStatus> {
        slots
            .iter()
            .enumerate()
            .map(|(i, s)| self.status(i, s))
            .collect()
    }

    /// A service's row of the control service's status table.
    pub fn status(&self, i: usize, s: &Slot) -> ServiceStatus {
        let hb = s.beat.unwrap_or_default();
        let state = match s.state {
            State::Up => 2,
            State::Starting { .. } | State::Spawning | State::Stopping { .. } => 1,
            State::Backoff { .. } => 3,
            State::Pending | State::Down => 0,
        };
        ServiceStatus {
            name: fixed_name(&s.plan.name),
            pid: if s.alive { s.pid.unwrap_or(0) } else { 0 },
            generation: hb.generation,
            state,
            restarts: s.restarts,
            core_applied: hb.core_applied,
            priority_applied: hb.priority_applied,
            loop_hz: self.loop_hz[i],
            deadline_misses: hb.deadline_misses,
            dropped: hb.dropped,
            standby_pid: s.standby.pid.unwrap_or(0),
            standby_state: match s.standby.state {
                StandbyState::Ready => 2,
                StandbyState::Spawning | StandbyState::Starting { .. } => 1,
                _ => 0,
            },
            standby_generation: s.standby.generation,
            standby_lag_frames: s.standby.lag_frames.unwrap_or(-1),
            standby_beat_age_ms: s
                .standby
                .last_beat
                .map_or(-1, |t| t.elapsed().as_millis().min(i32::MAX as u128) as i32),
            promotions: s.promotions,
            ..Default::default()
        }
    }
}

/// The status line's word for a state.
pub fn state_word(s: State) -> &'static str {
    match s {
        State::Up => "up",
        State::Pending => "pending",
        State::Spawning | State::Starting { .. } => "starting",
        State::Stopping { .. } => "stopping",
        State::Backoff { .. } => "backoff",
        State::Down => "down",
    }
}
