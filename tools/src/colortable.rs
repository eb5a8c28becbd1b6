//! `dualcam colortable`: builds a colour table from labelled samples, as the paper does from
//! several images under several lighting conditions (§5).
//!
//! - `--sim`: the samples are the pixels the simulated cameras render wholly inside each blob,
//!   over random poses of the working volume, for each lighting gain given, with sensor
//!   noise. This is how `deploy/colors/sim.txt` is made.
//! - `--labels FILE.toml`: labelled regions of frames of videos or of images (see
//!   [`Label`]): a rectangle or a circle inside one blob, each in its lighting level.
//! - `--sample CLASS:FILE[#FRAME]:X,Y,W,H` or `CLASS:FILE[#FRAME]:@X,Y,R` (repeatable): one
//!   such region on the command line.
//!
//! Labelled frames are read as the camera service reads a `file:` source (YUYV, the chroma of
//! a pixel pair shared), so the samples are what the tracker will see. The samples of one
//! file and frame (or of the `level` a label names) are one lighting level; between the
//! levels each class takes every value from its lowest to its highest (interpolation), so no
//! hole opens between sampled brightnesses (`--no-interpolate` keeps only the values seen).
//!
//! It prints, per class, the share of its own samples the table takes, the share of each
//! other class's samples it wrongly takes, and the gaps between the levels (filled or not),
//! and for `--sim` the false-positive rate on background pixels.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use dualcam_camera::model::{CameraId, Rig, body_pose, random_pose};
use dualcam_camera::render::{RenderConfig, Renderer};
use dualcam_tracker::table::{BuildOptions, BuildReport, ClassSamples, ColorTable, build};

pub mod labels;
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
    /// A labelled region: CLASS:FILE[#FRAME]:X,Y,W,H (a rectangle) or CLASS:FILE[#FRAME]:@X,Y,R
    /// (a circle) inside one blob of an image or of a video's frame (0-based).
    #[arg(long)]
    pub sample: Vec<String>,
    /// A TOML file of labelled regions ([[label]] class, file, frame, rect or circle, level).
    #[arg(long)]
    pub labels: Option<PathBuf>,
    /// Keep only the values seen: no interpolation between the lighting levels (the gaps are
    /// still reported).
    #[arg(long)]
    pub no_interpolate: bool,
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
            levels: Vec::new(),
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
                        samples[l as usize - 1].level(li).push((y, u, v));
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

/// The build's report: per class its samples and levels, the share taken, the share of the
/// other classes' samples it takes, and its gaps between levels.
pub fn describe(samples: &[ClassSamples], report: &BuildReport) -> String {
    use std::fmt::Write as _;
    let mut out = format!(
        "{:<10} {:>9} {:>6} {:>7}  taken from the other classes\n",
        "class", "samples", "levels", "taken"
    );
    for (i, s) in samples.iter().enumerate() {
        let others: Vec<String> = samples
            .iter()
            .enumerate()
            .filter(|(j, _)| *j != i)
            .map(|(j, o)| format!("{} {:.4}", o.name, report.confusion[j][i]))
            .collect();
        let levels = s.levels.iter().filter(|l| !l.is_empty()).count();
        let _ = writeln!(
            out,
            "{:<10} {:>9} {:>6} {:>7.4}  {}",
            s.name,
            s.len(),
            levels,
            report.confusion[i][i],
            others.join(", ")
        );
    }
    for (i, s) in samples.iter().enumerate() {
        let light: Vec<String> = report.light[i].iter().map(|l| format!("{l:.2}")).collect();
        let (gaps, holes) = (report.gaps_text(i), report.holes_text(i));
        let _ = write!(
            out,
            "{}: levels lit {} (relative to the dimmest)",
            s.name,
            light.join(", ")
        );
        match (gaps.is_empty(), holes.is_empty()) {
            (true, _) => {
                let _ = writeln!(out, "; no gap between them");
            }
            (false, true) => {
                let _ = writeln!(
                    out,
                    "; the gaps between them ({gaps}) filled by interpolation"
                );
            }
            (false, false) => {
                let _ = writeln!(
                    out,
                    "; HOLES {holes} (of the gaps {gaps}): lighting there is not taken; sample a level in between{}",
                    if gaps == holes {
                        " or drop --no-interpolate"
                    } else {
                        ""
                    }
                );
            }
        }
    }
    out
}

/// Runs `dualcam colortable`.
pub fn run(a: ColortableArgs) -> anyhow::Result<()> {
    let labelled = !a.sample.is_empty() || a.labels.is_some();
    if a.sim == labelled {
        bail!(
            "give either --sim, or --labels FILE.toml and/or --sample CLASS:FILE[#FRAME]:X,Y,W,H"
        );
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
        let mut labels = Vec::new();
        if let Some(path) = &a.labels {
            labels.extend(labels::load(path)?);
        }
        for spec in &a.sample {
            labels.push(labels::Label::parse_spec(spec)?);
        }
        let mut from: Vec<String> = a
            .labels
            .iter()
            .map(|p| format!("--labels {}", p.display()))
            .collect();
        from.extend(a.sample.iter().map(|s| format!("--sample {s}")));
        (
            labels::samples(&labels)?,
            Vec::new(),
            format!(
                "built by `dualcam colortable` from {}{}",
                from.join(" "),
                if a.no_interpolate {
                    " --no-interpolate"
                } else {
                    ""
                }
            ),
        )
    };
    let opt = BuildOptions {
        margin: a.margin,
        min_area: a.min_area,
        interpolate: !a.no_interpolate,
        ..BuildOptions::default()
    };
    let (table, report) = build(&samples, opt).map_err(anyhow::Error::msg)?;
    print!("{}", describe(&samples, &report));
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
