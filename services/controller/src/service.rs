//! The controller process: poses in, commands out, one generation of a hot-swappable set.
//!
//! Each valid `PoseEstimate` is turned into the controller's `Estimate` (position, velocity,
//! Euler angles and their rates), stepped through the mission ([`Flight`]) with the time
//! since the previous pose's capture (1/30 s for the first), and answered by one
//! `ControlCommand` carrying the pose's trace (`controlled_ns` set) and this process's
//! generation; the transmitter forwards only the active generation. The flight's state
//! (`ControllerState`: mission step, mode, setpoint, the controller's own filter states) is
//! published after every command, for a successor to take over from. An invalid pose gets no
//! command: the transmitter's watchdog decides what the vehicle does without one.

use std::path::PathBuf;
use std::time::Duration;

use dualcam_ipc::{ControlCommand, ControllerKind, ControllerState, PoseEstimate, names};
use dualcam_model::QuadParams;
use dualcam_runtime::latency::{StageTimer, StageTimes};
use dualcam_runtime::{Actor, ActorSpec, Event, Exit, Flow, LoopCtx, Qos, Service, now_ns};
use nalgebra::Vector3;
use serde::Serialize;

use crate::Estimate;
use crate::config::ControllerConfig;
use crate::flight::Flight;
use crate::mission::Mission;

/// Arguments of `dualcam-controller`.
#[derive(Debug, Clone, clap::Args)]
pub struct ControllerArgs {
    /// The controller: pd, backstepping or feedback-linearising (default: the config's, else
    /// backstepping).
    #[arg(long, value_parser = dualcam_model::kind::parse)]
    pub controller: Option<ControllerKind>,
    /// A controller config (TOML: `controller` and gains, see
    /// `services/controller/src/config.rs`); without it the default gains.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The mission file (TOML, see `services/controller/src/mission.rs`).
    #[arg(long)]
    pub mission: PathBuf,
    /// This process's generation, from 1 (the transmitter forwards the active one).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub generation: u32,
    /// Take over from the running controller of this generation: start from its latest
    /// `ControllerState` (mission step, setpoint, filter states) instead of the mission's
    /// start, so that the switch is bumpless.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub restore_from: Option<u32>,
    /// The vehicle the controllers are designed on comes from the rig's `[vehicle]`.
    #[command(flatten)]
    pub rig: dualcam_model::rig::RigArg,
    /// The topic the poses come from: the estimator's (`pose`), or a filter's between it
    /// and the controller (a Python one: docs/python.md).
    #[arg(long, default_value = names::POSE, value_parser = parse_topic)]
    pub pose_topic: String,
    /// How long to wait for that state, ms.
    #[arg(long, default_value_t = 3000, value_parser = clap::value_parser!(u64).range(1..=600_000))]
    pub restore_timeout_ms: u64,
}

/// A topic: 1 to 64 of `[a-z0-9_/-]`, not starting or ending with `/`.
fn parse_topic(s: &str) -> Result<String, String> {
    let ok = |c: char| c.is_ascii_lowercase() || c.is_ascii_digit() || matches!(c, '_' | '-' | '/');
    if s.is_empty() || s.len() > 64 || !s.chars().all(ok) || s.starts_with('/') || s.ends_with('/')
    {
        return Err(format!(
            "{s:?} is not a topic: 1 to 64 of a-z 0-9 _ - /, no / at either end (pose, pose/filtered)"
        ));
    }
    Ok(s.to_string())
}

/// What the controller did, printed as one JSON line at the end.
#[derive(Debug, Default, Serialize)]
pub struct ControllerSummary {
    pub commands: u64,
    pub invalid_poses: u64,
    /// Poses not newer than one already flown (a repeat, a standby's re-send of a pose
    /// its dead active had published): answered once, never stepped twice.
    pub repeated_poses: u64,
    pub mission_step: usize,
    pub mission_done: bool,
    /// Wake: from the pose's publish to the start of the step; compute: to the command's
    /// publish.
    pub times: StageTimes,
}

/// The controller's estimate from a pose.
pub fn estimate_of(pose: &PoseEstimate) -> Estimate {
    let [yaw, pitch, roll] = pose.yaw_pitch_roll;
    Estimate {
        position: Vector3::from(pose.position),
        velocity: Vector3::from(pose.velocity),
        euler: Vector3::new(roll, pitch, yaw),
        euler_rates: Vector3::from(pose.angular_velocity),
        disturbance: Vector3::from(pose.disturbance),
    }
}

dualcam_runtime::ports! {
    /// The controller's ports.
    pub struct ControllerPorts(a: ControllerArgs) {
        inputs ControllerInput {
            /// The estimator's poses; a gap of 100 ms is a miss.
            Poses => poses: PoseEstimate = a.pose_topic.as_str(), Qos::STREAM,
                deadline Duration::from_millis(100);
        }
        polled {
            /// The state of the generation taken over from, read once at start-up.
            predecessor: ControllerState = names::CONTROLLER_STATE, Qos::LATEST,
                when a.restore_from.is_some();
        }
        outputs {
            /// One command per valid pose, with this generation.
            commands: ControlCommand = names::COMMAND, Qos::MULTI;
            /// The flight's state after every command, for a successor.
            state: ControllerState = names::CONTROLLER_STATE, Qos::LATEST;
        }
    }
}

/// The controller's state between poses.
pub struct ControllerService {
    generation: u32,
    flight: Flight,
    /// The generation to take over from, and how long to wait for its state.
    restore: Option<(u32, Duration)>,
    last_capture: Option<u64>,
    /// The newest command made and its flight state, sent or not (a standby's are
    /// suppressed until its promotion, when they are sent at once).
    last_out: Option<(ControlCommand, ControllerState)>,
    timer: StageTimer,
    s: ControllerSummary,
}

impl Service for ControllerService {
    const BINARY: &'static str = "dualcam-controller";
    const ABOUT: &'static str =
        "Flies a mission from the pose estimates; one controller generation";
    type Ports = ControllerPorts;
    type Summary = ControllerSummary;

    /// The mission read, and checked against the rig's view (`dualcam up --dry-run` too).
    fn check(a: &ControllerArgs) -> anyhow::Result<()> {
        Self::mission(a).map(|_| ())
    }

    fn spec(a: &ControllerArgs) -> ActorSpec {
        let mut spec = ActorSpec::new("controller", &format!("controller@{}", a.generation));
        spec.generation = a.generation;
        spec
    }

    fn start(a: &ControllerArgs) -> anyhow::Result<Self> {
        if a.restore_from == Some(a.generation) {
            anyhow::bail!(
                "--restore-from {}: a generation cannot take over from itself",
                a.generation
            );
        }
        let mission = Self::mission(a)?;
        let p: QuadParams = a.rig.get().vehicle;
        let config = match &a.config {
            Some(f) => ControllerConfig::load(f).map_err(|e| anyhow::anyhow!("--config {e}"))?,
            None => ControllerConfig::default(),
        };
        let kind: ControllerKind = match (a.controller, config.controller) {
            (Some(k), Some(c)) if k != c => anyhow::bail!(
                "--controller {k:?} and the config {} (controller = {c:?}) disagree: give one",
                a.config
                    .as_deref()
                    .unwrap_or(std::path::Path::new(""))
                    .display()
            ),
            (Some(k), _) => k,
            (None, Some(c)) => c,
            (None, None) => ControllerKind::Backstepping,
        };
        tracing::info!(?kind, generation = a.generation, "controller");
        Ok(Self {
            generation: a.generation,
            flight: Flight::new(p, mission, config.make(kind, p)),
            restore: a
                .restore_from
                .map(|from| (from, Duration::from_millis(a.restore_timeout_ms))),
            last_capture: None,
            last_out: None,
            timer: StageTimer::default(),
            s: ControllerSummary::default(),
        })
    }

    /// With `--restore-from`: waits for the predecessor's state and takes it over.
    fn opened(&mut self, ports: &ControllerPorts, actor: &Actor) -> anyhow::Result<()> {
        let (Some((from, timeout)), Some(states)) = (self.restore, ports.predecessor.as_ref())
        else {
            return Ok(());
        };
        let found = actor
            .poll_until(timeout, || {
                let mut found = None;
                states.drain(|st| {
                    if st.generation == from {
                        found = Some(*st);
                    }
                });
                found
            })
            .map_err(|_| {
                anyhow::anyhow!(
                    "--restore-from {from}: terminated while waiting for generation {from}'s state"
                )
            })?;
        let st = found.ok_or_else(|| {
            anyhow::anyhow!(
                "--restore-from {from}: no controller state of generation {from} within {} ms",
                timeout.as_millis()
            )
        })?;
        self.flight
            .restore(&st)
            .map_err(|e| anyhow::anyhow!("--restore-from {from}: {e}"))?;
        tracing::info!(
            from,
            seq = st.last_seq,
            step = st.mission_step,
            "took over the controller state"
        );
        Ok(())
    }

    fn handle(
        &mut self,
        event: Event<ControllerInput>,
        ports: &ControllerPorts,
        ctx: &mut LoopCtx,
    ) -> anyhow::Result<Flow> {
        if event != Event::Input(ControllerInput::Poses) {
            return Ok(Flow::Continue);
        }
        let mut sent = Ok(());
        ports.poses.drain(|pose| {
            if sent.is_ok() {
                sent = self.step(pose, ports, ctx);
            }
        });
        sent?;
        Ok(Flow::Continue)
    }

    /// A standby promoted: its command for the newest pose (which the active it replaces
    /// never answered, or answered already: the transmitter forwards a frame once) goes out
    /// now rather than with the next pose.
    fn promoted(&mut self, ports: &ControllerPorts, _: &mut LoopCtx) -> anyhow::Result<()> {
        if let Some((cmd, state)) = self.last_out {
            ports.commands.send_copy(cmd)?;
            if let Err(e) = ports.state.send_copy(state) {
                tracing::warn!("controller state not published: {e}");
            }
            tracing::info!(
                seq = cmd.trace.seq,
                "promoted: the newest pose's command sent"
            );
        }
        Ok(())
    }

    fn finish(
        self,
        _: Exit,
        _: &ControllerPorts,
        _: &LoopCtx,
    ) -> anyhow::Result<ControllerSummary> {
        Ok(ControllerSummary {
            times: self.timer.times(),
            mission_step: self.flight.step_index(),
            mission_done: self.flight.done(),
            ..self.s
        })
    }
}

impl ControllerService {
    /// The mission of `a`, refused when one of its set-points is out of the cameras' view
    /// (the take-off is from x = y = 0, over the ground camera, as the sets start).
    fn mission(a: &ControllerArgs) -> anyhow::Result<Mission> {
        let mission = Mission::load(&a.mission)?;
        let rig = a.rig.get();
        mission
            .check_view(&rig.rig, [0.0, 0.0])
            .map_err(|e| anyhow::anyhow!("--mission {}: {e}", a.mission.display()))?;
        if let Some(spec) = &rig.rover {
            mission.check_platform(spec).map_err(|e| {
                anyhow::anyhow!(
                    "--mission {} on rig {}: {e}",
                    a.mission.display(),
                    rig.source
                )
            })?;
        }
        Ok(mission)
    }

    /// One pose: the mission stepped with the time since the previous pose's capture, one
    /// command, then the flight's state. An invalid pose gets no command.
    fn step(
        &mut self,
        pose: &PoseEstimate,
        ports: &ControllerPorts,
        ctx: &mut LoopCtx,
    ) -> anyhow::Result<()> {
        let t0 = now_ns();
        let est = estimate_of(pose);
        if pose.valid != 1 || !est.is_finite() {
            self.s.invalid_poses += 1;
            ctx.dropped += 1;
            return Ok(());
        }
        if self
            .last_capture
            .is_some_and(|t| pose.trace.capture_ns <= t)
        {
            self.s.repeated_poses += 1;
            return Ok(());
        }
        let dt = self
            .last_capture
            .map(|t| pose.trace.capture_ns.saturating_sub(t) as f64 * 1e-9)
            .filter(|dt| *dt > 0.0 && *dt < 0.5)
            .unwrap_or(1.0 / 30.0);
        self.last_capture = Some(pose.trace.capture_ns);
        let out = self.flight.step(&est, dt);
        let mut trace = pose.trace;
        trace.controlled_ns = now_ns();
        let cmd = ControlCommand {
            trace,
            generation: self.generation,
            mode: out.mode as u8,
            valid: 1,
            u: out.u,
            forces: out.forces,
            attitude: out.attitude,
        };
        ports.commands.send_copy(cmd)?;
        self.timer.record(pose.trace.estimated_ns, t0, now_ns());
        let state = self.flight.export(self.generation, pose.trace.seq);
        if let Err(e) = ports.state.send_copy(state) {
            tracing::warn!("controller state not published: {e}");
        }
        self.last_out = Some((cmd, state));
        self.s.commands += 1;
        ctx.produced += 1;
        Ok(())
    }
}
