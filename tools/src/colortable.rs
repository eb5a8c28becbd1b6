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
    let pb =
        dualcam_bench::util::progress((lighting.len() * 2 * poses) as u64, "rendering samples");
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
    let (table, report) = build(&samples, opt)?;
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

#[cfg(test)]
mod drawn_tests {
    use super::*;
    use dualcam_calibrate::drawn::{DrawnDisc, Look, layout_discs, scene, write_video, yuyv};
    use dualcam_tracker::cmvision::{Region, Tracker, TrackerConfig};
    use dualcam_tracker::table::{BuildOptions, ColorTable, build};
    use rand::{Rng, SeedableRng};

    const LEVELS: [f64; 3] = [0.55, 1.0, 1.6];

    /// A table from a video of three frames, one per lighting level, labelled with a circle
    /// inside each disc (the labels file written as a user would); with and without
    /// interpolation.
    fn tables_from_footage(dir: &std::path::Path) -> (ColorTable, ColorTable, String) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let mut frames = Vec::new();
        let mut toml = String::new();
        for (n, &gain) in LEVELS.iter().enumerate() {
            let discs = layout_discs(&[22.0; 6], &mut rng);
            frames.push(scene(&discs, Look::even(gain, 100 + n as u64)).unwrap());
            let layout = dualcam_model::camera::Layout::paper();
            for d in &discs {
                toml += &format!(
                    "[[label]]\nclass = \"{}\"\nfile = \"levels.avi\"\nframe = {n}\ncircle = [{:.1}, {:.1}, {:.1}]\n\n",
                    layout.blobs[d.class as usize].name,
                    d.x,
                    d.y,
                    0.6 * d.r
                );
            }
        }
        write_video(&dir.join("levels.avi"), &frames).unwrap();
        std::fs::write(dir.join("labels.toml"), &toml).unwrap();
        let samples = labels::samples(&labels::load(&dir.join("labels.toml")).unwrap()).unwrap();
        assert_eq!(samples.len(), 6);
        assert!(
            samples
                .iter()
                .all(|s| s.levels.iter().filter(|l| !l.is_empty()).count() == 3)
        );
        let (full, report) = build(&samples, BuildOptions::default()).unwrap();
        let (holey, _) = build(
            &samples,
            BuildOptions {
                interpolate: false,
                ..BuildOptions::default()
            },
        )
        .unwrap();
        (full, holey, describe(&samples, &report))
    }

    /// Per drawn disc, the regions of its class near it, and the regions near no disc.
    fn matched<'a>(
        discs: &[DrawnDisc],
        regions: &'a [Region],
    ) -> (Vec<Vec<&'a Region>>, Vec<&'a Region>) {
        let mut per = vec![Vec::new(); discs.len()];
        let mut stray = Vec::new();
        for r in regions {
            match discs
                .iter()
                .position(|d| d.class == r.class && (r.u - d.x).hypot(r.v - d.y) < d.r + 2.0)
            {
                Some(i) => per[i].push(r),
                None => stray.push(r),
            }
        }
        (per, stray)
    }

    fn tracker(table: &ColorTable) -> Tracker {
        Tracker::new(
            table.clone(),
            TrackerConfig {
                max_per_class: 8,
                ..TrackerConfig::default()
            },
        )
    }

    /// Scenes at lighting between and around the sampled levels, and with lighting steps,
    /// discs of 5–40 px radius, blur and noise.
    fn test_scenes() -> Vec<(Vec<DrawnDisc>, Look)> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let mut out = Vec::new();
        let gains = [0.6, 0.68, 0.76, 0.84, 0.92, 1.08, 1.18, 1.28, 1.38, 1.5];
        for (k, &g) in gains.iter().chain(&[0.7, 1.3, 0.8]).enumerate() {
            let mut radii = [0.0; 6];
            for r in &mut radii {
                *r = rng.gen_range(5.0..40.0);
            }
            let discs = layout_discs(&radii, &mut rng);
            let mut look = Look {
                blur: rng.gen_range(0.6..1.6),
                noise: rng.gen_range(2.0..4.0),
                ..Look::even(g, 200 + k as u64)
            };
            if k >= gains.len() {
                // a lighting step across the frame
                look.gain = (g, 2.0 - g);
                look.split = rng.gen_range(200.0..440.0);
            }
            out.push((discs, look));
        }
        out
    }

    #[test]
    fn a_table_from_three_lighting_levels_of_a_video_finds_every_drawn_disc_whole() {
        let dir = tempfile::tempdir().unwrap();
        let (full, holey, report) = tables_from_footage(dir.path());
        let mut t = tracker(&full);
        let mut errors = Vec::new();
        let mut missed_holey = 0;
        for (discs, look) in test_scenes() {
            // a step's edge through a disc makes two colours of one disc: keep the discs off it
            let discs: Vec<DrawnDisc> = discs
                .into_iter()
                .filter(|d| look.split == 0.0 || (d.x - look.split).abs() > d.r + 4.0)
                .collect();
            let img = yuyv(&scene(&discs, look).unwrap());
            let regions = t.track(&img, 640, 480, 1280).unwrap().to_vec();
            let (per, stray) = matched(&discs, &regions);
            assert!(stray.is_empty(), "{look:?}: false blobs {stray:?}");
            for (d, found) in discs.iter().zip(&per) {
                if found.len() != 1 {
                    let mut inside = std::collections::BTreeMap::new();
                    let (mut lo, mut hi) = ([255u8; 3], [0u8; 3]);
                    for y in (d.y - d.r * 0.7) as usize..(d.y + d.r * 0.7) as usize {
                        for x in (d.x - d.r * 0.7) as usize..(d.x + d.r * 0.7) as usize {
                            let pair = (y * 640 + (x & !1)) * 2;
                            let yuv = [img[(y * 640 + x) * 2], img[pair + 1], img[pair + 3]];
                            *inside
                                .entry(full.classify(yuv[0], yuv[1], yuv[2]))
                                .or_insert(0) += 1;
                            for c in 0..3 {
                                lo[c] = lo[c].min(yuv[c]);
                                hi[c] = hi[c].max(yuv[c]);
                            }
                        }
                    }
                    eprintln!(
                        "inside: {inside:?} yuv {lo:?}..{hi:?} stats {:?}\n{}",
                        t.stats,
                        full.to_text("")
                    );
                }
                assert_eq!(
                    found.len(),
                    1,
                    "{look:?}: disc {d:?} found as {found:?}\n{report}"
                );
                assert!(
                    !found[0].occluded,
                    "{look:?}: a whole disc flagged: {d:?} {:?}",
                    found[0]
                );
                errors.push((found[0].u - d.x).hypot(found[0].v - d.y));
            }
            let mut h = tracker(&holey);
            let regions = h.track(&img, 640, 480, 1280).unwrap().to_vec();
            let (per, _) = matched(&discs, &regions);
            missed_holey += per.iter().filter(|f| f.len() != 1).count();
        }
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        let max = errors.iter().copied().fold(0.0, f64::max);
        eprintln!(
            "{} drawn discs all found whole: centroid error mean {mean:.3} px, max {max:.3} px; without interpolation {missed_holey} missed or torn\n{report}",
            errors.len()
        );
        assert!(errors.len() >= 70);
        assert!(mean < 0.35 && max < 1.2, "mean {mean}, max {max}");
        assert!(
            report.contains("filled by interpolation") && !report.contains("HOLES"),
            "{report}"
        );
        // the table without interpolation has holes that some of these discs fall into
        assert!(missed_holey > 0);
    }

    #[test]
    fn partly_occluded_drawn_discs_are_flagged_or_dropped_never_listed_as_whole() {
        let dir = tempfile::tempdir().unwrap();
        let (full, _, _) = tables_from_footage(dir.path());
        let mut t = tracker(&full);
        // the same tracker without the flag: the shape test alone
        let mut unflagged = Tracker::new(
            full.clone(),
            TrackerConfig {
                max_per_class: 8,
                max_asymmetry: 0.0,
                ..TrackerConfig::default()
            },
        );
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let (mut flagged, mut dropped, mut cut_total) = (0, 0, 0);
        let mut passed_shape_off = Vec::new();
        for k in 0..12 {
            let mut radii = [0.0; 6];
            for r in &mut radii {
                *r = rng.gen_range(12.0..40.0);
            }
            let mut discs = layout_discs(&radii, &mut rng);
            // three of the six partly hidden: from a sliver to well past half
            for d in discs.iter_mut().step_by(2) {
                d.cut = Some(rng.gen_range(0.4..0.85));
            }
            let look = Look {
                blur: rng.gen_range(0.6..1.4),
                ..Look::even(rng.gen_range(0.65..1.45), 300 + k)
            };
            let img = yuyv(&scene(&discs, look).unwrap());
            let regions = t.track(&img, 640, 480, 1280).unwrap().to_vec();
            let (per, _) = matched(&discs, &regions);
            let plain = unflagged.track(&img, 640, 480, 1280).unwrap().to_vec();
            let (plain, _) = matched(&discs, &plain);
            for (d, found) in discs.iter().zip(&plain) {
                if d.cut.is_some() {
                    passed_shape_off.extend(found.iter().map(|r| (r.u - d.x).hypot(r.v - d.y)));
                }
            }
            for (d, found) in discs.iter().zip(&per) {
                let whole: Vec<_> = found.iter().filter(|r| !r.occluded).collect();
                if let Some(cut) = d.cut {
                    cut_total += 1;
                    assert!(
                        whole.is_empty(),
                        "disc cut at {cut:.2} of its diameter listed as whole: {d:?} {whole:?}"
                    );
                    if found.is_empty() {
                        dropped += 1;
                    } else {
                        flagged += 1;
                    }
                } else {
                    assert_eq!(whole.len(), 1, "{d:?}: {found:?}");
                }
            }
        }
        let worst = passed_shape_off.iter().copied().fold(0.0, f64::max);
        eprintln!(
            "{cut_total} partly hidden discs: {flagged} flagged occluded, {dropped} dropped by the shape test; without the flag {} pass as whole, centroids up to {worst:.1} px off",
            passed_shape_off.len()
        );
        // the shape test alone lets through the discs the flag catches, their centroids off
        assert!(flagged >= 5 && passed_shape_off.len() == flagged && worst > 3.0);
    }
}
