//! The robot's process (simulation): on each of the plant's truths it steps the robot to
//! the truth's simulated instant, publishes `rover`, and watches the vehicle.
//!
//! The robot has no clock of its own: the plant's simulated time drives it, so it never runs
//! ahead of the vehicle, stands still while the plant does, and a replay of the truth drives
//! it the same. Before the plant's first truth it publishes nothing.

use anyhow::Context as _;
use nalgebra::Vector3;
use serde::Serialize;

use dualcam_ipc::{PlantState, RoverState, names};
use dualcam_model::rig::RigArg;
use dualcam_rover::{Planar, Route, Rover};
use dualcam_runtime::{ActorSpec, Event, Exit, Flow, LoopCtx, Qos, Service};

use crate::{Drive, Seen, Watch};

/// Arguments of `dualcam-robot`.
#[derive(Debug, Clone, clap::Args)]
pub struct RobotArgs {
    /// The robot's description comes from the rig's `[rover]` (deploy/rigs/sim-marsupial.toml).
    #[command(flatten)]
    pub rig: RigArg,
    /// The route file (deploy/routes/marsupial.toml: straights, arcs and stops).
    #[arg(long)]
    pub route: std::path::PathBuf,
    /// Every moving segment's speed, m/s (0: the robot stands still, the baseline).
    #[arg(long, value_parser = parse_speed)]
    pub speed: Option<f64>,
    /// Varies the wheels' slip.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

fn parse_speed(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && (0.0..=5.0).contains(&v) => Ok(v),
        _ => Err(format!("{s:?}: give a speed in m/s from 0 to 5")),
    }
}

/// What the robot did, printed as one JSON line at the end.
#[derive(Debug, Default, Serialize)]
pub struct RobotSummary {
    /// States published (the last one's seq).
    pub states: u64,
    /// Simulated time driven, s.
    pub sim_time_s: f64,
    /// Metres driven (the truth), and how far the odometry had drifted from it, m.
    pub distance_m: f64,
    pub odometry_drift_m: f64,
    /// Truths refused (a field not finite) or older than the last (a plant restarted).
    pub truths_refused: u64,
    pub truths_back_in_time: u64,
    /// Truths more than 10 s after the one before (a bad stamp): one alone is refused, two in
    /// a row move the robot's clock there without driving the time between.
    pub truths_jumped: u64,
    /// The vehicle as the robot last saw it.
    pub vehicle: Seen,
    /// It came down on the platform and rests there, motors stopped.
    pub landed_on_platform: bool,
}

dualcam_runtime::ports! {
    /// The robot's ports.
    pub struct RobotPorts(a: RobotArgs) {
        inputs RobotInput {
            /// The plant's truth: its simulated time drives the robot.
            Truth => truth: PlantState = names::PLANT, Qos::STREAM;
        }
        outputs {
            /// The robot's truth and odometry.
            rover: RoverState = names::ROVER, Qos::STREAM;
        }
    }
}

/// The robot's state between events.
pub struct RobotService {
    drive: Drive,
    watch: Watch,
    /// One drain's truths (reused).
    batch: Vec<PlantState>,
    s: RobotSummary,
}

impl Service for RobotService {
    const BINARY: &'static str = "dualcam-robot";
    const ABOUT: &'static str =
        "The ground robot carrying the ground camera and the landing platform (simulated)";
    type Ports = RobotPorts;
    type Summary = RobotSummary;

    fn spec(_: &RobotArgs) -> ActorSpec {
        ActorSpec::new("robot", "robot")
    }

    fn start(a: &RobotArgs) -> anyhow::Result<Self> {
        let rig = a.rig.get();
        let Some(spec) = rig.rover else {
            anyhow::bail!(
                "{}: the rig has no [rover] section, so there is no robot to drive (give --rig deploy/rigs/sim-marsupial.toml, or add a [rover] as it has)",
                rig.source
            );
        };
        let name = a.route.display().to_string();
        let text = std::fs::read_to_string(&a.route)
            .with_context(|| format!("cannot read the route {name} (give a path from here)"))?;
        let mut route = Route::parse(&text, &name)?;
        match a.speed {
            Some(0.0) => route = Route::still(),
            Some(v) => route = route.at_speed(v),
            None => {}
        }
        Ok(Self {
            drive: Drive::new(Rover::new(spec, route, Planar::default(), a.seed)),
            watch: Watch::new(spec),
            batch: Vec::with_capacity(64),
            s: RobotSummary::default(),
        })
    }

    fn handle(
        &mut self,
        event: Event<RobotInput>,
        ports: &RobotPorts,
        ctx: &mut LoopCtx,
    ) -> anyhow::Result<Flow> {
        if let Event::Input(RobotInput::Truth) = event {
            // every truth drives the robot to its instant and is watched (a first contact
            // is not skipped when a loaded machine delivers several at once)
            let mut batch = std::mem::take(&mut self.batch);
            batch.clear();
            ports.truth.drain(|t| {
                let finite = t.position.iter().chain(&t.velocity).all(|v| v.is_finite());
                if finite {
                    batch.push(*t);
                } else {
                    self.s.truths_refused += 1;
                }
            });
            // one state per truth: the robot at each of the plant's instants
            let mut sent = Ok(());
            for t in &batch {
                self.drive.advance_to(t.sim_time_ns);
                self.watch.observe(
                    t.sim_time_ns as f64 * 1e-9,
                    &self.drive.rover().truth(),
                    &Vector3::from(t.position),
                    &Vector3::from(t.velocity),
                    &t.forces,
                );
                self.s.states += 1;
                sent = ports
                    .rover
                    .send_copy(self.drive.state(self.s.states, dualcam_runtime::now_ns()));
                if sent.is_err() {
                    break;
                }
                ctx.produced += 1;
            }
            let any = !batch.is_empty();
            self.batch = batch;
            sent?;
            if !any {
                return Ok(Flow::Continue);
            }
            self.s.truths_back_in_time = self.drive.back_in_time;
            self.s.truths_jumped = self.drive.jumps;
            let r = self.drive.rover();
            self.s.sim_time_s = self.drive.at_ns().unwrap_or(0) as f64 * 1e-9;
            self.s.distance_m = r.distance();
            self.s.odometry_drift_m = (r.truth().origin - r.odometry().origin).norm();
        }
        Ok(Flow::Continue)
    }

    fn finish(mut self, _: Exit, _: &RobotPorts, _: &LoopCtx) -> anyhow::Result<RobotSummary> {
        self.s.vehicle = self.watch.seen;
        self.s.landed_on_platform = self.watch.seen.landed_on_platform();
        Ok(self.s)
    }
}
