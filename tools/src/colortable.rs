//! `dualcam colortable`: builds a colour table from labelled samples, as the paper does from
//! several images under several lighting conditions (§5).
//!
//! - `--sim`: the samples are the pixels the simulated cameras render wholly inside each blob,
//!   over random poses of the working volume, for each lighting gain given, with sensor
//!   noise. This is how `deploy/colors/sim.txt` is made.
//! - `--sample CLASS:IMAGE:X,Y,W,H` (repeatable): the pixels of a rectangle of an image file
//!   (any format OpenCV reads), converted to the cameras' YUV (BT.601 limited range).
//!
//! It prints, per class, the share of its own samples the table takes and the share of each
//! other class's samples it wrongly takes, and for `--sim` the false-positive rate on
//! background pixels.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use dualcam_camera::model::{CameraId, Rig, body_pose, random_pose};
use dualcam_camera::render::{RenderConfig, Renderer};
use dualcam_tracker::table::{BuildOptions, ClassSamples, ColorTable, build};
use rand::{Rng, SeedableRng};

/// Arguments of `dualcam colortable`.
#[derive(Debug, Args)]
pub struct ColortableArgs {
    /// Samples from the simulated cameras.
    #[arg(long)]
    pub sim: bool,
    /// Lighting gains for --sim.
    #[arg(long, value_delimiter = ',', default_value = "0.6,0.8,1.0,1.25,1.5")]
    pub lighting: Vec<f64>,
    /// Random poses per lighting gain for --sim.
    #[arg(long, default_value_t = 40)]
    pub poses: usize,
    /// Sensor noise for --sim (code values).
    #[arg(long, default_value_t = 2.0)]
    pub noise: f64,
    /// Samples from an image: CLASS:IMAGE:X,Y,W,H (a rectangle inside one blob).
    #[arg(long)]
    pub sample: Vec<String>,
    /// Margin added around the values seen, code values.
    #[arg(long, default_value_t = 6)]
    pub margin: u8,
    /// Minimum blob area written into the table, px.
    #[arg(long, default_value_t = 12)]
    pub min_area: u32,
    /// Seed of the poses and noise.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Output file.
    #[arg(long, short)]
    pub out: PathBuf,
    /// The rig of --sim: its cameras render its blobs, one class per blob colour.
    #[command(flatten)]
    pub rig: dualcam_model::rig::RigArg,
}

/// Samples of every layout class from the simulated cameras; returns them and the
/// background pixels seen.
pub fn sim_samples(
    rig: &Rig,
    lighting: &[f64],
    poses: usize,
    noise: f64,
    seed: u64,
) -> (Vec<ClassSamples>, Vec<(u8, u8, u8)>) {
    let mut samples: Vec<ClassSamples> = rig
        .layout
        .blobs
        .iter()
        .map(|b| ClassSamples {
            name: b.name.clone(),
            yuv: Vec::new(),
        })
        .collect();
    let mut background = Vec::new();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let lo = lighting.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = lighting.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let pb = crate::util::progress((lighting.len() * 2 * poses) as u64, "rendering samples");
    for (li, &gain) in lighting.iter().enumerate() {
        for camera in [CameraId::Ground, CameraId::Onboard] {
            let cfg = RenderConfig {
                noise_std: noise,
                lighting: gain,
                seed: seed + li as u64,
                ..RenderConfig::default()
            };
            let mut r = Renderer::new(camera, rig.clone(), cfg);
            let mut frame = vec![0u8; r.frame_len()];
            let w = r.intrinsics().width as usize;
            let mut labels = vec![0u8; frame.len() / 2];
            for k in 0..poses {
                pb.inc(1);
                // half the frames at the listed gain, half anywhere between the extremes, so
                // the table has no holes between the listed conditions
                r.set_lighting(if k % 2 == 0 {
                    gain
                } else {
                    rng.gen_range(lo..=hi)
                });
                let (p, ypr) = random_pose(&mut rng);
                let discs = r.discs(&body_pose(p, ypr));
                r.render_labelled(&discs, &mut frame, Some(&mut labels));
                for (i, &l) in labels.iter().enumerate() {
                    let pair = (i / 2) * 4;
                    let y = frame[pair + (i % 2) * 2];
                    let (u, v) = (frame[pair + 1], frame[pair + 3]);
                    // both pixels of a pair must be inside for its chroma to be the blob's
                    let mate = labels[i ^ 1];
                    if l != 0 && mate == l {
                        samples[l as usize - 1].yuv.push((y, u, v));
                    } else if l == 0 && mate == 0 && i % 97 == 0 && (i % w) > 2 {
                        background.push((y, u, v));
                    }
                }
            }
        }
    }
    pb.finish_and_clear();
    (samples, background)
}

fn image_samples(specs: &[String]) -> anyhow::Result<Vec<ClassSamples>> {
    use opencv::prelude::*;
    let mut out: Vec<ClassSamples> = Vec::new();
    for spec in specs {
        let mut parts = spec.splitn(3, ':');
        let (Some(class), Some(image), Some(rect)) = (parts.next(), parts.next(), parts.next())
        else {
            bail!("--sample {spec:?}: write CLASS:IMAGE:X,Y,W,H");
        };
        let nums: Vec<i32> = rect
            .split(',')
            .map(|v| v.trim().parse::<i32>())
            .collect::<Result<_, _>>()
            .with_context(|| format!("--sample {spec:?}: X,Y,W,H must be whole numbers"))?;
        let [x, y, w, h] = nums[..] else {
            bail!("--sample {spec:?}: the rectangle needs four numbers X,Y,W,H");
        };
        let img = opencv::imgcodecs::imread(image, opencv::imgcodecs::IMREAD_COLOR)
            .with_context(|| format!("--sample {spec:?}: reading {image}"))?;
        if img.empty() {
            bail!("--sample {spec:?}: {image} is not an image OpenCV can read");
        }
        let (iw, ih) = (img.cols(), img.rows());
        if w <= 0 || h <= 0 || x < 0 || y < 0 || x + w > iw || y + h > ih {
            bail!("--sample {spec:?}: the rectangle is outside the {iw}x{ih} image");
        }
        let entry = match out.iter_mut().position(|c| c.name == class) {
            Some(i) => &mut out[i],
            None => {
                out.push(ClassSamples {
                    name: class.into(),
                    yuv: Vec::new(),
                });
                out.last_mut().expect("just pushed")
            }
        };
        for row in y..y + h {
            let line: &[opencv::core::Vec3b] = img.at_row(row)?;
            for px in &line[x as usize..(x + w) as usize] {
                let c = dualcam_camera::model::Rgb(px[2], px[1], px[0]);
                entry.yuv.push(dualcam_camera::yuv::rgb_to_yuv(c));
            }
        }
    }
    Ok(out)
}

/// Runs `dualcam colortable`.
pub fn run(a: ColortableArgs) -> anyhow::Result<()> {
    if a.sim != a.sample.is_empty() {
        bail!("give either --sim or one or more --sample CLASS:IMAGE:X,Y,W,H");
    }
    if a.lighting.iter().any(|g| !(g.is_finite() && *g > 0.0)) {
        bail!(
            "--lighting {:?}: gains must be positive numbers",
            a.lighting
        );
    }
    let (samples, background, how) = if a.sim {
        let (s, b) = sim_samples(&a.rig.get().rig, &a.lighting, a.poses, a.noise, a.seed);
        (
            s,
            b,
            format!(
                "built by `dualcam colortable --sim` from simulated frames: lighting gains {:?} and between, {} poses each, noise {}, seed {}",
                a.lighting, a.poses, a.noise, a.seed
            ),
        )
    } else {
        (
            image_samples(&a.sample)?,
            Vec::new(),
            format!("built by `dualcam colortable` from {}", a.sample.join(" ")),
        )
    };
    let opt = BuildOptions {
        margin: a.margin,
        min_area: a.min_area,
        ..BuildOptions::default()
    };
    let (table, confusion) = build(&samples, opt).map_err(anyhow::Error::msg)?;
    println!(
        "{:<10} {:>9} {:>7}  taken from the other classes",
        "class", "samples", "taken"
    );
    for (i, s) in samples.iter().enumerate() {
        let others: Vec<String> = samples
            .iter()
            .enumerate()
            .filter(|(j, _)| *j != i)
            .map(|(j, o)| format!("{} {:.4}", o.name, confusion[j][i]))
            .collect();
        println!(
            "{:<10} {:>9} {:>7.4}  {}",
            s.name,
            s.yuv.len(),
            confusion[i][i],
            others.join(", ")
        );
    }
    if !background.is_empty() {
        let fp = background
            .iter()
            .filter(|&&(y, u, v)| table.classify(y, u, v) != 0)
            .count();
        println!(
            "background pixels taken by any class: {fp} of {} ({:.5})",
            background.len(),
            fp as f64 / background.len() as f64
        );
    }
    let text = table.to_text(&how);
    ColorTable::parse(&text, "generated")
        .map_err(|e| anyhow::anyhow!("the generated table does not parse back: {e}"))?;
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(&a.out, text).with_context(|| format!("writing {}", a.out.display()))?;
    println!("wrote {}", a.out.display());
    Ok(())
}
