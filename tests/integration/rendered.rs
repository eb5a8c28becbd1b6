//! The trackers against rendered frames with known truth, and against garbage.

use std::path::Path;

use dualcam_camera::render::{BlobState, Disc, RenderConfig, Renderer, TruthBlob};
use dualcam_model::camera::{CameraId, Rig, body_pose, random_pose};
use dualcam_tracker::baseline::Baseline;
use dualcam_tracker::cmvision::{Region, Tracker, TrackerConfig};
use dualcam_tracker::table::ColorTable;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};

fn sim_table() -> ColorTable {
    ColorTable::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/colors/sim.txt"))
        .unwrap()
}

fn find(regions: &[Region], class: u8) -> Option<&Region> {
    regions.iter().find(|r| r.class == class)
}

/// Renders random poses and checks every visible blob is found where the truth says, and
/// nothing else is.
fn check_poses(
    noise: f64,
    lighting: f64,
    centroid_px: f64,
    area_rel: f64,
    seed: u64,
) -> (usize, f64) {
    let rig = Rig::default();
    let table = sim_table();
    let mut ours = Tracker::new(table.clone(), TrackerConfig::default());
    let mut reference = Baseline::new(&table, 1);
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut checked = 0;
    let mut worst_agreement: f64 = 0.0;
    for camera in [CameraId::Ground, CameraId::Onboard] {
        let cfg = RenderConfig {
            noise_std: noise,
            lighting,
            seed,
            ..RenderConfig::default()
        };
        let mut r = Renderer::new(camera, rig.clone(), cfg);
        let mut frame = vec![0u8; r.frame_len()];
        for _ in 0..40 {
            let (p, ypr) = random_pose(&mut rng);
            let truth: Vec<TruthBlob> = r.render(&body_pose(p, ypr), &mut frame);
            let found = ours.track(&frame, 640, 480, 1280).unwrap().to_vec();
            let base = reference.track(&frame, 640, 480, 1280).unwrap();
            for t in &truth {
                let got = find(&found, t.class);
                match t.state {
                    BlobState::Visible => {
                        let g = got.unwrap_or_else(|| {
                            panic!(
                                "visible blob {t:?} not found in {found:?}; {:?}",
                                ours.stats
                            )
                        });
                        let err = ((g.u - t.u).powi(2) + (g.v - t.v).powi(2)).sqrt();
                        assert!(
                            err <= centroid_px,
                            "blob {} off by {err:.3} px: {g:?} vs {t:?}",
                            t.number
                        );
                        // edge pixels decide the area: allow the relative bound, or a band of
                        // 0.4 px around the perimeter for small blobs, whichever is larger
                        let r_px = (t.area / std::f64::consts::PI).sqrt();
                        let bound = area_rel.max(2.0 * std::f64::consts::PI * r_px * 0.4 / t.area);
                        let rel = (f64::from(g.area) / t.area - 1.0).abs();
                        assert!(
                            rel <= bound,
                            "blob {} area {} vs {:.1}",
                            t.number,
                            g.area,
                            t.area
                        );
                        let b = find(&base, t.class).expect("the baseline finds it too");
                        let d = ((g.u - b.u).powi(2) + (g.v - b.v).powi(2)).sqrt();
                        worst_agreement = worst_agreement.max(d);
                        checked += 1;
                    }
                    BlobState::Hidden | BlobState::Clipped => {
                        assert!(
                            got.is_none(),
                            "{:?} blob {} was reported: {got:?}",
                            t.state,
                            t.number
                        )
                    }
                    BlobState::Occluded | BlobState::NearBorder => {}
                }
            }
            // nothing is invented: every blob reported is a blob this camera can see
            for g in &found {
                assert!(
                    truth
                        .iter()
                        .any(|t| t.class == g.class && t.state != BlobState::Hidden),
                    "invented {g:?}"
                );
            }
        }
    }
    (checked, worst_agreement)
}

#[test]
fn without_noise_centroids_are_within_half_a_pixel_and_the_trackers_agree() {
    let (checked, agreement) = check_poses(0.0, 1.0, 0.5, 0.05, 11);
    assert!(checked > 100, "only {checked} visible blobs checked");
    assert!(agreement <= 0.5, "the trackers differ by {agreement:.3} px");
}

#[test]
fn with_noise_and_lighting_changes_the_blobs_are_still_found() {
    for (gain, seed) in [(0.7, 21), (1.35, 22)] {
        // noise and a darker or brighter scene move edge pixels in or out of the class:
        // the area is held to 10% here, 5% without noise
        let (checked, agreement) = check_poses(2.0, gain, 0.5, 0.10, seed);
        assert!(checked > 100);
        assert!(
            agreement <= 0.5,
            "gain {gain}: the trackers differ by {agreement:.3} px"
        );
    }
}

fn disc(class: u8, x: f64, y: f64, z: f64, yuv: (u8, u8, u8)) -> Disc {
    Disc {
        number: class + 1,
        class,
        yuv,
        centre: Vector3::new(x, y, z),
        normal: Vector3::new(0.0, 0.0, -1.0),
        radius: 0.025,
    }
}

#[test]
fn occluded_out_of_view_and_merged_blobs_are_missing_not_invented() {
    let table = sim_table();
    let mut ours = Tracker::new(table, TrackerConfig::default());
    let cfg = RenderConfig {
        noise_std: 0.0,
        ..RenderConfig::default()
    };
    let mut r = Renderer::new(CameraId::Ground, Rig::default(), cfg);
    let mut frame = vec![0u8; r.frame_len()];
    let red = (81, 99, 214);
    let green = (113, 91, 74);
    let blue = (72, 200, 102);
    let yellow = (185, 42, 143);
    let scene = [
        // red: two discs of the same colour overlapping, as if merged
        disc(0, 0.0, 0.0, 1.2, red),
        disc(0, 0.035, 0.0, 1.2, red),
        // green: half hidden behind a nearer blue disc
        disc(2, 0.15, 0.1, 1.5, green),
        disc(3, 0.1255, 0.0667, 1.0, blue),
        // yellow: out of view
        disc(4, 2.0, 0.0, 1.0, yellow),
    ];
    let truth = r.render_discs(&scene, &mut frame);
    assert_eq!(truth[2].state, BlobState::Occluded);
    let found = ours.track(&frame, 640, 480, 1280).unwrap().to_vec();
    assert!(
        find(&found, 0).is_none(),
        "merged red pair reported as one blob: {found:?}"
    );
    assert!(
        find(&found, 2).is_none(),
        "half-occluded green reported: {found:?}"
    );
    assert!(find(&found, 4).is_none());
    // the occluder itself is whole and found
    let b = find(&found, 3).expect("the blue occluder");
    assert!((b.u - truth[3].u).abs() < 0.5 && (b.v - truth[3].v).abs() < 0.5);
    assert!(ours.stats.rejected_shape >= 2, "{:?}", ours.stats);
}

#[test]
fn garbage_frames_never_crash_and_rarely_yield_a_blob() {
    let table = sim_table();
    let mut ours = Tracker::new(table.clone(), TrackerConfig::default());
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let mut frame = vec![0u8; 640 * 480 * 2];
    let frames = 200;
    let mut false_blobs = 0;
    for i in 0..frames {
        match i % 3 {
            // uniform random bytes
            0 => rng.fill(&mut frame[..]),
            // random bytes in runs of 2 to 40 bytes (streaky garbage, like a torn DMA)
            1 => {
                let mut at = 0;
                while at < frame.len() {
                    let n = rng.gen_range(2..40).min(frame.len() - at);
                    let v: u8 = rng.r#gen();
                    frame[at..at + n].fill(v);
                    at += n;
                }
            }
            // all one value
            _ => frame.fill(rng.r#gen()),
        }
        false_blobs += ours.track(&frame, 640, 480, 1280).unwrap().len();
    }
    // the stated rate: at most one false blob per 20 garbage frames
    let rate = false_blobs as f64 / frames as f64;
    assert!(
        rate <= 0.05,
        "{false_blobs} false blobs in {frames} garbage frames"
    );
    // wrong dimensions, formats and sizes are errors, not panics
    assert!(ours.track(&frame[..1000], 640, 480, 1280).is_err());
    assert!(ours.track(&frame, 641, 480, 1282).is_err());
    assert!(ours.track(&frame, 0, 0, 0).is_err());
    assert!(ours.track(&frame, 640, 480, 10).is_err());
    assert!(ours.track(&[], 640, 480, 1280).is_err());
    let mut base = Baseline::new(&table, 1);
    assert!(base.track(&frame[..1000], 640, 480, 1280).is_err());
}

/// The chroma prefilter skips only what holds no class pixel: with it and without it the
/// tracker returns the same regions and statistics, on rendered scenes (clean, noisy, dim,
/// bright), garbage, and a frame whose width is not a whole number of prefilter chunks and
/// whose stride has padding.
#[test]
fn the_prefilter_changes_nothing_but_the_time() {
    let table = sim_table();
    let mut fast = Tracker::new(table.clone(), TrackerConfig::default());
    let mut plain = Tracker::new(table, TrackerConfig::default());
    plain.set_prefilter(false);
    assert!(!plain.prefilter_active());
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2")
        && std::env::var_os("DUALCAM_TRACKER_NO_SIMD").is_none()
    {
        assert!(
            fast.prefilter_active(),
            "AVX2 is here, the prefilter must be used"
        );
    }
    let rig = Rig::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(77);
    let mut compare = |frame: &[u8], w: u32, h: u32, stride: u32, what: &str| {
        let a = fast.track(frame, w, h, stride).map(<[Region]>::to_vec);
        let b = plain.track(frame, w, h, stride).map(<[Region]>::to_vec);
        assert_eq!(a, b, "{what}: regions differ");
        assert_eq!(fast.stats, plain.stats, "{what}: statistics differ");
        a.map_or(0, |r| r.len())
    };
    let mut found = 0;
    for (camera, noise, lighting) in [
        (CameraId::Ground, 0.0, 1.0),
        (CameraId::Ground, 2.0, 0.7),
        (CameraId::Onboard, 2.0, 1.35),
        (CameraId::Onboard, 0.0, 1.0),
    ] {
        let cfg = RenderConfig {
            noise_std: noise,
            lighting,
            seed: 3,
            ..RenderConfig::default()
        };
        let mut r = Renderer::new(camera, rig.clone(), cfg);
        let mut frame = vec![0u8; r.frame_len()];
        for i in 0..25 {
            let (p, ypr) = random_pose(&mut rng);
            r.render(&body_pose(p, ypr), &mut frame);
            found += compare(&frame, 640, 480, 1280, &format!("{camera:?} pose {i}"));
            // the same picture cut to 634 columns (79 chunks and 1 pair) in a padded stride
            let (w, stride) = (634usize, 1300usize);
            let mut cut = vec![0u8; stride * 480];
            for row in 0..480 {
                cut[row * stride..row * stride + w * 2]
                    .copy_from_slice(&frame[row * 1280..row * 1280 + w * 2]);
            }
            compare(&cut, w as u32, 480, stride as u32, "cut frame");
        }
    }
    assert!(found > 150, "the scenes hold blobs: {found}");
    let mut frame = vec![0u8; 640 * 480 * 2];
    for i in 0..30 {
        rng.fill(&mut frame[..]);
        compare(&frame, 640, 480, 1280, &format!("garbage {i}"));
    }
}
