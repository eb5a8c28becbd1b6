//! `dualcam track`: runs a tracker over videos, images or directories of images and prints
//! one JSON line per frame, for users and for checking against other tools:
//!
//! `{"input":"clip.avi","frame":0,"camera":"ground","width":640,"height":480,
//!   "blobs":[{"class":"red","class_index":0,"u":321.4,"v":240.1,"area":512,"bbox":[309,228,333,252]}]}`
//!
//! `dualcam estimate` reads these lines.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use dualcam_camera::source::Capture;
use dualcam_tracker::baseline::Baseline;
use dualcam_tracker::cmvision::{Region, Tracker, TrackerConfig};
use dualcam_tracker::table::ColorTable;
use serde::Serialize;

/// Arguments of `dualcam track`.
#[derive(Debug, Args)]
pub struct TrackArgs {
    /// Videos, image files or directories of images.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// The colour table.
    #[arg(
        long,
        env = "DUALCAM_COLOR_TABLE",
        default_value = "deploy/colors/sim.txt"
    )]
    pub table: PathBuf,
    /// Which camera took the frames (written into each line for `dualcam estimate`).
    #[arg(long, default_value = "ground")]
    pub camera: String,
    /// Use the OpenCV baseline tracker instead of ours.
    #[arg(long)]
    pub baseline: bool,
}

/// One blob in a `dualcam track` line.
#[derive(Debug, Serialize, serde::Deserialize, Clone, PartialEq)]
pub struct BlobLine {
    pub class: String,
    pub class_index: u8,
    pub u: f64,
    pub v: f64,
    pub area: u32,
    pub bbox: [u16; 4],
}

/// One `dualcam track` line.
#[derive(Debug, Serialize, serde::Deserialize, Clone, PartialEq)]
pub struct FrameLine {
    pub input: String,
    pub frame: u64,
    pub camera: String,
    pub width: u32,
    pub height: u32,
    pub blobs: Vec<BlobLine>,
}

/// Runs `dualcam track`.
pub fn run(a: TrackArgs) -> anyhow::Result<()> {
    if !matches!(a.camera.as_str(), "ground" | "onboard") {
        anyhow::bail!("--camera {:?}: ground or onboard", a.camera);
    }
    let table = ColorTable::load(&a.table).map_err(|e| anyhow::anyhow!("colour table {e}"))?;
    let names: Vec<String> = table.classes.iter().map(|c| c.name.clone()).collect();
    let mut ours = Tracker::new(table.clone(), TrackerConfig::default());
    let mut base = Baseline::new(&table, 1);
    let mut frame = vec![0u8; 640 * 480 * 2];
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    for input in &a.inputs {
        let mut cap = if Capture::is_image(input) {
            Capture::images(vec![input.clone()])
        } else {
            Capture::file(input, None, false)
        }?;
        let mut n = 0u64;
        while let Some(f) = cap.read(&mut frame, 0)? {
            let len = (f.width * f.height * 2) as usize;
            let regions: Vec<Region> = if a.baseline {
                base.track(&frame[..len], f.width, f.height, f.width * 2)?
            } else {
                ours.track(&frame[..len], f.width, f.height, f.width * 2)?
                    .to_vec()
            };
            let line = FrameLine {
                input: input.display().to_string(),
                frame: n,
                camera: a.camera.clone(),
                width: f.width,
                height: f.height,
                blobs: regions
                    .iter()
                    .map(|r| BlobLine {
                        class: names.get(r.class as usize).cloned().unwrap_or_default(),
                        class_index: r.class,
                        u: r.u,
                        v: r.v,
                        area: r.area,
                        bbox: r.bbox,
                    })
                    .collect(),
            };
            writeln!(out, "{}", serde_json::to_string(&line)?).context("writing to stdout")?;
            n += 1;
        }
    }
    Ok(())
}
