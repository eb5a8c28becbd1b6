//! Ours: joint non-linear least squares over both cameras.
//!
//! The unknowns are the six degrees of freedom of the body (a rotation vector δ applied on
//! the left, R ← exp(δ)·R, and the position). The residuals, each divided by its noise
//! ([`Weights`]), are the reprojection errors, in pixels through the full lens model, of every
//! body blob the ground camera sees and of the ground blob the on-board camera sees, and the
//! blob areas against their solid-angle model ([`crate::predicted_area`]): the area is the
//! one measurement of depth that does not shrink with the blob separation. With the noise
//! weights right this is the maximum-likelihood pose, which the two-camera method (closed
//! form, the on-board camera's one blob used only for the direction w₂, areas unused) is not. Levenberg–Marquardt from the
//! two-camera solution, or from the linear method's when the on-board blob is missing (the
//! ground-only fallback), with a numerical Jacobian: six parameters, at most twelve
//! residuals.

use dualcam_model::camera::{CameraId, Rig};
use nalgebra::{DMatrix, DVector, Rotation3, Vector3};

use crate::{EstimateError, Observations, Pose, linear, two_camera};

/// The noise the residuals are divided by.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Weights {
    /// Centroid noise, px (standard deviation per coordinate).
    pub pixel: f64,
    /// Area noise, px² (absolute part); `None` leaves the areas out.
    pub area: Option<f64>,
    /// Area noise relative to the area (a tracker's edge pixels), added in quadrature.
    pub area_relative: f64,
}

impl Weights {
    /// The paper's noise of Table 1: centroids uniform over a 5 px disc (2.5 px per
    /// coordinate), areas uniform in ±2 px² (1.15 px²).
    pub const PAPER: Weights = Weights {
        pixel: 2.5,
        area: Some(2.0 / 1.732_050_8),
        area_relative: 0.0,
    };
    /// A CMVision tracker on the simulated cameras: centroids to a third of a pixel, areas
    /// to 5% (edge pixels).
    pub const TRACKER: Weights = Weights {
        pixel: 0.3,
        area: Some(2.0),
        area_relative: 0.05,
    };
    /// Reprojection only.
    pub const REPROJECTION: Weights = Weights {
        pixel: 1.0,
        area: None,
        area_relative: 0.0,
    };
}

fn residuals(rig: &Rig, obs: &Observations, pose: &Pose) -> Option<DVector<f64>> {
    weighted_residuals(rig, obs, pose, &Weights::REPROJECTION)
}

fn weighted_residuals(
    rig: &Rig,
    obs: &Observations,
    pose: &Pose,
    w: &Weights,
) -> Option<DVector<f64>> {
    let body = pose.rigid();
    let mut r = Vec::with_capacity(12);
    for camera in [CameraId::Ground, CameraId::Onboard] {
        let seen = match camera {
            CameraId::Ground => &obs.ground,
            CameraId::Onboard => &obs.onboard,
        };
        let cam = rig.camera_in_world(camera, &body).inverse();
        let k = rig.intrinsics(camera);
        for b in rig
            .layout
            .blobs
            .iter()
            .filter(|b| b.on_body == (camera == CameraId::Ground))
        {
            let Some(o) = seen.iter().find(|o| o.number == b.number) else {
                continue;
            };
            let (c, n) = if b.on_body {
                (body.apply(&b.centre), body.apply_dir(&b.normal))
            } else {
                (b.centre, b.normal)
            };
            let pc = cam.apply(&c);
            let uv = k.project(&pc)?;
            r.push((uv.x - o.u) / w.pixel);
            r.push((uv.y - o.v) / w.pixel);
            if let Some(sa) = w.area {
                let sigma = (sa * sa + (w.area_relative * o.area).powi(2)).sqrt();
                r.push(
                    (crate::predicted_area(k, rig.layout.radius, &pc, &cam.apply_dir(&n)) - o.area)
                        / sigma,
                );
            }
        }
    }
    Some(DVector::from_vec(r))
}

/// The RMS reprojection error of `pose` over every blob observed, px; `None` when a blob
/// would be behind its camera.
pub fn rms_reprojection(obs: &Observations, rig: &Rig, pose: &Pose) -> Option<f64> {
    let r = residuals(rig, obs, pose)?;
    if r.is_empty() {
        return Some(0.0);
    }
    Some((r.norm_squared() / (r.len() / 2) as f64).sqrt())
}

fn perturb(p: &Pose, d: &[f64]) -> Pose {
    let rot = Rotation3::new(Vector3::new(d[0], d[1], d[2]));
    Pose {
        rotation: rot.matrix() * p.rotation,
        position: p.position + Vector3::new(d[3], d[4], d[5]),
    }
}

/// Refines `start` by Levenberg–Marquardt on the weighted residuals of `obs`.
pub fn refine(
    obs: &Observations,
    rig: &Rig,
    start: Pose,
    w: &Weights,
) -> Result<Pose, EstimateError> {
    let residuals =
        |rig: &Rig, obs: &Observations, pose: &Pose| weighted_residuals(rig, obs, pose, w);
    let mut pose = start;
    let mut r = residuals(rig, obs, &pose).ok_or_else(|| {
        EstimateError::Degenerate("the start pose puts a blob behind a camera".into())
    })?;
    if r.len() < 6 {
        return Err(EstimateError::Degenerate(format!(
            "{} residuals for six unknowns",
            r.len()
        )));
    }
    let mut cost = r.norm_squared();
    let mut mu = 1e-3;
    for _ in 0..30 {
        let mut j = DMatrix::zeros(r.len(), 6);
        for c in 0..6 {
            let mut d = [0.0; 6];
            d[c] = 1e-7;
            let Some(rp) = residuals(rig, obs, &perturb(&pose, &d)) else {
                return Err(EstimateError::Degenerate(
                    "a blob crosses behind a camera".into(),
                ));
            };
            j.set_column(c, &((rp - &r) / 1e-7));
        }
        let jtj = j.transpose() * &j;
        let g = j.transpose() * &r;
        let mut improved = false;
        for _ in 0..8 {
            let mut a = jtj.clone();
            for d in 0..6 {
                a[(d, d)] += mu * (jtj[(d, d)] + 1e-9);
            }
            let Some(step) = a.lu().solve(&(-&g)) else {
                mu *= 10.0;
                continue;
            };
            let cand = perturb(&pose, step.as_slice());
            if let Some(rc) = residuals(rig, obs, &cand) {
                let c = rc.norm_squared();
                if c < cost {
                    let done = (cost - c) < 1e-12 * cost.max(1e-12) || step.norm() < 1e-12;
                    pose = cand;
                    r = rc;
                    cost = c;
                    mu = (mu / 3.0).max(1e-9);
                    improved = true;
                    if done {
                        return Ok(pose);
                    }
                    break;
                }
            }
            mu *= 10.0;
        }
        if !improved {
            break;
        }
    }
    Ok(pose)
}

/// The joint estimate with the paper's noise weights.
pub fn estimate(obs: &Observations, rig: &Rig) -> Result<Pose, EstimateError> {
    estimate_with(obs, rig, &Weights::PAPER)
}

/// The joint estimate: two-camera start (or linear, ground only), then refinement.
pub fn estimate_with(obs: &Observations, rig: &Rig, w: &Weights) -> Result<Pose, EstimateError> {
    let start = two_camera::estimate(obs, rig).or_else(|_| linear::estimate(obs, rig))?;
    refine(obs, rig, start, w)
}

/// The ground camera alone (the fallback when the on-board stream is stale): the linear
/// method, refined on the ground camera's residuals.
pub fn ground_only(obs: &Observations, rig: &Rig, w: &Weights) -> Result<Pose, EstimateError> {
    let ground = Observations {
        ground: obs.ground.clone(),
        ..Observations::default()
    };
    let start = linear::estimate(&ground, rig)?;
    refine(&ground, rig, start, w)
}
