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

use std::time::Duration;

use anyhow::{Context, bail};
use dualcam_ipc::{Actuation, PlantState, Trigger, names};
use dualcam_runtime::{Actor, ActorSpec, Exit, Flow, IpcArgs, Qos, RtArgs, Wake};
use serde::Serialize;

use crate::{Plant, QuadParams, State};

/// Arguments of `dualcam-plant`.
#[derive(Debug, clap::Parser)]
#[command(
    name = "dualcam-plant",
    about = "Simulated quadrotor: real-time physics, truth and the camera trigger"
)]
pub struct PlantArgs {
    #[command(flatten)]
    pub ipc: IpcArgs,
    #[command(flatten)]
    pub rt: RtArgs,
    /// Start (launch stand) position x,y,z, m, and yaw, degrees.
    #[arg(long, value_delimiter = ',', default_value = "0,0,0.8,0")]
    pub start: Vec<f64>,
    /// Truth rate, Hz (a multiple of the trigger rate).
    #[arg(long, default_value_t = 240)]
    pub rate: u32,
    /// Camera trigger rate, Hz.
    #[arg(long, default_value_t = 30)]
    pub trigger_rate: u32,
    /// Height of the landing surface, m (a stand above the ground camera: the camera,
    /// looking up, cannot see the vehicle much lower).
    #[arg(long, default_value_t = 0.0)]
    pub ground_z: f64,
}

/// What the plant did, printed as one JSON line at the end.
#[derive(Debug, Default, Serialize)]
pub struct PlantSummary {
    pub exit: String,
    pub sim_time_s: f64,
    pub triggers: u64,
    pub actuations: u64,
    pub final_position: [f64; 3],
}

/// Runs the plant until SIGTERM.
pub fn run(a: PlantArgs) -> anyhow::Result<PlantSummary> {
    let [x, y, z, yaw] = a.start[..] else {
        bail!("--start {:?}: give x,y,z (m),yaw (degrees)", a.start);
    };
    if ![x, y, z, yaw].iter().all(|v| v.is_finite()) || z < 0.0 {
        bail!(
            "--start {:?}: finite numbers, z not below the ground",
            a.start
        );
    }
    if a.trigger_rate == 0 || a.rate == 0 || !a.rate.is_multiple_of(a.trigger_rate) || a.rate > 2000
    {
        bail!(
            "--rate {} must be a multiple of --trigger-rate {} and at most 2000 Hz",
            a.rate,
            a.trigger_rate
        );
    }
    let p = QuadParams::PAPER;
    let mut plant = Plant::new(
        p,
        State::at(x, y, z).with_attitude(yaw.to_radians(), 0.0, 0.0),
        0.001,
    );
    plant.ground = Some(a.ground_z);
    // the plant's tick is the cameras' shutter: it must fire on time
    let mut spec = ActorSpec::new("plant", "plant");
    spec.precise_tick = true;
    let mut actor = Actor::new(spec, &a.ipc, &a.rt).context("starting the plant")?;
    let actuation = actor.subscriber::<Actuation>(names::ACTUATION, Qos::STREAM, None)?;
    let truth = actor.publisher::<PlantState>(names::PLANT, Qos::STREAM)?;
    let trigger = actor.publisher::<Trigger>(names::TRIGGER, Qos::TRIGGER)?;
    let every = a.rate / a.trigger_rate;
    let mut s = PlantSummary::default();
    let mut forces = [0.0; 4];
    let mut flying = false;
    let mut last_ns: Option<u64> = None;
    let mut owed = 0.0f64;
    let mut ticks = 0u64;
    let mut error = None;
    let exit = actor.run(
        &[&actuation],
        Some(Duration::from_secs_f64(1.0 / f64::from(a.rate))),
        |ctx, wake| {
            match wake {
                Wake::Input(0) => {
                    if let Some(act) = actuation.latest() {
                        s.actuations += 1;
                        let finite = act.forces.iter().all(|f| f.is_finite());
                        if act.armed == 1 && finite {
                            flying = true;
                            forces = act.forces;
                        } else {
                            forces = [0.0; 4];
                            if !finite {
                                ctx.dropped += 1;
                            }
                        }
                    }
                }
                Wake::Tick => {
                    let due = ctx.tick_due_ns;
                    if let Some(last) = last_ns {
                        owed += due.saturating_sub(last) as f64 * 1e-9;
                    }
                    last_ns = Some(due);
                    if flying {
                        while owed >= plant.dt() {
                            plant.step(forces);
                            owed -= plant.dt();
                        }
                    } else {
                        owed = 0.0;
                    }
                    let st = *plant.state();
                    let sim_ns = (plant.time() * 1e9) as u64;
                    let v = st.world_velocity();
                    let ypr = [st.yaw(), st.pitch(), st.roll()];
                    let msg = PlantState {
                        sim_time_ns: sim_ns,
                        stamp_ns: dualcam_runtime::now_ns(),
                        position: [st.position.x, st.position.y, st.position.z],
                        velocity: [v.x, v.y, v.z],
                        yaw_pitch_roll: ypr,
                        body_rates: [st.body_rates.x, st.body_rates.y, st.body_rates.z],
                        forces: plant.forces(),
                    };
                    if let Err(e) = truth.send_copy(msg) {
                        error = Some(e);
                        return Flow::Stop;
                    }
                    if ticks.is_multiple_of(u64::from(every)) {
                        let tr = Trigger {
                            seq: s.triggers,
                            capture_ns: due,
                            sim_time_ns: sim_ns,
                            position: msg.position,
                            yaw_pitch_roll: ypr,
                        };
                        if let Err(e) = trigger.send_copy(tr) {
                            error = Some(e);
                            return Flow::Stop;
                        }
                        s.triggers += 1;
                        ctx.produced += 1;
                    }
                    ticks += 1;
                    s.sim_time_s = plant.time();
                    s.final_position = msg.position;
                }
                _ => {}
            }
            Flow::Continue
        },
    )?;
    if let Some(e) = error {
        return Err(anyhow::Error::from(e).context("publishing the truth"));
    }
    s.exit = match exit {
        Exit::Terminated => "terminated".into(),
        Exit::Stopped => "stopped".into(),
    };
    Ok(s)
}
