//! Pose estimation of the quadrotor from blob observations (§4 of the paper).
//!
//! Every method takes [`Observations`] (blob centroids and areas per camera, by the paper's
//! blob numbers) and the [`Setup`] (the rig of `dualcam_model::camera`: one definition of
//! intrinsics, extrinsics and blob layout) and returns a [`Pose`] of the body in W, or an
//! [`EstimateError`] saying why not (missing blobs, degenerate geometry, non-finite input),
//! never a made-up pose.
//!
//! - [`two_camera`]: the paper's method, §4.1 (eqs. 33–45), derived again (see the module);
//! - [`direct`]: depth of each blob from its area, back-projection, rigid fit (§4.2);
//! - [`four_point`]: the linear N-point method of Ansar & Daniilidis (2001);
//! - [`linear`]: homography of the coplanar blobs (Sharp, Shakernia & Sastry 2001);
//! - [`stereo`]: two ground cameras a baseline apart, triangulation and a rigid fit;
//! - [`joint`]: ours: non-linear least squares over both cameras' observations, started from
//!   the two-camera solution;
//! - [`pnp`]: OpenCV `solvePnP` (IPPE, SQPnP) as an independent reference;
//! - [`compare`]: the simulations of Table 1 and Fig. 12.

use dualcam_model::camera::{BlobSpec, Intrinsics, Rig, Rigid};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

pub mod compare;
pub mod direct;
pub mod four_point;
pub mod fused;
pub mod joint;
pub mod linear;
#[cfg(feature = "opencv-pnp")]
pub mod pnp;
pub mod service;
pub mod stereo;
pub mod two_camera;

/// One blob seen by one camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Obs {
    /// Paper number of the blob, 1..=6.
    pub number: u8,
    /// Centroid, px.
    pub u: f64,
    pub v: f64,
    /// Area, px².
    pub area: f64,
}

/// What the cameras saw at one instant.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Observations {
    /// The ground camera (blobs 1, 3–6).
    pub ground: Vec<Obs>,
    /// The on-board camera (blob 2).
    pub onboard: Vec<Obs>,
    /// The second ground camera of the stereo pair (blobs 1, 3–6), when there is one.
    pub stereo: Vec<Obs>,
}

/// The rig and the stereo baseline.
#[derive(Debug, Clone, PartialEq)]
pub struct Setup {
    pub rig: Rig,
    /// The second ground camera of the stereo method sits at (baseline, 0, 0) in W from the
    /// first.
    pub stereo_baseline: f64,
    /// Where both stereo cameras look (a verging pair), or `None` for the second camera
    /// parallel to the first.
    pub stereo_aim: Option<Vector3<f64>>,
}

impl Default for Setup {
    fn default() -> Self {
        Self {
            rig: Rig::default(),
            stereo_baseline: 0.6,
            stereo_aim: None,
        }
    }
}

/// A camera at `position` looking at `target`, its x axis as near x_W as the aim allows.
pub fn camera_looking_at(position: Vector3<f64>, target: Vector3<f64>) -> Rigid {
    let aim = (target - position).normalize();
    let x = (Vector3::x() - aim * aim.x).normalize();
    let y = aim.cross(&x);
    Rigid {
        rotation: Matrix3::from_columns(&[x, y, aim]),
        translation: position,
    }
}

impl Setup {
    /// The set-up of Table 1: the ground camera turned toward the middle of the paper's path
    /// (the paper's EVI-D30 is a pan/tilt camera that follows the vehicle; fixed straight up,
    /// ours would lose the arm blobs over much of the path). W stays at its optical centre.
    pub fn table1() -> Self {
        let target = Vector3::new(0.41, 0.41, 1.42);
        let mut s = Self::default();
        s.rig.ground_in_world = camera_looking_at(Vector3::zeros(), target);
        s.stereo_aim = Some(target);
        s
    }

    /// The set-up of a rig (from a rig file): its stereo camera, when it has one, is the
    /// second ground camera; otherwise the default baseline.
    pub fn of_rig(rig: Rig) -> Self {
        Self {
            rig,
            ..Self::default()
        }
    }

    /// The second stereo camera's frame into W: the rig's, or at `stereo_baseline` along x_W
    /// from the first (aimed at `stereo_aim` if set).
    pub fn stereo_camera(&self) -> Rigid {
        if let Some(s) = self.rig.stereo_in_world {
            return s;
        }
        let g = self.rig.ground_in_world;
        let position = g.translation + Vector3::new(self.stereo_baseline, 0.0, 0.0);
        match self.stereo_aim {
            Some(target) => camera_looking_at(position, target),
            None => Rigid {
                rotation: g.rotation,
                translation: position,
            },
        }
    }
}

/// A pose of the body: `rotation` maps B into W, `position` is the centre of gravity in W.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub rotation: Matrix3<f64>,
    pub position: Vector3<f64>,
}

impl Pose {
    /// As a rigid transform B → W.
    pub fn rigid(&self) -> Rigid {
        Rigid {
            rotation: self.rotation,
            translation: self.position,
        }
    }

    /// Eq. (46): the angle of R⁻¹·R_est (rad) and the position distance (m).
    pub fn errors(&self, truth: &Pose) -> (f64, f64) {
        (
            dualcam_model::frames::rotation_angle_between(&truth.rotation, &self.rotation),
            (self.position - truth.position).norm(),
        )
    }
}

/// The methods.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// The paper's two-camera method.
    TwoCamera,
    /// Depth from blob area.
    Direct,
    /// Ansar & Daniilidis linear N-point.
    FourPoint,
    /// Homography of the coplanar blobs.
    Linear,
    /// Two ground cameras.
    Stereo,
    /// Ours: joint least squares over both cameras.
    Joint,
    /// OpenCV solvePnP, IPPE.
    PnpIppe,
    /// OpenCV solvePnP, SQPnP.
    PnpSqpnp,
}

/// A planar method given a rig whose body blobs are not in one plane ([`Method::check_rig`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "the {method} method needs every body blob in one plane z_B = const; blob {blob} ({name}) is at z_B = {z} and blob 1 at {z1}"
)]
pub struct NotPlanar {
    pub method: &'static str,
    pub blob: u8,
    pub name: String,
    /// The blob's height in the body frame, and blob 1's, m.
    pub z: f64,
    pub z1: f64,
}

impl Method {
    /// Whether this method can use the rig's layout (the rig file's own checks have made
    /// sure blobs 1 and 2 ring the lenses and the body blobs span a plane): the linear and
    /// PnP methods need the body blobs in one plane z_B = const, the stereo method a second
    /// ground camera or the default baseline.
    pub fn check_rig(self, rig: &Rig) -> Result<(), NotPlanar> {
        // the homography and both PnP solvers take the body blobs' plane as z = 0
        let planar = matches!(self, Self::Linear | Self::PnpIppe | Self::PnpSqpnp);
        if planar {
            let z1 = rig.layout.body_point(1).map_or(0.0, |p| p.z);
            if let Some(b) = rig
                .layout
                .body_blobs()
                .find(|b| (b.centre.z - z1).abs() > 0.001)
            {
                return Err(NotPlanar {
                    method: self.name(),
                    blob: b.number,
                    name: b.name.clone(),
                    z: b.centre.z,
                    z1,
                });
            }
        }
        Ok(())
    }

    /// The wire value of `PoseEstimate::method`.
    pub fn wire(self) -> dualcam_ipc::PoseMethod {
        use dualcam_ipc::PoseMethod as P;
        match self {
            Self::TwoCamera => P::TwoCamera,
            Self::Direct => P::Direct,
            Self::FourPoint | Self::PnpIppe | Self::PnpSqpnp => P::FourPoint,
            Self::Linear => P::Linear,
            Self::Stereo => P::Stereo,
            Self::Joint => P::JointRefine,
        }
    }

    /// Name as printed.
    pub fn name(self) -> &'static str {
        match self {
            Self::TwoCamera => "two-camera",
            Self::Direct => "direct",
            Self::FourPoint => "four-point",
            Self::Linear => "linear",
            Self::Stereo => "stereo",
            Self::Joint => "joint (ours)",
            Self::PnpIppe => "OpenCV IPPE",
            Self::PnpSqpnp => "OpenCV SQPnP",
        }
    }
}

/// Why there is no pose.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimateError {
    /// A blob the method needs was not seen.
    #[error("blob {number}{} not seen by the {camera} camera", named(name))]
    Missing {
        camera: &'static str,
        number: u8,
        /// The blob's colour name in the rig's layout (empty until [`EstimateError::named`]).
        name: String,
    },
    /// An input is NaN, infinite or outside the image.
    #[error(
        "observation of blob {number}{} by the {camera} camera is not usable: {why}",
        named(name)
    )]
    BadInput {
        camera: &'static str,
        number: u8,
        name: String,
        why: String,
    },
    /// The geometry does not determine a pose (collinear rays, points behind a camera…).
    #[error("degenerate geometry: {0}")]
    Degenerate(String),
    /// The method is not available in this build.
    #[error("{0}")]
    Unavailable(String),
    /// The ground camera is on a pan/tilt head and its angles at the capture are not known.
    #[error(
        "the ground camera's head angles at this capture are not known (is dualcam-head running and answering?)"
    )]
    HeadUnknown,
}

fn named(name: &str) -> String {
    if name.is_empty() {
        String::new()
    } else {
        format!(" ({name})")
    }
}

impl EstimateError {
    /// Blob `number` was not seen by `camera`.
    pub fn missing(camera: &'static str, number: u8) -> Self {
        Self::Missing {
            camera,
            number,
            name: String::new(),
        }
    }

    /// Blob `number`'s observation by `camera` is not usable.
    pub fn bad_input(camera: &'static str, number: u8, why: impl Into<String>) -> Self {
        Self::BadInput {
            camera,
            number,
            name: String::new(),
            why: why.into(),
        }
    }

    /// The error with its blob named by `layout`'s colour name ("blob 1 (red)").
    pub fn named(mut self, layout: &dualcam_model::camera::Layout) -> Self {
        if let Self::Missing { number, name, .. } | Self::BadInput { number, name, .. } = &mut self
            && let Some(b) = layout.blob(*number)
        {
            name.clone_from(&b.name);
        }
        self
    }
}

/// The largest RMS reprojection error, over the ground camera's blobs, of an accepted pose, px.
pub const MAX_RMS_PX: f64 = 40.0;

/// Runs `method`.
pub fn estimate(method: Method, obs: &Observations, setup: &Setup) -> Result<Pose, EstimateError> {
    estimate_unnamed(method, obs, setup).map_err(|e| e.named(&setup.rig.layout))
}

fn estimate_unnamed(
    method: Method,
    obs: &Observations,
    setup: &Setup,
) -> Result<Pose, EstimateError> {
    let pose = match method {
        Method::TwoCamera => two_camera::estimate(obs, &setup.rig)?,
        Method::Direct => direct::estimate(obs, &setup.rig)?,
        Method::FourPoint => four_point::estimate(obs, &setup.rig)?,
        Method::Linear => linear::estimate(obs, &setup.rig)?,
        Method::Stereo => stereo::estimate(obs, setup)?,
        Method::Joint => joint::estimate(obs, &setup.rig)?,
        #[cfg(feature = "opencv-pnp")]
        Method::PnpIppe => pnp::estimate(obs, &setup.rig, pnp::Solver::Ippe)?,
        #[cfg(feature = "opencv-pnp")]
        Method::PnpSqpnp => pnp::estimate(obs, &setup.rig, pnp::Solver::Sqpnp)?,
        #[cfg(not(feature = "opencv-pnp"))]
        Method::PnpIppe | Method::PnpSqpnp => {
            return Err(EstimateError::Unavailable(
                "built without OpenCV solvePnP".into(),
            ));
        }
    };
    accept(obs, &setup.rig, pose).map(|(pose, _)| pose)
}

/// The check every pose passes before it is returned, whatever produced it: finite, and
/// explaining what the ground camera saw within [`MAX_RMS_PX`] (every method uses the ground
/// camera; the on-board camera's one blob moves far with a small rotation error, so a
/// ground-only method is not judged by it). Returns the pose and its RMS reprojection error
/// over the ground camera's blobs, px.
pub fn accept(obs: &Observations, rig: &Rig, pose: Pose) -> Result<(Pose, f64), EstimateError> {
    if !(pose.rotation.iter().all(|v| v.is_finite()) && pose.position.iter().all(|v| v.is_finite()))
    {
        return Err(EstimateError::Degenerate(
            "the solution is not finite".into(),
        ));
    }
    let ground = Observations {
        ground: obs.ground.clone(),
        ..Observations::default()
    };
    let rms = joint::rms_reprojection(&ground, rig, &pose).ok_or_else(|| {
        EstimateError::Degenerate("the solution puts a blob behind a camera".into())
    })?;
    if rms > MAX_RMS_PX {
        return Err(EstimateError::Degenerate(format!(
            "the solution misses the blobs by {rms:.1} px (RMS); more than {MAX_RMS_PX} px is no pose"
        )));
    }
    Ok((pose, rms))
}

/// The body-frame position of a blob on the body (numbers 1, 3–6) in the rig's layout.
pub fn body_point(rig: &Rig, number: u8) -> Option<Vector3<f64>> {
    rig.layout.body_point(number)
}

/// The rig layout's blob specs of the body, in paper order (1, 3, 4, 5, 6).
pub fn body_blobs(rig: &Rig) -> Vec<BlobSpec> {
    rig.layout.body_blobs().cloned().collect()
}

/// Checks an observation and returns its unit ray (camera frame).
pub fn ray(k: &Intrinsics, o: &Obs, camera: &'static str) -> Result<Vector3<f64>, EstimateError> {
    let bad = |why: &str| EstimateError::bad_input(camera, o.number, why);
    if !(o.u.is_finite() && o.v.is_finite() && o.area.is_finite()) {
        return Err(bad("not a finite number"));
    }
    let margin = 0.25 * f64::from(k.width);
    if o.u < -margin
        || o.v < -margin
        || o.u > f64::from(k.width) + margin
        || o.v > f64::from(k.height) + margin
    {
        return Err(bad("far outside the image"));
    }
    k.ray(o.u, o.v)
        .ok_or_else(|| bad("the lens model cannot undistort it"))
}

/// The observations of `numbers` by one camera, as rays, in that order.
pub fn rays_of(
    k: &Intrinsics,
    seen: &[Obs],
    numbers: &[u8],
    camera: &'static str,
) -> Result<Vec<(Obs, Vector3<f64>)>, EstimateError> {
    numbers
        .iter()
        .map(|&n| {
            let o = seen
                .iter()
                .find(|o| o.number == n)
                .ok_or(EstimateError::missing(camera, n))?;
            Ok((*o, ray(k, o, camera)?))
        })
        .collect()
}

/// The image area of a blob disc (px²) at `c` with normal `n`, both in the camera frame: its
/// solid angle π r² |n·ĉ| / |c|² times f²/cos³γ px² per steradian γ off the optical axis,
/// times the lens's local stretch of area there (the determinant of the distortion's
/// Jacobian at the centre's undistorted image point: a barrel lens shrinks the discs off
/// its axis).
pub fn predicted_area(k: &Intrinsics, radius: f64, c: &Vector3<f64>, n: &Vector3<f64>) -> f64 {
    let d = c.norm();
    let dir = c / d;
    let facing = (-n.dot(&dir)).max(0.0);
    let f2 = k.fx * k.fy;
    let pinhole = std::f64::consts::PI * radius.powi(2) * f2 * facing / (d * d * dir.z.powi(3));
    pinhole * lens_area_scale(k, c.x / c.z, c.y / c.z)
}

/// The distortion's local area scale at the undistorted normalised point (x, y): the
/// determinant of ∂(x_d, y_d)/∂(x, y), by central differences (1 without distortion).
pub fn lens_area_scale(k: &Intrinsics, x: f64, y: f64) -> f64 {
    if k.dist == [0.0; 5] || !(x.is_finite() && y.is_finite()) {
        return 1.0;
    }
    let h = 1e-6;
    let (ax, ay) = k.distort(x + h, y);
    let (bx, by) = k.distort(x - h, y);
    let (cx, cy) = k.distort(x, y + h);
    let (dx, dy) = k.distort(x, y - h);
    let (j11, j21) = ((ax - bx) / (2.0 * h), (ay - by) / (2.0 * h));
    let (j12, j22) = ((cx - dx) / (2.0 * h), (cy - dy) / (2.0 * h));
    (j11 * j22 - j12 * j21).abs()
}

/// The numbers of the body blobs.
pub const BODY_NUMBERS: [u8; 5] = [1, 3, 4, 5, 6];

/// How far off a line three blobs must be for a planar method: the apex's height over the
/// longest side of their triangle (0: on a line; an equilateral triangle has 0.87).
pub const MIN_SPREAD: f64 = 0.1;

/// Checks that the body blobs `seen` (paper numbers, in the rig's layout) hold four of which
/// no three lie near one line: what a homography (the PnP, four-point and linear methods)
/// needs to fix a pose. With fewer, the pose is ambiguous however well it reprojects.
pub fn check_spread(rig: &Rig, seen: &[u8]) -> Result<(), EstimateError> {
    let pts: Vec<(u8, Vector3<f64>)> = seen
        .iter()
        .filter_map(|&n| body_point(rig, n).map(|p| (n, p)))
        .collect();
    let flat = |a: &Vector3<f64>, b: &Vector3<f64>, c: &Vector3<f64>| {
        let long = (b - a)
            .norm_squared()
            .max((c - a).norm_squared())
            .max((c - b).norm_squared());
        if long <= 0.0 {
            0.0
        } else {
            (b - a).cross(&(c - a)).norm() / long
        }
    };
    let n = pts.len();
    // the worst triple of the best four (the one to name when none will do)
    let mut best: Option<(f64, [usize; 3])> = None;
    for i in 0..n {
        for j in i + 1..n {
            for k in j + 1..n {
                for l in k + 1..n {
                    let worst = [[i, j, k], [i, j, l], [i, k, l], [j, k, l]]
                        .into_iter()
                        .map(|t| (flat(&pts[t[0]].1, &pts[t[1]].1, &pts[t[2]].1), t))
                        .min_by(|a, b| a.0.total_cmp(&b.0));
                    if let Some(w) = worst {
                        if w.0 >= MIN_SPREAD {
                            return Ok(());
                        }
                        if best.is_none_or(|b| w.0 > b.0) {
                            best = Some(w);
                        }
                    }
                }
            }
        }
    }
    let line = best.map_or_else(String::new, |(_, t)| {
        let names: Vec<String> = t
            .iter()
            .map(|&i| {
                let num = pts[i].0;
                let name = rig.layout.blob(num).map_or("?", |b| b.name.as_str());
                format!("{num} ({name})")
            })
            .collect();
        format!(" (blobs {})", names.join(", "))
    });
    Err(EstimateError::Degenerate(format!(
        "three of the blobs the ground camera saw lie on one line{line}: from them alone the pose is ambiguous; a planar method needs four blobs, no three on a line"
    )))
}

/// The body blobs the ground camera saw (paper numbers, in order).
pub fn seen_body(obs: &Observations) -> Vec<u8> {
    BODY_NUMBERS
        .iter()
        .copied()
        .filter(|n| obs.ground.iter().any(|o| o.number == *n))
        .collect()
}

/// The first body blob the ground camera did not see (1 when it saw them all), for the
/// error of a method that needs more of them.
pub fn first_unseen(obs: &Observations) -> u8 {
    BODY_NUMBERS
        .iter()
        .copied()
        .find(|n| !obs.ground.iter().any(|o| o.number == *n))
        .unwrap_or(1)
}
/// The numbers of the arm blobs.
pub const ARM_NUMBERS: [u8; 4] = [3, 4, 5, 6];

/// The rotation nearest to `m` (Frobenius), by SVD, with det = +1.
pub fn closest_rotation(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u.expect("asked for U"), svd.v_t.expect("asked for Vᵀ"));
    let d = (u * vt).determinant().signum();
    u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * vt
}

/// The rigid transform that best maps `from` onto `to` (least squares, Kabsch): `to ≈ R·from
/// + t`. Needs three points not on a line.
pub fn rigid_fit(from: &[Vector3<f64>], to: &[Vector3<f64>]) -> Result<Rigid, EstimateError> {
    if from.len() != to.len() || from.len() < 3 {
        return Err(EstimateError::Degenerate(
            "a rigid fit needs three points or more".into(),
        ));
    }
    let n = from.len() as f64;
    let cf: Vector3<f64> = from.iter().sum::<Vector3<f64>>() / n;
    let ct: Vector3<f64> = to.iter().sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for (a, b) in from.iter().zip(to) {
        h += (b - ct) * (a - cf).transpose();
    }
    let svd = h.svd(false, false);
    if svd.singular_values[1] < 1e-12 * svd.singular_values[0].max(1e-300) {
        return Err(EstimateError::Degenerate(
            "the points of the rigid fit are collinear".into(),
        ));
    }
    let r = closest_rotation(&h);
    Ok(Rigid {
        rotation: r,
        translation: ct - r * cf,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualcam_model::camera::body_pose;

    #[test]
    fn a_planar_method_refuses_a_body_blob_off_the_plane_and_names_it() {
        let mut rig = Rig::default();
        for m in [Method::Linear, Method::PnpIppe, Method::TwoCamera] {
            assert_eq!(m.check_rig(&rig), Ok(()), "{}", m.name());
        }
        let z1 = rig.layout.body_point(1).unwrap().z;
        let b = rig.layout.blobs.iter_mut().find(|b| b.number == 4).unwrap();
        b.centre.z = z1 + 0.02;
        let name = b.name.clone();
        let e = Method::Linear.check_rig(&rig).unwrap_err();
        assert_eq!(
            (e.method, e.blob, e.name.as_str()),
            ("linear", 4, name.as_str())
        );
        assert!((e.z - e.z1 - 0.02).abs() < 1e-12);
        assert!(e.to_string().contains("blob 4"), "{e}");
        // the two-camera method does not need the plane
        assert_eq!(Method::TwoCamera.check_rig(&rig), Ok(()));
    }

    #[test]
    fn rigid_fit_recovers_a_transform_and_refuses_a_line() {
        let t = body_pose([0.3, -0.2, 1.4], [0.5, 0.1, -0.2]);
        let from: Vec<Vector3<f64>> = body_blobs(&Rig::default())
            .iter()
            .map(|b| b.centre)
            .collect();
        let to: Vec<Vector3<f64>> = from.iter().map(|p| t.apply(p)).collect();
        let fit = rigid_fit(&from, &to).unwrap();
        assert!(
            (fit.rotation - t.rotation).norm() < 1e-12
                && (fit.translation - t.translation).norm() < 1e-12
        );
        let line: Vec<Vector3<f64>> = (0..4)
            .map(|i| Vector3::new(f64::from(i), 0.0, 0.0))
            .collect();
        assert!(rigid_fit(&line, &line).is_err());
    }
}
