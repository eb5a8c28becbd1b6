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

use anyhow::Context;
use dualcam_ipc::{ControlCommand, ControllerKind, ControllerState, PoseEstimate, names};
use dualcam_plant::QuadParams;
use dualcam_runtime::{Actor, ActorSpec, Exit, Flow, IpcArgs, Qos, RtArgs, Wake, now_ns};
use nalgebra::Vector3;
use serde::Serialize;

use crate::Estimate;
use crate::config::ControllerConfig;
use crate::flight::Flight;
use crate::mission::Mission;

/// Which controller, from the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum KindArg {
    Pd,
    Backstepping,
    FeedbackLinearising,
}

impl From<KindArg> for ControllerKind {
    fn from(k: KindArg) -> Self {
        match k {
            KindArg::Pd => Self::Pd,
            KindArg::Backstepping => Self::Backstepping,
            KindArg::FeedbackLinearising => Self::FeedbackLinearising,
        }
    }
}

/// Arguments of `dualcam-controller`.
#[derive(Debug, clap::Parser)]
#[command(
    name = "dualcam-controller",
    about = "Flies a mission from the pose estimates; one controller generation"
)]
pub struct ControllerArgs {
    #[command(flatten)]
    pub ipc: IpcArgs,
    #[command(flatten)]
    pub rt: RtArgs,
    /// The controller (default: the config's, else backstepping).
    #[arg(long, value_enum)]
    pub controller: Option<KindArg>,
    /// A controller config (TOML: `controller` and gains, see
    /// `services/controller/src/config.rs`); without it the default gains.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The mission file (TOML, see `services/controller/src/mission.rs`).
    #[arg(long)]
    pub mission: PathBuf,
    /// This process's generation (the transmitter forwards the active one).
    #[arg(long, default_value_t = 1)]
    pub generation: u32,
    /// Take over from the running controller of this generation: start from its latest
    /// `ControllerState` (mission step, setpoint, filter states) instead of the mission's
    /// start, so that the switch is bumpless.
    #[arg(long)]
    pub restore_from: Option<u32>,
    /// How long to wait for that state, ms.
    #[arg(long, default_value_t = 3000, value_parser = clap::value_parser!(u64).range(1..=600_000))]
    pub restore_timeout_ms: u64,
}

/// What the controller did, printed as one JSON line at the end.
#[derive(Debug, Default, Serialize)]
pub struct ControllerSummary {
    pub exit: String,
    pub commands: u64,
    pub invalid_poses: u64,
    pub mission_step: usize,
    pub mission_done: bool,
    /// Wake: from the pose's publish to the start of the step; compute: to the command's
    /// publish.
    pub times: dualcam_runtime::latency::StageTimes,
}

/// The controller's estimate from a pose.
pub fn estimate_of(pose: &PoseEstimate) -> Estimate {
    let [yaw, pitch, roll] = pose.yaw_pitch_roll;
    Estimate {
        position: Vector3::from(pose.position),
        velocity: Vector3::from(pose.velocity),
        euler: Vector3::new(roll, pitch, yaw),
        euler_rates: Vector3::from(pose.angular_velocity),
    }
}

/// Runs the controller until SIGTERM.
pub fn run(a: ControllerArgs) -> anyhow::Result<ControllerSummary> {
    if a.generation == 0 {
        anyhow::bail!("--generation 0: generations start at 1");
    }
    let mission = Mission::load(&a.mission).map_err(|e| anyhow::anyhow!("{e}"))?;
    let p = QuadParams::PAPER;
    let config = match &a.config {
        Some(f) => ControllerConfig::load(f).map_err(|e| anyhow::anyhow!("--config {e}"))?,
        None => ControllerConfig::default(),
    };
    let kind: ControllerKind = match (a.controller, config.controller) {
        (Some(k), Some(c)) if ControllerKind::from(k) != c => anyhow::bail!(
            "--controller {k:?} and the config {} (controller = {c:?}) disagree: give one",
            a.config
                .as_deref()
                .unwrap_or(std::path::Path::new(""))
                .display()
        ),
        (Some(k), _) => k.into(),
        (None, Some(c)) => c,
        (None, None) => ControllerKind::Backstepping,
    };
    tracing::info!(?kind, generation = a.generation, "controller");
    let mut flight = Flight::new(p, mission, config.make(kind, p));
    let mut spec = ActorSpec::new("controller", &format!("controller@{}", a.generation));
    spec.generation = a.generation;
    let mut actor = Actor::new(spec, &a.ipc, &a.rt).context("starting the controller")?;
    let poses = actor.subscriber::<PoseEstimate>(
        names::POSE,
        Qos::STREAM,
        Some(std::time::Duration::from_millis(100)),
    )?;
    let commands = actor.publisher::<ControlCommand>(names::COMMAND, Qos::MULTI)?;
    if let Some(from) = a.restore_from {
        if from == a.generation {
            anyhow::bail!("--restore-from {from}: a generation cannot take over from itself");
        }
        let states =
            actor.subscriber::<ControllerState>(names::CONTROLLER_STATE, Qos::LATEST, None)?;
        let deadline =
            std::time::Instant::now() + std::time::Duration::from_millis(a.restore_timeout_ms);
        let mut found = None;
        while found.is_none() && std::time::Instant::now() < deadline {
            states.drain(|st| {
                if st.generation == from {
                    found = Some(*st);
                }
            });
            // a bounded wait that acts on SIGTERM/SIGINT like the loop does
            use iceoryx2::node::NodeWaitFailure;
            let terminated = match actor.node().wait(std::time::Duration::from_millis(2)) {
                Err(NodeWaitFailure::TerminationRequest) => true,
                Err(NodeWaitFailure::Interrupt) => matches!(
                    actor.node().wait(std::time::Duration::ZERO),
                    Err(NodeWaitFailure::TerminationRequest)
                ),
                Ok(()) => false,
            };
            if terminated {
                anyhow::bail!(
                    "--restore-from {from}: terminated while waiting for generation {from}'s state"
                );
            }
        }
        let st = found.ok_or_else(|| {
            anyhow::anyhow!(
                "--restore-from {from}: no controller state of generation {from} within {} ms",
                a.restore_timeout_ms
            )
        })?;
        flight
            .restore(&st)
            .map_err(|e| anyhow::anyhow!("--restore-from {from}: {e}"))?;
        tracing::info!(
            from,
            seq = st.last_seq,
            step = st.mission_step,
            "took over the controller state"
        );
    }
    let state = actor.publisher::<ControllerState>(names::CONTROLLER_STATE, Qos::LATEST)?;
    let mut s = ControllerSummary::default();
    let mut timer = dualcam_runtime::latency::StageTimer::default();
    let mut last_capture: Option<u64> = None;
    let mut error = None;
    let exit = actor.run(&[&poses], None, |ctx, wake| {
        if wake != Wake::Input(0) {
            return Flow::Continue;
        }
        poses.drain(|pose| {
            let t0 = now_ns();
            let est = estimate_of(pose);
            if pose.valid != 1 || !est.is_finite() {
                s.invalid_poses += 1;
                ctx.dropped += 1;
                return;
            }
            let dt = last_capture
                .map(|t| pose.trace.capture_ns.saturating_sub(t) as f64 * 1e-9)
                .filter(|dt| *dt > 0.0 && *dt < 0.5)
                .unwrap_or(1.0 / 30.0);
            last_capture = Some(pose.trace.capture_ns);
            let out = flight.step(&est, dt);
            let mut trace = pose.trace;
            trace.controlled_ns = now_ns();
            let cmd = ControlCommand {
                trace,
                generation: a.generation,
                mode: out.mode as u8,
                valid: 1,
                u: out.u,
                forces: out.forces,
            };
            if let Err(e) = commands.send_copy(cmd) {
                error = Some(e);
                return;
            }
            timer.record(pose.trace.estimated_ns, t0, now_ns());
            if let Err(e) = state.send_copy(flight.export(a.generation, pose.trace.seq)) {
                tracing::warn!("controller state not published: {e}");
            }
            s.commands += 1;
            ctx.produced += 1;
        });
        if error.is_some() {
            Flow::Stop
        } else {
            Flow::Continue
        }
    })?;
    if let Some(e) = error {
        return Err(anyhow::Error::from(e).context("publishing a command"));
    }
    s.times = timer.times();
    s.mission_step = flight.step_index();
    s.mission_done = flight.done();
    s.exit = match exit {
        Exit::Terminated => "terminated".into(),
        Exit::Stopped => "stopped".into(),
    };
    Ok(s)
}
