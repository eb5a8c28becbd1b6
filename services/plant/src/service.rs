//! The plant process (simulation only): the vehicle's physics in real time, the truth, and
//! the cameras' common trigger.
//!
//! A tick at `--rate` (240 Hz) advances the dynamics (RK4, 1 ms steps) by the real time
//! elapsed, with the rotor forces of the newest `actuation` from the transmitter, and
//! publishes `plant` (the truth); every `rate / trigger-rate`-th tick (30 Hz) it publishes a
//! `trigger` carrying the tick's due instant and the pose at that instant, from which both
//! simulated cameras render. Until the first armed actuation the vehicle rests on its
//! launch stand at `--start` (it does not fall before anything flies it); disarmed later,
//! the motors stop and it falls to the landing surface z = `--ground-z`.
//!
//! On a rig with a `[rover]` the ground camera rides a robot (`dualcam-robot`, whose
//! `rover` truth the plant reads): `--start` is then in the robot's frame R, the vehicle
//! rests on the robot's platform (carried and turned with it) until it flies off, the
//! platform is the ground whenever the vehicle is over it, and the trigger carries the pose
//! as the cameras on the robot see it, in R. The truth stays in W.

use std::time::Duration;

use anyhow::bail;
use dualcam_ipc::{Actuation, Imu, PlantState, RoverState, Trigger, names};
use dualcam_model::rover::RoverSpec;
use dualcam_rover::Motion;
use dualcam_runtime::{ActorSpec, Event, Exit, Flow, LoopCtx, Qos, Service};
use serde::Serialize;

use crate::imu::{self, ImuModel};
use crate::{Plant, State};
use dualcam_model::rig::RigArg;

/// Arguments of `dualcam-plant`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlantArgs {
    /// The vehicle's parameters come from the rig's `[vehicle]`.
    #[command(flatten)]
    pub rig: RigArg,
    /// Start (launch stand) position x,y,z, m, and yaw, degrees.
    #[arg(long, default_value = "0,0,0.8,0", value_parser = parse_start)]
    pub start: Start,
    /// Truth rate, Hz (a multiple of the trigger rate).
    #[arg(long, default_value_t = 240, value_parser = clap::value_parser!(u32).range(1..=2000))]
    pub rate: u32,
    /// Camera trigger rate, Hz.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(1..=2000))]
    pub trigger_rate: u32,
    /// Height of the landing surface, m (a stand above the ground camera: the camera,
    /// looking up, cannot see the vehicle much lower).
    #[arg(long, default_value_t = 0.0, value_parser = parse_ground)]
    pub ground_z: f64,
}

/// Where the vehicle starts: position, m, and yaw, degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Start {
    pub position: [f64; 3],
    pub yaw_deg: f64,
}

fn parse_start(s: &str) -> Result<Start, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("{s:?}: give x,y,z (m),yaw (degrees) as numbers"))?;
    let [x, y, z, yaw] = v[..] else {
        return Err(format!("{s:?}: give four numbers x,y,z (m),yaw (degrees)"));
    };
    if ![x, y, z, yaw]
        .iter()
        .all(|v| v.is_finite() && v.abs() <= 1000.0)
        || z < 0.0
    {
        return Err(format!(
            "{s:?}: finite numbers within 1000, z not below the ground"
        ));
    }
    Ok(Start {
        position: [x, y, z],
        yaw_deg: yaw,
    })
}

fn parse_ground(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v.abs() <= 1000.0 => Ok(v),
        _ => Err(format!("{s:?}: give a height in metres within ±1000")),
    }
}

/// What the plant did, printed as one JSON line at the end.
#[derive(Debug, Default, Serialize)]
pub struct PlantSummary {
    pub sim_time_s: f64,
    /// Truth states published (the last one's seq).
    pub truths: u64,
    pub triggers: u64,
    pub actuations: u64,
    pub imu_samples: u64,
    pub final_position: [f64; 3],
}

dualcam_runtime::ports! {
    /// The plant's ports.
    pub struct PlantPorts(a: PlantArgs) {
        inputs PlantInput {
            /// Rotor forces from the transmitter.
            Actuation => actuation: Actuation = names::ACTUATION, Qos::STREAM;
            /// The robot that carries the ground camera (a rig with a `[rover]`).
            Rover => rover: RoverState = names::ROVER, Qos::STREAM, when a.rig.has_rover();
        }
        outputs {
            /// The truth at the plant's rate.
            truth: PlantState = names::PLANT, Qos::STREAM;
            /// The cameras' common trigger.
            trigger: Trigger = names::TRIGGER, Qos::TRIGGER;
            /// The simulated IMU, a sample per dynamics step.
            imu: Imu = names::IMU, Qos::IMU;
        }
    }
}

/// The plant's state between events.
pub struct PlantService {
    plant: Plant,
    period: Duration,
    every: u64,
    forces: [f64; 4],
    flying: bool,
    last_ns: Option<u64>,
    owed: f64,
    ticks: u64,
    imu: ImuModel,
    /// One tick's IMU samples (reused: nothing allocates per tick).
    imu_batch: Vec<Imu>,
    /// The robot carrying the ground camera and the platform (a rig with a `[rover]`).
    robot: Option<Robot>,
    s: PlantSummary,
}

/// The robot as the plant knows it: its description and its newest truth.
struct Robot {
    spec: RoverSpec,
    /// R's truth and the simulated instant it is of, ns.
    truth: Motion,
    at_ns: u64,
}

impl Robot {
    /// Where R is at simulated time `t_s`: its newest truth carried on at its rates (the
    /// robot's state is a tick older than the plant), for at most [`dualcam_rover::frames::CARRY_S`]; a robot
    /// gone silent stands where it was last carried to.
    fn at(&self, t_s: f64) -> Motion {
        self.truth.carried(
            t_s - self.at_ns as f64 * 1e-9,
            dualcam_rover::frames::CARRY_S,
        )
    }
}

impl Service for PlantService {
    const BINARY: &'static str = "dualcam-plant";
    const ABOUT: &'static str =
        "Simulated quadrotor: real-time physics, truth and the camera trigger";
    type Ports = PlantPorts;
    type Summary = PlantSummary;

    fn spec(_: &PlantArgs) -> ActorSpec {
        // the plant's tick is the cameras' shutter: it must fire on time
        let mut spec = ActorSpec::new("plant", "plant");
        spec.precise_tick = true;
        spec
    }

    fn start(a: &PlantArgs) -> anyhow::Result<Self> {
        if !a.rate.is_multiple_of(a.trigger_rate) {
            bail!(
                "--rate {} must be a multiple of --trigger-rate {}",
                a.rate,
                a.trigger_rate
            );
        }
        let [x, y, z] = a.start.position;
        let rig = a.rig.get();
        // a robot carries the ground camera: --start is on it, in its frame R, and R starts
        // where the robot does (at W's origin, heading along x)
        let robot = rig.rover.map(|spec| Robot {
            spec,
            truth: dualcam_rover::Rover::new(
                spec,
                dualcam_rover::Route::still(),
                dualcam_rover::Planar::default(),
                0,
            )
            .truth(),
            at_ns: 0,
        });
        // the rig's [sim.plant]: wind, tether, rotor lag, battery (nothing when absent)
        // one dynamics step per IMU sample (1 ms at the default 1 kHz)
        let start = State::at(x, y, z).with_attitude(a.start.yaw_deg.to_radians(), 0.0, 0.0);
        let start = match &robot {
            Some(r) => crate::carried::to_world(&r.truth, &start),
            None => start,
        };
        let mut plant =
            Plant::new(rig.vehicle, start, 1.0 / rig.sim.imu.rate_hz).with_realism(&rig.sim.plant);
        plant.ground = Some(a.ground_z);
        Ok(Self {
            plant,
            period: Duration::from_secs_f64(1.0 / f64::from(a.rate)),
            every: u64::from(a.rate / a.trigger_rate),
            forces: [0.0; 4],
            flying: false,
            last_ns: None,
            owed: 0.0,
            ticks: 0,
            imu: ImuModel::new(&rig.sim.imu, rig.vehicle.mass * rig.vehicle.g),
            imu_batch: Vec::with_capacity(64),
            robot,
            s: PlantSummary::default(),
        })
    }

    fn tick(&self) -> Option<Duration> {
        Some(self.period)
    }

    fn handle(
        &mut self,
        event: Event<PlantInput>,
        ports: &PlantPorts,
        ctx: &mut LoopCtx,
    ) -> anyhow::Result<Flow> {
        match event {
            Event::Input(PlantInput::Actuation) => {
                if let Some(act) = ports.actuation.latest() {
                    self.s.actuations += 1;
                    let finite = act.forces.iter().all(|f| f.is_finite());
                    if act.armed == 1 && finite {
                        self.flying = true;
                        self.forces = act.forces;
                    } else {
                        self.forces = [0.0; 4];
                        if !finite {
                            ctx.dropped += 1;
                        }
                    }
                }
            }
            Event::Input(PlantInput::Rover) => {
                let newest = ports.rover.as_ref().and_then(|r| r.latest());
                if let (Some(robot), Some(m)) = (self.robot.as_mut(), newest) {
                    match Motion::from_wire(&m.truth) {
                        Some(truth) if m.truth_known == 1 => {
                            robot.truth = truth;
                            robot.at_ns = m.sim_time_ns;
                        }
                        _ => ctx.dropped += 1,
                    }
                }
            }
            Event::Tick => self.step(ports, ctx)?,
            Event::Missed(_) => {}
        }
        Ok(Flow::Continue)
    }

    fn finish(self, _: Exit, _: &PlantPorts, _: &LoopCtx) -> anyhow::Result<PlantSummary> {
        Ok(self.s)
    }
}

impl PlantService {
    /// One tick: the dynamics advanced by the real time elapsed, the truth, and every
    /// `every`-th tick the trigger.
    fn step(&mut self, ports: &PlantPorts, ctx: &mut LoopCtx) -> anyhow::Result<()> {
        let due = ctx.tick_due_ns;
        if let Some(last) = self.last_ns {
            self.owed += due.saturating_sub(last) as f64 * 1e-9;
        }
        self.last_ns = Some(due);
        // a dynamics step and an IMU sample per period owed (on the stand: the IMU alone)
        let dt = self.plant.dt();
        let g = self.plant.params().g;
        self.imu_batch.clear();
        // on a robot the vehicle rests on its moving platform, carried, until it flies off
        let stepping = self.flying || self.robot.is_some();
        while self.owed >= dt {
            if let Some(r) = &self.robot {
                let under = dualcam_rover::surface(
                    &r.spec,
                    &r.at(self.plant.time()),
                    &self.plant.state().position,
                );
                self.plant.ground = Some(under.z);
                self.plant.ground_velocity = under.velocity;
                self.plant.ground_yaw_rate = under.yaw_rate;
            }
            if stepping {
                self.plant.step(self.forces);
            }
            self.owed -= dt;
            let st = self.plant.state();
            let (rates, force) = if stepping {
                (st.body_rates, self.plant.specific_force())
            } else {
                (nalgebra::Vector3::zeros(), imu::at_rest(st, g))
            };
            let thrust: f64 = self.plant.forces().iter().sum();
            let (gyro, accel) = self.imu.sample(&rates, &force, thrust);
            self.imu_batch.push(Imu {
                stamp_ns: due.saturating_sub((self.owed * 1e9) as u64),
                sim_time_ns: (self.plant.time() * 1e9) as u64,
                seq: self.s.imu_samples,
                gyro: gyro.into(),
                accel: accel.into(),
                source: 0,
            });
            self.s.imu_samples += 1;
            if self.imu_batch.len() == self.imu_batch.capacity() {
                ports.imu.send_all(&self.imu_batch)?;
                self.imu_batch.clear();
            }
        }
        ports.imu.send_all(&self.imu_batch)?;
        let st = *self.plant.state();
        let sim_ns = (self.plant.time() * 1e9) as u64;
        let v = st.world_velocity();
        let ypr = [st.yaw(), st.pitch(), st.roll()];
        let msg = PlantState {
            sim_time_ns: sim_ns,
            stamp_ns: dualcam_runtime::now_ns(),
            position: [st.position.x, st.position.y, st.position.z],
            velocity: [v.x, v.y, v.z],
            yaw_pitch_roll: ypr,
            body_rates: [st.body_rates.x, st.body_rates.y, st.body_rates.z],
            forces: self.plant.forces(),
            seq: self.s.truths + 1,
        };
        ports.truth.send_copy(msg)?;
        self.s.truths += 1;
        if self.ticks.is_multiple_of(self.every) {
            // the cameras see the vehicle from where they are: on a robot, in its frame R
            let seen = match &self.robot {
                Some(r) => crate::carried::to_rover(&r.at(self.plant.time()), &st),
                None => st,
            };
            let v = seen.world_velocity();
            ports.trigger.send_copy(Trigger {
                seq: self.s.triggers,
                capture_ns: due,
                sim_time_ns: sim_ns,
                position: seen.position.into(),
                yaw_pitch_roll: [seen.yaw(), seen.pitch(), seen.roll()],
                velocity: v.into(),
                body_rates: seen.body_rates.into(),
            })?;
            self.s.triggers += 1;
            ctx.produced += 1;
        }
        self.ticks += 1;
        self.s.sim_time_s = self.plant.time();
        self.s.final_position = msg.position;
        Ok(())
    }
}
