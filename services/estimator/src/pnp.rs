//! OpenCV's `solvePnP` on the ground camera's body blobs, as an independent reference:
//! IPPE (planar targets, which the coplanar blobs are) and SQPnP. Object points are the
//! blobs' body coordinates, image points the centroids, with the ground camera's matrix A₁
//! and distortion; the result maps B into the camera, composed into W.

use dualcam_model::camera::Rig;
use nalgebra::{Matrix3, Vector3};
use opencv::calib3d;
use opencv::core::{Mat, Point2d, Point3d, Vector};
use opencv::prelude::*;

use crate::{BODY_NUMBERS, EstimateError, Observations, Pose, body_point};

/// IPPE's second solution makes the pose ambiguous when it is more than this far from the
/// first, degrees, …
pub const AMBIGUOUS_APART_DEG: f64 = 5.0;
/// … and fits the image within this many times the first's RMS error (at the paper's 5 px
/// noise, a mirror pose that came out first was seen fitting up to 2.0× better than the true
/// one), …
pub const AMBIGUOUS_RATIO: f64 = 2.5;
/// … or within this many pixels more.
pub const AMBIGUOUS_PX: f64 = 0.5;

/// Which solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Solver {
    Ippe,
    Sqpnp,
}

fn cv(e: opencv::Error) -> EstimateError {
    EstimateError::Degenerate(format!("OpenCV solvePnP: {e}"))
}

/// The solvePnP estimate.
pub fn estimate(obs: &Observations, rig: &Rig, solver: Solver) -> Result<Pose, EstimateError> {
    let mut object = Vector::<Point3d>::new();
    let mut image = Vector::<Point2d>::new();
    for &n in &BODY_NUMBERS {
        if let Some(o) = obs.ground.iter().find(|o| o.number == n) {
            crate::ray(&rig.ground, o, "ground")?;
            // IPPE wants the plane at z = 0: the blobs' plane shifted up, undone below
            let l = body_point(rig, n).expect("a body blob");
            object.push(Point3d::new(l.x, l.y, 0.0));
            image.push(Point2d::new(o.u, o.v));
        }
    }
    if object.len() < 4 {
        return Err(EstimateError::missing("ground", crate::first_unseen(obs)));
    }
    crate::check_spread(rig, &crate::seen_body(obs))?;
    let k = &rig.ground;
    let a =
        Mat::from_slice_2d(&[[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]]).map_err(cv)?;
    let dist = Mat::from_slice(&k.dist).map_err(cv)?;
    let method = match solver {
        Solver::Ippe => calib3d::SolvePnPMethod::SOLVEPNP_IPPE,
        Solver::Sqpnp => calib3d::SolvePnPMethod::SOLVEPNP_SQPNP,
    };
    let (mut rvecs, mut tvecs) = (Vector::<Mat>::new(), Vector::<Mat>::new());
    let mut errors = Mat::default();
    let n = calib3d::solve_pnp_generic(
        &object,
        &image,
        &a,
        &dist,
        &mut rvecs,
        &mut tvecs,
        false,
        method,
        &Mat::default(),
        &Mat::default(),
        &mut errors,
    )
    .map_err(cv)?;
    if n < 1 {
        return Err(EstimateError::Degenerate(
            "OpenCV solvePnP found no solution".into(),
        ));
    }
    let at = |m: &Mat, r: i32, c: i32| m.at_2d::<f64>(r, c).copied().map_err(cv);
    let rotation = |rvec: &Mat| -> Result<Matrix3<f64>, EstimateError> {
        let mut rm = Mat::default();
        calib3d::rodrigues_def(rvec, &mut rm).map_err(cv)?;
        let mut r = Matrix3::zeros();
        for i in 0..3 {
            for j in 0..3 {
                r[(i, j)] = at(&rm, i as i32, j as i32)?;
            }
        }
        Ok(r)
    };
    let r = rotation(&rvecs.get(0).map_err(cv)?)?;
    if n >= 2 {
        // IPPE's two solutions of a plane: the blobs seen nearly face-on from afar fit a
        // pose and its mirror tilt almost equally; then the data do not say which it is
        let err = |i: i32| errors.at::<f64>(i).copied().map_err(cv);
        let (best, other) = (err(0)?, err(1)?);
        let r2 = rotation(&rvecs.get(1).map_err(cv)?)?;
        let apart = nalgebra::Rotation3::from_matrix_unchecked(r.transpose() * r2)
            .angle()
            .to_degrees();
        if apart > AMBIGUOUS_APART_DEG && other < (AMBIGUOUS_RATIO * best).max(best + AMBIGUOUS_PX)
        {
            return Err(EstimateError::Degenerate(format!(
                "ambiguous planar pose: two poses {apart:.0}° apart fit the {} ground blobs within {best:.2} and {other:.2} px RMS (the blobs' plane seen nearly face-on); a method with the on-board camera (two-camera, joint) tells them apart",
                object.len()
            )));
        }
    }
    let tvec = tvecs.get(0).map_err(cv)?;
    let plane_z = body_point(rig, 1).expect("blob 1").z;
    let t =
        Vector3::new(at(&tvec, 0, 0)?, at(&tvec, 1, 0)?, at(&tvec, 2, 0)?) - plane_z * r.column(2);
    let g = rig.ground_in_world;
    Ok(Pose {
        rotation: g.rotation * r,
        position: g.apply(&t),
    })
}
