//! The dashboard's state, without I/O: what the supervisor's status, the loop's messages and
//! the event log said, and what a key means. Every instant is passed in (an injected clock),
//! so the tests need no set and no terminal.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use dualcam_ipc::{ControllerState, FlightMode, PoseEstimate, ServiceStatus, Trace, name_str};
use dualcam_runtime::latency::{STAGES, stages_of};

/// One service's row.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Row {
    pub name: String,
    /// The host it runs on (a split set's part; empty otherwise).
    pub host: String,
    /// Another host's service, reported by that host's supervisor (its pid is not ours).
    pub remote: bool,
    pub pid: u32,
    /// Controller generation (0 for the others).
    pub generation: u32,
    pub state: &'static str,
    pub restarts: u32,
    pub core: i32,
    pub priority: i32,
    pub loop_hz: f32,
    pub misses: u64,
    pub dropped: u64,
    /// Share of one core over the last refresh, %.
    pub cpu_pct: Option<f64>,
    /// Its warm standby, in words (`-` without one).
    pub standby: String,
    /// Standbys promoted in its place.
    pub promotions: u32,
}

impl Row {
    /// The row of a status entry.
    pub fn of(s: &ServiceStatus) -> Self {
        Self {
            name: name_str(&s.name),
            host: name_str(&s.host),
            remote: s.remote == 1,
            pid: s.pid,
            generation: s.generation,
            state: s.state_word(),
            restarts: s.restarts,
            core: s.core_applied,
            priority: s.priority_applied,
            loop_hz: s.loop_hz,
            misses: s.deadline_misses,
            dropped: s.dropped,
            cpu_pct: None,
            standby: s.standby_words(),
            promotions: s.promotions,
        }
    }

    /// Whether `s` swaps this service (a controller: it has a generation).
    pub fn swappable(&self) -> bool {
        self.generation > 0
    }
}

/// What the user asked for, once confirmed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Action {
    Restart(String),
    Swap(String),
    Stop,
    Quit,
}

impl Action {
    fn question(&self) -> String {
        match self {
            Action::Restart(n) => format!("restart {n}? y/n"),
            Action::Swap(n) => {
                format!("hot-swap {n} (a new generation in shadow, then a switch)? y/n")
            }
            Action::Stop => "stop the whole set? y/n".into(),
            Action::Quit => "quit".into(),
        }
    }
}

/// A key press, as the dashboard reads them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    Up,
    Down,
    Esc,
    Enter,
    Char(char),
}

/// Per stage (and end to end): p50 and p99 of the last second, µs.
pub type StageRow = (&'static str, f64, f64);

/// Seconds of history in the sparkline.
pub const SPARK_SECONDS: usize = 60;

/// The dashboard.
#[derive(Debug, Default)]
pub struct Dash {
    pub rows: Vec<Row>,
    /// The supervisor's one-line status (`9 services, 42 s`).
    pub headline: String,
    /// The supervisor's end-to-end p50/p99 of its last second, µs.
    pub e2e: (f32, f32),
    /// End-to-end p50 per second, the last minute, µs (oldest first).
    pub spark: VecDeque<u64>,
    /// Its p99 likewise.
    pub spark_p99: VecDeque<u64>,
    traces: VecDeque<(Instant, Trace)>,
    pub pose: Option<PoseEstimate>,
    pub controller: Option<ControllerState>,
    /// The transmitter's flying generation.
    pub flying_generation: Option<u32>,
    /// A swap in progress: its service and last message.
    pub swap: Option<(String, String)>,
    /// The last events, newest last.
    pub events: VecDeque<String>,
    pub selected: usize,
    /// An action waiting for y/n.
    pub confirm: Option<Action>,
    /// One line of feedback (the answer to the last action).
    pub notice: String,
    /// Set when the supervisor is gone: the set stopped under the dashboard.
    pub gone: Option<String>,
    /// The set's stop, once the event log has it (its reason).
    pub stopping: Option<String>,
    last_spark: Option<Instant>,
}

/// Events kept for the events pane.
const EVENTS_KEPT: usize = 50;

impl Dash {
    /// A status answer arrived at `now`.
    pub fn on_status(&mut self, headline: String, rows: Vec<Row>, e2e: (f32, f32), now: Instant) {
        let name = self.rows.get(self.selected).map(|r| r.name.clone());
        self.rows = rows;
        // keep the selection on the same service when rows come and go
        if let Some(n) = name
            && let Some(i) = self.rows.iter().position(|r| r.name == n)
        {
            self.selected = i;
        }
        self.selected = self.selected.min(self.rows.len().saturating_sub(1));
        self.headline = headline;
        self.e2e = e2e;
        self.gone = None;
        if self.notice.starts_with("no status") {
            self.notice.clear();
        }
        if self
            .last_spark
            .is_none_or(|t| now.duration_since(t) >= Duration::from_millis(950))
        {
            self.last_spark = Some(now);
            push_capped(&mut self.spark, e2e.0.max(0.0) as u64, SPARK_SECONDS);
            push_capped(&mut self.spark_p99, e2e.1.max(0.0) as u64, SPARK_SECONDS);
        }
    }

    /// An actuation's trace arrived at `now`.
    pub fn on_trace(&mut self, t: Trace, now: Instant) {
        self.traces.push_back((now, t));
        self.forget(now);
    }

    fn forget(&mut self, now: Instant) {
        while self
            .traces
            .front()
            .is_some_and(|(at, _)| now.duration_since(*at) > Duration::from_secs(1))
        {
            self.traces.pop_front();
        }
    }

    /// Per stage and end to end: p50 and p99 over the traces of the last second.
    pub fn stages(&mut self, now: Instant) -> Vec<StageRow> {
        self.forget(now);
        let mut per: Vec<Vec<u64>> = vec![Vec::new(); STAGES.len()];
        for (_, t) in &self.traces {
            for (i, v) in stages_of(t).into_iter().enumerate() {
                if let Some(v) = v {
                    per[i].push(v);
                }
            }
        }
        STAGES
            .iter()
            .zip(per)
            .map(|(name, mut v)| {
                v.sort_unstable();
                (*name, quantile(&v, 0.5), quantile(&v, 0.99))
            })
            .collect()
    }

    /// An event line of the supervisor's log (JSON), in order.
    pub fn on_event(&mut self, line: &str) {
        let Ok(e) = serde_json::from_str::<dualcam_supervisor::events::Event>(line) else {
            return;
        };
        if let dualcam_supervisor::events::Event::Swap {
            service,
            phase,
            message,
        } = &e
        {
            use dualcam_supervisor::events::SwapPhase;
            self.swap = match phase {
                SwapPhase::Started | SwapPhase::Progress => {
                    Some((service.clone(), message.clone()))
                }
                SwapPhase::Done
                | SwapPhase::Aborted
                | SwapPhase::Refused
                | SwapPhase::RolledBack => None,
            };
        }
        if let dualcam_supervisor::events::Event::Stop { reason, .. } = &e {
            self.stopping = Some(reason.clone());
        }
        push_capped(&mut self.events, e.human(), EVENTS_KEPT);
    }

    /// A status request failed: once the set is stopping that is its end, before it a
    /// passing hiccup.
    pub fn on_no_status(&mut self, why: String) {
        match &self.stopping {
            Some(reason) => self.on_gone(format!("the set stopped ({reason})")),
            None => self.notice = format!("no status: {why}"),
        }
    }

    /// The supervisor did not answer: the set is gone (or going).
    pub fn on_gone(&mut self, why: String) {
        self.gone = Some(why);
        for r in &mut self.rows {
            r.state = "down";
            r.loop_hz = 0.0;
            r.cpu_pct = None;
        }
        self.confirm = None;
    }

    /// The flight: mode, mission step, pose against set-point.
    pub fn flight_line(&self) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(c) = &self.controller {
            let mode = FlightMode::from_u8(c.mode).map_or("?".to_string(), |m| format!("{m:?}"));
            out.push(format!(
                "mode {mode}, mission step {} ({:.1} s in), generation {}",
                c.mission_step, c.step_elapsed_s, c.generation
            ));
            out.push(format!(
                "set-point  x {:+.3}  y {:+.3}  z {:+.3} m  yaw {:+.1}°",
                c.setpoint[0],
                c.setpoint[1],
                c.setpoint[2],
                c.setpoint[3].to_degrees()
            ));
        }
        match &self.pose {
            Some(p) if p.valid == 1 => {
                out.push(format!(
                    "pose       x {:+.3}  y {:+.3}  z {:+.3} m  yaw {:+.1}°  quality {:.2}{}",
                    p.position[0],
                    p.position[1],
                    p.position[2],
                    p.yaw_pitch_roll[0].to_degrees(),
                    p.quality,
                    if p.fallback == 1 {
                        "  (ground-only fallback)"
                    } else {
                        ""
                    }
                ));
                if let Some(c) = &self.controller {
                    let d: f64 = (0..3)
                        .map(|k| (p.position[k] - c.setpoint[k]).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    out.push(format!("off the set-point by {:.1} cm", d * 100.0));
                }
            }
            Some(_) => out.push("pose       invalid (blobs missing)".into()),
            None => out.push("pose       none yet".into()),
        }
        let flying = self
            .flying_generation
            .map_or("-".to_string(), |g| g.to_string());
        out.push(match &self.swap {
            Some((s, m)) => format!("flying generation {flying}; swapping {s}: {m}"),
            None => format!("flying generation {flying}; no swap in progress"),
        });
        out
    }

    /// A key: moves the selection, asks for a confirmation, or returns the confirmed action.
    pub fn on_key(&mut self, k: Key) -> Option<Action> {
        if let Some(a) = self.confirm.take() {
            return match k {
                Key::Char('y') | Key::Char('Y') | Key::Enter => Some(a),
                _ => {
                    self.notice = "cancelled".into();
                    None
                }
            };
        }
        let selected = self.rows.get(self.selected).cloned();
        match k {
            Key::Up | Key::Char('k') => {
                self.selected = self.selected.saturating_sub(1);
                None
            }
            Key::Down | Key::Char('j') => {
                if self.selected + 1 < self.rows.len() {
                    self.selected += 1;
                }
                None
            }
            Key::Char('q') | Key::Esc => Some(Action::Quit),
            _ if self.gone.is_some() => {
                self.notice = "the set is not running; q quits".into();
                None
            }
            Key::Char('r') => {
                match selected {
                    Some(r) => self.ask(Action::Restart(r.name)),
                    None => self.notice = "no service to restart".into(),
                }
                None
            }
            Key::Char('s') => {
                match selected {
                    Some(r) if r.swappable() => self.ask(Action::Swap(r.name)),
                    Some(r) => {
                        self.notice =
                            format!("{} is not a controller: s swaps a controller", r.name)
                    }
                    None => self.notice = "no service to swap".into(),
                }
                None
            }
            Key::Char('x') => {
                self.ask(Action::Stop);
                None
            }
            _ => None,
        }
    }

    fn ask(&mut self, a: Action) {
        self.notice = a.question();
        self.confirm = Some(a);
    }
}

fn push_capped<T>(q: &mut VecDeque<T>, v: T, cap: usize) {
    q.push_back(v);
    while q.len() > cap {
        q.pop_front();
    }
}

/// The `q` quantile of sorted nanoseconds, in µs (0 when empty).
fn quantile(sorted: &[u64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() as f64 * q).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i] as f64 / 1e3
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn rows() -> Vec<Row> {
        ["camera-ground", "controller", "transmitter"]
            .iter()
            .enumerate()
            .map(|(i, n)| Row {
                name: n.to_string(),
                pid: 100 + i as u32,
                generation: u32::from(*n == "controller"),
                state: "up",
                loop_hz: 30.0,
                ..Row::default()
            })
            .collect()
    }

    #[test]
    fn another_hosts_service_names_its_host_and_is_marked_remote() {
        use dualcam_ipc::{STATE_UNREACHABLE, ServiceStatus, fixed_name};
        let r = Row::of(&ServiceStatus {
            name: fixed_name("camera-onboard"),
            host: fixed_name("vehicle"),
            remote: 1,
            state: STATE_UNREACHABLE,
            pid: 42,
            ..Default::default()
        });
        assert_eq!(
            (r.name.as_str(), r.host.as_str(), r.remote, r.state),
            ("camera-onboard", "vehicle", true, "unreachable")
        );
        let local = Row::of(&ServiceStatus {
            name: fixed_name("estimator"),
            state: 2,
            ..Default::default()
        });
        assert!(!local.remote && local.host.is_empty() && local.state == "up");
    }

    #[test]
    fn destructive_keys_ask_first_and_anything_but_yes_cancels() {
        let mut d = Dash::default();
        let t = Instant::now();
        d.on_status("3 services".into(), rows(), (900.0, 1400.0), t);
        assert_eq!(d.on_key(Key::Char('r')), None);
        assert_eq!(d.notice, "restart camera-ground? y/n");
        assert_eq!(d.on_key(Key::Char('n')), None);
        assert_eq!(d.notice, "cancelled");
        assert_eq!(d.on_key(Key::Char('x')), None);
        assert_eq!(d.on_key(Key::Char('y')), Some(Action::Stop));
        // the swap needs a controller
        assert_eq!(d.on_key(Key::Char('s')), None);
        assert!(d.notice.contains("not a controller"), "{}", d.notice);
        d.on_key(Key::Down);
        d.on_key(Key::Char('s'));
        assert_eq!(
            d.on_key(Key::Enter),
            Some(Action::Swap("controller".into()))
        );
        assert_eq!(d.on_key(Key::Char('q')), Some(Action::Quit));
    }

    #[test]
    fn the_selection_follows_its_service_and_stays_in_range() {
        let mut d = Dash::default();
        let t = Instant::now();
        d.on_status(String::new(), rows(), (0.0, 0.0), t);
        d.on_key(Key::Down);
        d.on_key(Key::Down);
        d.on_key(Key::Down);
        assert_eq!(d.selected, 2);
        // the first row goes away: the selection stays on transmitter
        let mut r = rows();
        r.remove(0);
        d.on_status(String::new(), r, (0.0, 0.0), t);
        assert_eq!(d.rows[d.selected].name, "transmitter");
        d.on_status(String::new(), Vec::new(), (0.0, 0.0), t);
        assert_eq!(d.selected, 0);
        assert_eq!(d.on_key(Key::Char('r')), None);
        assert_eq!(d.notice, "no service to restart");
    }

    #[test]
    fn stage_percentiles_cover_the_last_second_only() {
        let mut d = Dash::default();
        let t0 = Instant::now();
        let tr = |seq: u64, e2e: u64| Trace {
            seq,
            capture_ns: 1_000,
            publish_ns: 1_000 + e2e / 4,
            tracked_ns: 1_000 + e2e / 2,
            estimated_ns: 1_000 + e2e / 2,
            controlled_ns: 1_000 + e2e / 2,
            transmitted_ns: 1_000 + e2e,
        };
        // an old, slow one, then 100 of 1 ms
        d.on_trace(tr(0, 50_000_000), t0);
        let t1 = t0 + Duration::from_millis(1500);
        for i in 0..100 {
            d.on_trace(tr(i + 1, 1_000_000), t1);
        }
        let s = d.stages(t1);
        let e2e = s.iter().find(|r| r.0 == "end-to-end").unwrap();
        assert_eq!((e2e.1, e2e.2), (1000.0, 1000.0));
        // a second later nothing is left
        let s = d.stages(t1 + Duration::from_millis(1100));
        assert!(s.iter().all(|r| r.1 == 0.0));
    }

    #[test]
    fn the_sparkline_takes_one_point_a_second_and_a_minute_of_them() {
        let mut d = Dash::default();
        let t0 = Instant::now();
        for i in 0..200u64 {
            // refreshed every 500 ms
            d.on_status(
                String::new(),
                rows(),
                (i as f32, 0.0),
                t0 + Duration::from_millis(500 * i),
            );
        }
        assert_eq!(d.spark.len(), SPARK_SECONDS);
        assert_eq!(*d.spark.back().unwrap(), 198);
    }

    #[test]
    fn a_swap_shows_until_it_ends_and_a_gone_set_refuses_actions() {
        let mut d = Dash::default();
        d.on_status(String::new(), rows(), (0.0, 0.0), Instant::now());
        d.on_event(r#"{"event":"swap","service":"controller","phase":"started","message":"generation 2 in shadow","t":1,"unix":1}"#);
        assert!(
            d.flight_line()
                .last()
                .unwrap()
                .contains("swapping controller")
        );
        d.on_event(r#"{"event":"swap","service":"controller","phase":"done","message":"flying 2","t":2,"unix":2}"#);
        assert!(
            d.flight_line()
                .last()
                .unwrap()
                .contains("no swap in progress")
        );
        assert_eq!(d.events.len(), 2);
        d.on_event("not json");
        assert_eq!(d.events.len(), 2);
        d.on_no_status("no answer".into());
        assert!(d.gone.is_none(), "a failed request alone is no stop");
        d.on_event(r#"{"event":"stop","reason":"dualcam stop","detail":null,"t":3,"unix":3}"#);
        d.on_no_status("no answer".into());
        assert_eq!(d.gone.as_deref(), Some("the set stopped (dualcam stop)"));
        assert!(d.rows.iter().all(|r| r.state == "down"));
        assert_eq!(d.on_key(Key::Char('x')), None);
        assert!(d.notice.contains("not running"));
        assert_eq!(d.on_key(Key::Char('q')), Some(Action::Quit));
    }
}
