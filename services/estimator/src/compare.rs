//! The simulations of §4.2: Table 1 (every method on the same noisy observations along the
//! paper's path) and Fig. 12 (the stereo error against the baseline).
//!
//! Observations are made by the camera model: each blob centre projected through the full
//! lens model, and its area by the disc's solid angle, A = π r² f² |n·ĉ| / (D² cos³γ) (see
//! [`crate::direct`]). Noise, as the paper states it: "a random error up to five pixels" on
//! image values, read as an error vector uniform over the disc of radius 5 px; "a random error
//! of magnitude ±2" on areas, read as uniform in [−2, 2] px².

use dualcam_model::camera::{CameraId, Rigid, body_pose};
use nalgebra::Vector3;
use rand::Rng;
use serde::Serialize;

use crate::{Method, Obs, Observations, Pose, Setup, estimate};

/// Noise on the observations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Noise {
    /// Largest image error, px (uniform over the disc of this radius).
    pub pixel: f64,
    /// Largest area error, px² (uniform in ±this).
    pub area: f64,
}

impl Noise {
    /// The paper's: 5 px, ±2 px².
    pub const PAPER: Noise = Noise {
        pixel: 5.0,
        area: 2.0,
    };
    /// None.
    pub const NONE: Noise = Noise {
        pixel: 0.0,
        area: 0.0,
    };
}

/// What a camera at `cam` (its frame into W) with intrinsics `k` sees of blob discs given in W.
fn view(
    k: &dualcam_model::camera::Intrinsics,
    radius: f64,
    cam: &Rigid,
    discs: &[(u8, Vector3<f64>, Vector3<f64>)],
    noise: Noise,
    rng: &mut impl Rng,
) -> Vec<Obs> {
    let to_cam = cam.inverse();
    let mut out = Vec::new();
    for (number, c, n) in discs {
        let pc = to_cam.apply(c);
        let nc = to_cam.apply_dir(n);
        let d = pc.norm();
        let dir = pc / d;
        let facing = -nc.dot(&dir);
        let Some(uv) = k.project(&pc) else { continue };
        if facing <= 0.0 || !k.contains(&uv) {
            continue;
        }
        let area = crate::predicted_area(k, radius, &pc, &nc);
        let (mut u, mut v, mut a) = (uv.x, uv.y, area);
        if noise.pixel > 0.0 {
            let r = noise.pixel * rng.r#gen::<f64>().sqrt();
            let phi = rng.gen_range(0.0..std::f64::consts::TAU);
            u += r * phi.cos();
            v += r * phi.sin();
        }
        if noise.area > 0.0 {
            a += rng.gen_range(-noise.area..=noise.area);
        }
        out.push(Obs {
            number: *number,
            u,
            v,
            area: a,
        });
    }
    out
}

/// The observations of a body pose by the ground, on-board and second ground cameras.
pub fn observe(setup: &Setup, truth: &Pose, noise: Noise, rng: &mut impl Rng) -> Observations {
    let rig = &setup.rig;
    let body = truth.rigid();
    let world = |camera| -> Vec<(u8, Vector3<f64>, Vector3<f64>)> {
        rig.world_blobs(camera, &body)
            .into_iter()
            .map(|(b, c, n)| (b.number, c, n))
            .collect()
    };
    let ground_discs = world(CameraId::Ground);
    let stereo_cam = setup.stereo_camera();
    let radius = rig.layout.radius;
    Observations {
        ground: view(
            &rig.ground,
            radius,
            &rig.ground_in_world,
            &ground_discs,
            noise,
            rng,
        ),
        onboard: view(
            &rig.onboard,
            radius,
            &rig.camera_in_world(CameraId::Onboard, &body),
            &world(CameraId::Onboard),
            noise,
            rng,
        ),
        stereo: view(&rig.ground, radius, &stereo_cam, &ground_discs, noise, rng),
    }
}

/// The paper's path at step `i` of `steps`: (22, 22, 104) → (60, 60, 180) cm while pitch,
/// roll and yaw go from (0.7, 0.9, 2)° to (14, 18, 40)° (the paper's θ, ψ, φ).
pub fn path_pose(i: usize, steps: usize) -> Pose {
    let s = if steps > 1 {
        i as f64 / (steps - 1) as f64
    } else {
        0.0
    };
    let lerp = |a: f64, b: f64| a + (b - a) * s;
    let p = [lerp(0.22, 0.60), lerp(0.22, 0.60), lerp(1.04, 1.80)];
    let (pitch, roll, yaw) = (lerp(0.7, 14.0), lerp(0.9, 18.0), lerp(2.0, 40.0));
    let b = body_pose(p, [yaw.to_radians(), pitch.to_radians(), roll.to_radians()]);
    Pose {
        rotation: b.rotation,
        position: b.translation,
    }
}

/// One method's row of Table 1.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub method: String,
    /// Mean angular error, degrees.
    pub angle_deg: f64,
    /// Mean position error, cm.
    pub position_cm: f64,
    /// Estimates that failed (counted, not averaged).
    pub failures: usize,
    pub samples: usize,
}

/// The paper's Table 1: (method, angular error °, position error cm).
pub const PAPER_TABLE_1: [(Method, f64, f64); 5] = [
    (Method::Direct, 10.2166, 1.5575),
    (Method::FourPoint, 3.0429, 3.0807),
    (Method::TwoCamera, 1.2232, 1.2668),
    (Method::Linear, 4.3700, 1.8731),
    (Method::Stereo, 6.5467, 1.1681),
];

/// Runs `methods` on the same observations: `steps` poses along the path, each observed
/// `repeats` times with fresh noise.
pub fn table(
    setup: &Setup,
    methods: &[Method],
    steps: usize,
    repeats: usize,
    noise: Noise,
    rng: &mut impl Rng,
) -> Vec<Row> {
    table_progress(setup, methods, steps, repeats, noise, rng, &mut || {})
}

/// [`table`], calling `step_done` after each pose of the path (a progress bar's tick).
pub fn table_progress(
    setup: &Setup,
    methods: &[Method],
    steps: usize,
    repeats: usize,
    noise: Noise,
    rng: &mut impl Rng,
    step_done: &mut dyn FnMut(),
) -> Vec<Row> {
    let mut sums = vec![(0.0, 0.0, 0usize, 0usize); methods.len()];
    for i in 0..steps {
        let truth = path_pose(i, steps);
        for _ in 0..repeats {
            let obs = observe(setup, &truth, noise, rng);
            for (m, s) in methods.iter().zip(sums.iter_mut()) {
                match estimate(*m, &obs, setup) {
                    Ok(est) => {
                        let (a, p) = est.errors(&truth);
                        s.0 += a.to_degrees();
                        s.1 += p * 100.0;
                        s.3 += 1;
                    }
                    Err(_) => s.2 += 1,
                }
            }
        }
        step_done();
    }
    methods
        .iter()
        .zip(sums)
        .map(|(m, (a, p, fail, ok))| Row {
            method: m.name().into(),
            angle_deg: if ok > 0 { a / ok as f64 } else { f64::NAN },
            position_cm: if ok > 0 { p / ok as f64 } else { f64::NAN },
            failures: fail,
            samples: ok + fail,
        })
        .collect()
}

/// Fig. 12: the stereo method's mean errors for each baseline (m).
pub fn stereo_sweep(
    setup: &Setup,
    baselines: &[f64],
    steps: usize,
    repeats: usize,
    noise: Noise,
    rng: &mut impl Rng,
) -> Vec<(f64, Row)> {
    stereo_sweep_progress(setup, baselines, steps, repeats, noise, rng, &mut || {})
}

/// [`stereo_sweep`], calling `step_done` after each pose of each baseline's path.
pub fn stereo_sweep_progress(
    setup: &Setup,
    baselines: &[f64],
    steps: usize,
    repeats: usize,
    noise: Noise,
    rng: &mut impl Rng,
    step_done: &mut dyn FnMut(),
) -> Vec<(f64, Row)> {
    baselines
        .iter()
        .map(|&d| {
            let mut s = Setup {
                stereo_baseline: d,
                ..setup.clone()
            };
            // the sweep places the second camera itself
            s.rig.stereo_in_world = None;
            let row = table_progress(&s, &[Method::Stereo], steps, repeats, noise, rng, step_done)
                .remove(0);
            (d, row)
        })
        .collect()
}

/// The layout's blob separation L, m (the distance from the centre to an arm blob; opposite
/// blobs are 2L apart).
pub fn blob_separation(rig: &dualcam_model::camera::Rig) -> f64 {
    rig.layout
        .blob(3)
        .map_or(0.0, |b| (b.centre.x.powi(2) + b.centre.y.powi(2)).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualcam_model::camera::random_pose;
    use proptest::prelude::*;
    use rand::SeedableRng;

    fn methods() -> Vec<Method> {
        let mut m = vec![
            Method::TwoCamera,
            Method::Direct,
            Method::FourPoint,
            Method::Linear,
            Method::Stereo,
            Method::Joint,
        ];
        if cfg!(feature = "opencv-pnp") {
            m.extend([Method::PnpIppe, Method::PnpSqpnp]);
        }
        m
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn without_noise_every_method_recovers_the_pose(seed in 0u64..1_000_000) {
            let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
            let setup = Setup::default();
            let (p, ypr) = random_pose(&mut rng);
            let b = body_pose(p, ypr);
            let truth = Pose { rotation: b.rotation, position: b.translation };
            let obs = observe(&setup, &truth, Noise::NONE, &mut rng);
            // poses where a camera misses a blob are for the degradation tests
            prop_assume!(obs.ground.len() == 5 && obs.onboard.len() == 1 && obs.stereo.len() == 5);
            for m in methods() {
                let est = match estimate(m, &obs, &setup) {
                    // a mirror pose within half a pixel of the true one is refused even
                    // without noise: a tracker's centroids are not better than that
                    Err(e) if m == Method::PnpIppe && e.to_string().contains("ambiguous planar pose") => continue,
                    r => r.map_err(|e| TestCaseError::fail(format!("{m:?}: {e}")))?,
                };
                let (a, d) = est.errors(&truth);
                prop_assert!(a < 1e-6 && d < 1e-6, "{:?}: {:.3e} rad, {:.3e} m at {:?}", m, a, d, (p, ypr));
            }
        }
    }

    #[test]
    fn with_noise_the_errors_order_as_expected() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let setup = Setup::table1();
        let rows = table(&setup, &methods(), 40, 5, Noise::PAPER, &mut rng);
        let get = |name: &str| rows.iter().find(|r| r.method == name).unwrap();
        let (two, joint, direct) = (get("two-camera"), get("joint (ours)"), get("direct"));
        for r in &rows {
            if r.method == "OpenCV IPPE" {
                // it refuses the poses its mirror fits as well (the ambiguity test above)
                assert!(r.failures < r.samples * 3 / 4, "{r:?}");
            } else {
                assert_eq!(r.failures, 0, "{r:?}");
            }
        }
        // the two-camera method has the least angular error of the paper's five
        for other in ["direct", "four-point", "linear", "stereo"] {
            assert!(two.angle_deg < get(other).angle_deg, "{rows:?}");
        }
        // ours beats it on both, and beats the paper's two-camera figures (1.22°, 1.27 cm)
        assert!(
            joint.angle_deg < two.angle_deg && joint.position_cm < two.position_cm,
            "{rows:?}"
        );
        assert!(
            joint.angle_deg < 1.2232 && joint.position_cm < 1.2668,
            "{rows:?}"
        );
        // the two-camera method is within a factor two of the paper's figures
        assert!(
            two.angle_deg < 2.0 * 1.2232 && two.angle_deg > 1.2232 / 2.0,
            "{rows:?}"
        );
        assert!(
            two.position_cm < 2.0 * 1.2668 && two.position_cm > 1.2668 / 2.0,
            "{rows:?}"
        );
        // the ground-only linear methods lose the most in angle
        assert!(
            get("linear").angle_deg > direct.angle_deg
                && get("four-point").angle_deg > two.angle_deg,
            "{rows:?}"
        );
        // more noise, more error
        let calm = table(
            &setup,
            &[Method::TwoCamera],
            40,
            5,
            Noise {
                pixel: 1.0,
                area: 0.5,
            },
            &mut rng,
        );
        assert!(calm[0].angle_deg < two.angle_deg / 2.0);
    }

    #[test]
    fn errors_name_the_blob_by_its_number_and_colour() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let setup = Setup::table1();
        let good = observe(&setup, &path_pose(10, 50), Noise::NONE, &mut rng);
        // without blob 3 (and 4): the four-point, linear and PnP methods lack points; the
        // message names the first one missing, not blob 1, and by its colour too
        let mut few = good.clone();
        few.ground.retain(|o| o.number != 3 && o.number != 4);
        let mut methods_short = vec![Method::FourPoint, Method::Linear];
        #[cfg(feature = "opencv-pnp")]
        methods_short.extend([Method::PnpIppe, Method::PnpSqpnp]);
        for m in methods_short {
            let e = estimate(m, &few, &setup).unwrap_err().to_string();
            assert_eq!(e, "blob 3 (green) not seen by the ground camera", "{m:?}");
        }
        let mut no_onboard = good.clone();
        no_onboard.onboard.clear();
        let e = estimate(Method::TwoCamera, &no_onboard, &setup)
            .unwrap_err()
            .to_string();
        assert_eq!(e, "blob 2 (magenta) not seen by the onboard camera");
        let mut nan = good.clone();
        let n = nan.ground[1].number;
        nan.ground[1].u = f64::NAN;
        let e = estimate(Method::Linear, &nan, &setup)
            .unwrap_err()
            .to_string();
        let name = &setup.rig.layout.blob(n).unwrap().name;
        assert!(
            e.starts_with(&format!(
                "observation of blob {n} ({name}) by the ground camera"
            )),
            "{e}"
        );
    }

    #[test]
    fn four_blobs_three_on_a_line_are_refused_by_the_planar_methods() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let setup = Setup::table1();
        let good = observe(&setup, &path_pose(10, 50), Noise::NONE, &mut rng);
        // blobs 1, 3 and 5 lie on the body's x axis: with blob 6 hidden, the four seen fix
        // no homography (IPPE gave poses 47–52° wrong that reprojected within 40 px)
        let mut line = good.clone();
        line.ground.retain(|o| o.number != 6);
        let mut planar = vec![Method::FourPoint, Method::Linear];
        #[cfg(feature = "opencv-pnp")]
        planar.extend([Method::PnpIppe, Method::PnpSqpnp]);
        for m in planar.iter().copied() {
            let e = estimate(m, &line, &setup).unwrap_err().to_string();
            assert!(
                e.contains("lie on one line (blobs 1 (red), 3 (green), 5 (yellow))"),
                "{m:?}: {e}"
            );
            // all five: four of them (3, 4, 5, 6) have no three on a line
            assert!(estimate(m, &good, &setup).is_ok(), "{m:?}");
        }
        // the two-camera method needs only blob 1, an arm blob and the on-board view
        assert!(estimate(Method::TwoCamera, &line, &setup).is_ok());
    }

    #[cfg(feature = "opencv-pnp")]
    #[test]
    fn ippe_refuses_a_pose_its_mirror_fits_as_well_and_keeps_the_ones_it_can_tell_apart() {
        let setup = Setup::table1();
        let mut rng = rand::rngs::StdRng::seed_from_u64(4);
        let (mut refused, mut kept, mut wrong_kept) = (0, 0, 0);
        for i in 0..100 {
            let truth = path_pose(i, 100);
            let obs = observe(
                &setup,
                &truth,
                Noise {
                    pixel: 5.0,
                    area: 0.0,
                },
                &mut rng,
            );
            match estimate(Method::PnpIppe, &obs, &setup) {
                Ok(p) => {
                    kept += 1;
                    let off = nalgebra::Rotation3::from_matrix_unchecked(
                        p.rotation.transpose() * truth.rotation,
                    )
                    .angle()
                    .to_degrees();
                    // the mirror pose is 30–60° from the true one; noise alone gives < 12°
                    wrong_kept += usize::from(off > 20.0);
                }
                Err(e) => {
                    let e = e.to_string();
                    assert!(
                        e.starts_with("degenerate geometry: ambiguous planar pose: two poses"),
                        "{e}"
                    );
                    refused += 1;
                }
            }
        }
        // at the paper's 5 px noise, a share of the path is ambiguous and refused; what is
        // kept is the true pose, not its mirror (without the check, 1 in 69 was the mirror,
        // 42° off)
        assert!(refused > 10 && kept > 40, "refused {refused}, kept {kept}");
        assert_eq!(wrong_kept, 0, "kept {kept}");
        // noise-free, nothing is ambiguous
        for i in (0..100).step_by(9) {
            let obs = observe(&setup, &path_pose(i, 100), Noise::NONE, &mut rng);
            assert!(estimate(Method::PnpIppe, &obs, &setup).is_ok(), "pose {i}");
        }
    }

    #[test]
    fn missing_nan_and_degenerate_inputs_are_errors_not_poses() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let setup = Setup::table1();
        let truth = path_pose(10, 50);
        let good = observe(&setup, &truth, Noise::NONE, &mut rng);
        let mut no_onboard = good.clone();
        no_onboard.onboard.clear();
        assert!(estimate(Method::TwoCamera, &no_onboard, &setup).is_err());
        assert!(
            estimate(Method::Linear, &no_onboard, &setup).is_ok(),
            "ground-only methods go on"
        );
        let mut nan = good.clone();
        nan.ground[2].u = f64::NAN;
        let mut inf = good.clone();
        inf.onboard[0].v = f64::INFINITY;
        let mut far = good.clone();
        far.ground[0].u = 1e9;
        let mut two_only = good.clone();
        two_only.ground.truncate(2);
        let mut zero_area = good.clone();
        zero_area.ground[1].area = 0.0;
        for m in methods() {
            for (what, o) in [
                ("NaN", &nan),
                ("far", &far),
                ("empty", &Observations::default()),
            ] {
                assert!(estimate(m, o, &setup).is_err(), "{m:?} accepted {what}");
            }
            // blob 1 and one arm blob, with the on-board camera's blob, are enough for the
            // two-camera method (§4.1); the ground-only methods need more
            let two = estimate(m, &two_only, &setup);
            if matches!(m, Method::TwoCamera | Method::Joint) {
                let (a, d) = two.unwrap().errors(&truth);
                assert!(a < 1e-6 && d < 1e-6);
            } else {
                assert!(two.is_err(), "{m:?} accepted two blobs");
            }
        }
        assert!(estimate(Method::TwoCamera, &inf, &setup).is_err());
        assert!(estimate(Method::Direct, &zero_area, &setup).is_err());
        // all blobs on one point: degenerate, not a pose
        let mut same = good.clone();
        for o in &mut same.ground {
            o.u = 320.0;
            o.v = 240.0;
        }
        for m in methods() {
            assert!(
                estimate(m, &same, &setup).is_err(),
                "{m:?} made a pose of five coincident blobs"
            );
        }
    }

    fn rig_file(name: &str) -> dualcam_model::camera::Rig {
        let path = format!("{}/../../deploy/rigs/{name}", env!("CARGO_MANIFEST_DIR"));
        dualcam_model::rig::load(std::path::Path::new(&path))
            .unwrap()
            .rig
    }

    /// Every estimate of one set-up and another on the same observations, as bits.
    fn bits(a: &Setup, b: &Setup, seed: u64) -> (Vec<Vec<u64>>, Vec<Vec<u64>>) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let (mut xa, mut xb) = (Vec::new(), Vec::new());
        for i in 0..40 {
            let obs = observe(a, &path_pose(i, 40), Noise::PAPER, &mut rng);
            for m in methods() {
                for (setup, out) in [(a, &mut xa), (b, &mut xb)] {
                    out.push(match crate::estimate(m, &obs, setup) {
                        Ok(p) => p
                            .rotation
                            .iter()
                            .chain(p.position.iter())
                            .map(|v| v.to_bits())
                            .collect(),
                        Err(e) => vec![e.to_string().len() as u64],
                    });
                }
            }
            let g = crate::joint::ground_only(&obs, &a.rig, &crate::joint::Weights::TRACKER)
                .map(|p| p.position.iter().map(|v| v.to_bits()).collect());
            let h = crate::joint::ground_only(&obs, &b.rig, &crate::joint::Weights::TRACKER)
                .map(|p| p.position.iter().map(|v| v.to_bits()).collect());
            xa.push(g.unwrap_or_default());
            xb.push(h.unwrap_or_default());
        }
        (xa, xb)
    }

    #[test]
    fn the_shipped_rig_files_give_the_built_in_poses_to_the_bit() {
        // the live set's rig
        let (a, b) = bits(&Setup::default(), &Setup::of_rig(rig_file("sim.toml")), 5);
        assert_eq!(a, b);
        assert!(
            a.iter().filter(|v| v.len() > 1).count() > 100,
            "poses, not only errors"
        );
        // Table 1's rig, the stereo camera included
        let file = Setup::of_rig(rig_file("table1.toml"));
        assert_eq!(file.stereo_camera(), Setup::table1().stereo_camera());
        let (a, b) = bits(&Setup::table1(), &file, 6);
        assert_eq!(a, b);
    }
}
