//! `dualcam estimate`: blob observations as JSON lines in (the lines `dualcam track` writes,
//! whose `camera` is ground or onboard), poses as JSON lines out. Lines of the two cameras
//! with the same `frame` number make one instant; an instant with only ground lines uses the
//! ground-only methods (and says `fallback`). A line that is not valid JSON of that shape is
//! an error naming its line number.
//!
//! Out: `{"frame":3,"valid":true,"method":"two-camera","fallback":false,
//!        "position_m":[…],"yaw_pitch_roll_deg":[…],"error":null}`

use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use dualcam_estimator::{Method, Obs, Observations, Setup, accept, estimate, joint};

use crate::track::FrameLine;

/// Arguments of `dualcam estimate`.
#[derive(Debug, Args)]
pub struct EstimateArgs {
    /// The method for instants seen by both cameras.
    #[arg(long, value_enum, default_value = "two-camera")]
    pub method: Method,
    /// Input file (default: standard input).
    #[arg(long)]
    pub input: Option<PathBuf>,
    /// The rig: its cameras, and its blobs, matched to the lines' classes by name.
    #[command(flatten)]
    pub rig: dualcam_model::rig::RigArg,
}

/// Runs `dualcam estimate`.
pub fn run(a: EstimateArgs) -> anyhow::Result<()> {
    let reader: Box<dyn BufRead> = match &a.input {
        Some(p) => Box::new(std::io::BufReader::new(
            std::fs::File::open(p).with_context(|| format!("opening {}", p.display()))?,
        )),
        None => Box::new(std::io::BufReader::new(std::io::stdin())),
    };
    let name = a
        .input
        .as_ref()
        .map_or("standard input".to_string(), |p| p.display().to_string());
    let rig = a.rig.get();
    a.method
        .check_rig(&rig.rig)
        .map_err(|e| anyhow::anyhow!("rig {}: {e}", rig.source))?;
    let layout = &rig.rig.layout;
    let mut frames: BTreeMap<u64, Observations> = BTreeMap::new();
    for (n, line) in reader.lines().enumerate() {
        let line = line.with_context(|| format!("reading {name}"))?;
        if line.trim().is_empty() {
            continue;
        }
        let f: FrameLine = serde_json::from_str(&line)
            .with_context(|| format!("{name}:{}: not a `dualcam track` line", n + 1))?;
        let obs: Vec<Obs> = f
            .blobs
            .iter()
            // by colour name: a class the rig's layout does not have is not a blob of it
            .filter_map(|b| layout.by_name(&b.class).map(|spec| (spec.number, b)))
            .map(|(number, b)| Obs {
                number,
                u: b.u,
                v: b.v,
                area: f64::from(b.area),
            })
            .collect();
        let entry = frames.entry(f.frame).or_default();
        match f.camera.as_str() {
            "ground" => entry.ground.extend(obs),
            "onboard" => entry.onboard.extend(obs),
            other => bail!("{name}:{}: camera {other:?}: ground or onboard", n + 1),
        }
    }
    let setup = Setup::of_rig(rig.rig.clone());
    let out = std::io::stdout();
    let mut out = out.lock();
    for (frame, obs) in frames {
        let fallback = obs.onboard.is_empty();
        let (method, result) = if fallback {
            (
                "ground-only",
                joint::ground_only(&obs, &setup.rig, &joint::Weights::TRACKER)
                    .and_then(|p| accept(&obs, &setup.rig, p).map(|(p, _)| p)),
            )
        } else {
            (a.method.name(), estimate(a.method, &obs, &setup))
        };
        let line = match result {
            Ok(p) => {
                let (yaw, pitch, roll) = dualcam_model::frames::yaw_pitch_roll(&p.rotation);
                serde_json::json!({
                    "frame": frame, "valid": true, "method": method, "fallback": fallback,
                    "position_m": [p.position.x, p.position.y, p.position.z],
                    "yaw_pitch_roll_deg": [yaw.to_degrees(), pitch.to_degrees(), roll.to_degrees()],
                    "error": null,
                })
            }
            Err(e) => serde_json::json!({
                "frame": frame, "valid": false, "method": method, "fallback": fallback,
                "position_m": null, "yaw_pitch_roll_deg": null, "error": e.to_string(),
            }),
        };
        writeln!(out, "{line}").context("writing to stdout")?;
    }
    Ok(())
}
