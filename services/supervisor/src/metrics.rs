//! Metrics and status while the set runs: the tracking error of the poses against the
//! plant's truth, the latency histograms from what the transmitter sent (`transmitted`), each service's
//! loop rate, the control service's status table and the console's status line.

use std::collections::VecDeque;
use std::path::Path;
use std::time::Instant;

use dualcam_ipc::{Actuation, PlantState, PoseEstimate, RoverState, ServiceStatus, fixed_name};
use dualcam_model::rover::RoverSpec;
use dualcam_rover::Motion;
use dualcam_runtime::latency::{Latency, LatencyLogError, Percentiles};

use crate::policy::{Slot, StandbyState, State};

/// Truth and pose bookkeeping, latency, and per-service loop rates.
pub struct Metrics {
    truth: VecDeque<PlantState>,
    /// The newest truth of the robot carrying the ground camera, its instant (ns) and its
    /// platform (size x, y and top in R, m).
    rover: Option<(Motion, u64, [f64; 3])>,
    /// The set runs a robot: truths before its first state are not compared.
    robot_expected: bool,
    /// The plant's first and newest simulated instants seen, ns.
    truth_from_ns: Option<u64>,
    truth_to_ns: Option<u64>,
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

/// How long a robot set's truth waits for the robot's first state, ns of the plant's time.
pub const ROBOT_GRACE_NS: u64 = 2_000_000_000;

/// How many truth states are kept to match poses against (a pose is a few frames old).
const TRUTH_RING: usize = 64;

impl Metrics {
    /// Metrics for `services` services; the latency interval log goes to `hlog`.
    pub fn new(services: usize, hlog: &Path, tag: &str) -> Result<Self, LatencyLogError> {
        Ok(Self {
            truth: VecDeque::with_capacity(TRUTH_RING),
            rover: None,
            robot_expected: false,
            truth_from_ns: None,
            truth_to_ns: None,
            err_sum: 0.0,
            err_max: 0.0,
            err_n: 0,
            window: Vec::new(),
            latency: Latency::with_log(dualcam_runtime::now_ns(), hlog, tag)?,
            last_e2e: (0.0, 0.0),
            loop_hz: vec![0.0; services],
            prev_cycles: vec![None; services],
        })
    }

    /// The set runs a robot (`dualcam-robot`): the truth is seen from it, and not before its
    /// first state.
    pub fn expect_robot(&mut self) {
        self.robot_expected = true;
    }

    /// A state of the robot carrying the ground camera (its truth; a bad one is left out).
    pub fn on_rover(&mut self, r: &RoverState) {
        if r.truth_known == 1
            && r.platform.iter().all(|v| v.is_finite())
            && let Some(m) = Motion::from_wire(&r.truth)
        {
            self.rover = Some((m, r.sim_time_ns, r.platform));
        }
    }

    /// The plant's truth `s` as the cameras see it: in the robot's frame R when a robot
    /// carries them (R at the truth's instant, carried on from the robot's newest state),
    /// its velocity the one relative to what is under it (the platform's, or the floor's
    /// in R's axes), so that a vehicle resting on either is still. `None` while a set with
    /// a robot has had no state of it yet.
    pub fn seen(&self, s: &PlantState) -> Option<PlantState> {
        let Some((m, at, platform)) = self.rover else {
            return (!self.robot_expected || self.robot_missing()).then_some(*s);
        };
        let dt = (s.sim_time_ns as f64 - at as f64) * 1e-9;
        let m = m.carried(dt, dualcam_rover::frames::CARRY_S);
        let (p, v) = (s.position.into(), s.velocity.into());
        let spec = RoverSpec {
            platform_size: [platform[0], platform[1]],
            platform_z: platform[2],
            ..RoverSpec::default()
        };
        let velocity = if dualcam_rover::surface(&spec, &m, &p).platform {
            m.velocity_to_rover(&p, &v)
        } else {
            m.vector_to_rover(&v)
        };
        Some(PlantState {
            position: m.point_to_rover(&p).into(),
            velocity: velocity.into(),
            yaw_pitch_roll: [
                m.yaw_to_rover(s.yaw_pitch_roll[0]),
                s.yaw_pitch_roll[1],
                s.yaw_pitch_roll[2],
            ],
            ..*s
        })
    }

    /// A set with a robot whose robot has published nothing through [`ROBOT_GRACE_NS`] of
    /// the plant's time: its truth is compared as it is (in W), and the supervisor says so.
    pub fn robot_missing(&self) -> bool {
        self.robot_expected
            && self.rover.is_none()
            && self
                .truth_from_ns
                .zip(self.truth_to_ns)
                .is_some_and(|(a, b)| b.saturating_sub(a) > ROBOT_GRACE_NS)
    }

    /// A truth state of the plant arrived (before [`Self::seen`]): its instant, for
    /// [`Self::robot_missing`].
    pub fn on_plant_time(&mut self, sim_time_ns: u64) {
        self.truth_from_ns.get_or_insert(sim_time_ns);
        self.truth_to_ns = Some(sim_time_ns);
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
            let rows: Vec<(&str, State, u32)> = slots
                .iter()
                .map(|s| (s.plan.name.as_str(), s.state, s.restarts))
                .collect();
            let e2e = Percentiles::of(self.latency.total(5));
            status_line(elapsed_s, &rows, &self.window, e2e)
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
/// The once-a-second status line (no I/O): how many services are up, naming only those that
/// are not or were restarted; the mean pose error of the poses of the last second, or that
/// none came; the end-to-end latency so far, or that no command has been transmitted yet.
pub fn status_line(
    elapsed_s: f64,
    services: &[(&str, State, u32)],
    pose_errors_cm: &[f64],
    e2e: Percentiles,
) -> String {
    let up = services.iter().filter(|(_, s, _)| *s == State::Up).count();
    let mut odd: Vec<String> = services
        .iter()
        .filter(|(_, s, r)| *s != State::Up || *r > 0)
        .map(|(name, s, r)| match r {
            0 => format!("{name} {}", state_word(*s)),
            r => format!("{name} {} (restarts {r})", state_word(*s)),
        })
        .collect();
    let mut services_part = format!("{up}/{} up", services.len());
    if !odd.is_empty() {
        odd.sort();
        services_part += &format!(": {}", odd.join(", "));
    }
    let pose = match pose_errors_cm.len() {
        0 => "no pose this second (the vehicle out of view?)".to_string(),
        n => format!(
            "pose error {:.2} cm ({n} poses)",
            pose_errors_cm.iter().sum::<f64>() / n as f64
        ),
    };
    let latency = if e2e.count == 0 {
        "no command transmitted yet".to_string()
    } else {
        format!("end-to-end p50 {:.0} µs p99 {:.0} µs", e2e.p50, e2e.p99)
    };
    format!("t={elapsed_s:>4.0}s | {services_part} | {pose} | {latency}")
}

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

#[cfg(test)]
mod status_line_tests {
    use super::*;

    #[test]
    fn a_healthy_set_is_counted_and_only_what_is_odd_is_named() {
        let e2e = Percentiles {
            count: 10,
            p50: 1200.0,
            p99: 4800.0,
            ..Percentiles::default()
        };
        let all_up = [("plant", State::Up, 0), ("controller", State::Up, 0)];
        assert_eq!(
            status_line(12.0, &all_up, &[1.0, 2.0], e2e),
            "t=  12s | 2/2 up | pose error 1.50 cm (2 poses) | end-to-end p50 1200 µs p99 4800 µs"
        );
        let odd = [
            ("plant", State::Up, 0),
            ("transmitter", State::Up, 1),
            (
                "camera-ground",
                State::Backoff {
                    until: std::time::Instant::now(),
                },
                2,
            ),
        ];
        let line = status_line(3.0, &odd, &[], Percentiles::default());
        assert_eq!(
            line,
            "t=   3s | 2/3 up: camera-ground backoff (restarts 2), transmitter up (restarts 1) | no pose this second (the vehicle out of view?) | no command transmitted yet"
        );
        assert!(!line.contains("NaN"));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualcam_ipc::RoverMotion;

    #[test]
    fn on_a_robot_the_truth_is_compared_where_the_poses_are_in_its_frame() {
        let dir = tempfile::tempdir().unwrap();
        let mut m = Metrics::new(1, &dir.path().join("l.hlog"), "t").unwrap();
        let truth = PlantState {
            sim_time_ns: 2_000_000_000,
            position: [3.0, 1.0, 1.25],
            velocity: [0.3, 0.0, 0.0],
            yaw_pitch_roll: [0.1, 0.0, 0.0],
            ..PlantState::default()
        };
        // no robot: as it is
        assert_eq!(m.seen(&truth), Some(truth));
        // a robot at (2.9, 1, 0.25) driving along x at 0.3 m/s, its state 10 ms old
        let robot = RoverState {
            sim_time_ns: 1_990_000_000,
            truth: RoverMotion {
                origin: [2.897, 1.0, 0.25],
                velocity: [0.3, 0.0, 0.0],
                ..RoverMotion::default()
            },
            platform: [0.6, 0.6, 0.4],
            truth_known: 1,
            ..RoverState::default()
        };
        // a set with a robot compares nothing before its first state
        let mut waiting = Metrics::new(1, &dir.path().join("w.hlog"), "t").unwrap();
        waiting.expect_robot();
        waiting.on_plant_time(0);
        waiting.on_plant_time(truth.sim_time_ns);
        assert_eq!(waiting.seen(&truth), None);
        // a robot that never publishes: after 2 s the truth is compared as it is, and said
        assert!(!waiting.robot_missing());
        waiting.on_plant_time(truth.sim_time_ns + 1);
        assert!(waiting.robot_missing());
        assert_eq!(waiting.seen(&truth), Some(truth));
        m.on_rover(&robot);
        let s = m.seen(&truth).unwrap();
        let want = [0.1, 0.0, 1.0];
        assert!(
            (0..3).all(|k| (s.position[k] - want[k]).abs() < 1e-9),
            "{s:?}"
        );
        assert!(s.velocity.iter().all(|v| v.abs() < 1e-9), "{s:?}");
        // a pose there is a millimetre-level match, not the metres to W's origin
        m.on_truth(&s);
        m.on_pose(&PoseEstimate {
            sim_time_ns: truth.sim_time_ns,
            position: [0.1, 0.0, 1.0],
            valid: 1,
            ..PoseEstimate::default()
        });
        assert!(m.tracking_error().1 < 1e-6);
        // a robot's state that is not finite is left out
        m.on_rover(&RoverState {
            truth: RoverMotion {
                yaw: f64::NAN,
                ..RoverMotion::default()
            },
            truth_known: 1,
            ..RoverState::default()
        });
        assert_eq!(m.seen(&truth), Some(s));
        // fallen to the floor beside the driving robot: still, as the floor is
        let fallen = PlantState {
            position: [4.0, 1.0, 0.0],
            velocity: [0.0; 3],
            ..truth
        };
        let f = m.seen(&fallen).unwrap();
        assert!(
            f.velocity.iter().all(|v| v.abs() < 1e-12) && f.position[2] < -0.2,
            "{f:?}"
        );
    }
}
