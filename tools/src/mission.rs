//! `dualcam mission FILE`: the mission as a controller flies it, checked as the controller
//! checks it (the file, the working volume, every set-point in the cameras' view of the rig),
//! with the rig's vehicle and the input limits of eq. (32). `--json` is what a controller
//! written in another language reads (`python/dualcam/controller.py`), so that it flies what
//! dualcam checked and never parses a mission its own way.

use std::path::PathBuf;

use clap::Args;
use dualcam_controller::mission::{Mission, StepKind};
use dualcam_ipc::FlightMode;
use dualcam_model::InputLimits;

/// `dualcam mission`.
#[derive(Debug, Args)]
pub struct MissionArgs {
    /// The mission file (TOML, see services/controller/src/mission.rs).
    pub mission: PathBuf,
    #[command(flatten)]
    pub rig: dualcam_model::rig::RigArg,
    /// One JSON object: settings, steps, vehicle.
    #[arg(long)]
    pub json: bool,
}

/// The mission, its steps each with its flight mode, target, duration, yaw and timeout.
pub fn plan(mission: &Mission, vehicle: &dualcam_model::QuadParams) -> serde_json::Value {
    let s = &mission.settings;
    let steps: Vec<serde_json::Value> = mission
        .steps
        .iter()
        .map(|st| {
            let (mode, flight, target, duration) = match st.kind {
                StepKind::TakeOff { z } => ("take-off", FlightMode::TakeOff, Some(z), None),
                StepKind::Hover { duration } => ("hover", FlightMode::Hover, None, Some(duration)),
                StepKind::ClimbDescend { z } => {
                    ("climb-descend", FlightMode::ClimbDescend, Some(z), None)
                }
                StepKind::LeftRight { y } => ("left-right", FlightMode::LeftRight, Some(y), None),
                StepKind::ForwardReverse { x } => {
                    ("forward-reverse", FlightMode::ForwardReverse, Some(x), None)
                }
                StepKind::Land => ("land", FlightMode::Land, None, None),
                StepKind::TakeOffFrom { z } => {
                    ("take-off-from", FlightMode::TakeOff, Some(z), None)
                }
                StepKind::Follow { z, duration, .. } => {
                    ("follow", FlightMode::Follow, Some(z), Some(duration))
                }
                StepKind::LandOn { .. } => ("land-on", FlightMode::LandOn, None, None),
            };
            serde_json::json!({
                "mode": mode,
                "flight_mode": flight as u8,
                "target": target,
                "duration": duration,
                "yaw": st.yaw,
                "timeout": st.timeout,
            })
        })
        .collect();
    let lim = InputLimits::eq32(vehicle);
    serde_json::json!({
        "settings": {
            "position_tolerance": s.position_tolerance,
            "speed_tolerance": s.speed_tolerance,
            "climb_rate": s.climb_rate,
            "move_rate": s.move_rate,
            "land_rate": s.land_rate,
            "ground_z": s.ground_z,
            "yaw_rate_deg": s.yaw_rate_deg,
        },
        "steps": steps,
        "vehicle": {
            "mass": vehicle.mass,
            "arm": vehicle.arm,
            "ix": vehicle.ix,
            "iy": vehicle.iy,
            "iz": vehicle.iz,
            "c": vehicle.c,
            "g": vehicle.g,
            "fmax": vehicle.fmax,
            "lo": lim.lo,
            "hi": lim.hi,
        },
    })
}

/// Runs `dualcam mission`.
pub fn run(a: MissionArgs) -> anyhow::Result<()> {
    let mission = Mission::load(&a.mission)?;
    let rig = a.rig.get();
    mission
        .check_view(&rig.rig, [0.0, 0.0])
        .map_err(|e| anyhow::anyhow!("{}: {e}", a.mission.display()))?;
    let p = plan(&mission, &rig.vehicle);
    if a.json {
        println!("{p}");
        return Ok(());
    }
    println!("{}: {} steps", a.mission.display(), mission.steps.len());
    for (i, st) in p["steps"].as_array().into_iter().flatten().enumerate() {
        let what = match (&st["target"], &st["duration"]) {
            (serde_json::Value::Number(t), _) => format!(" to {t} m"),
            (_, serde_json::Value::Number(d)) => format!(" for {d} s"),
            _ => String::new(),
        };
        println!(
            "  {:>3}  {}{what} (timeout {} s)",
            i + 1,
            st["mode"].as_str().unwrap_or("?"),
            st["timeout"]
        );
    }
    Ok(())
}
