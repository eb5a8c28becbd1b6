//! The direct method (§4.2): the distance of each blob seen by the ground camera from its
//! area, the blob back-projected to that distance along its ray, and the body fitted to the
//! points (least squares, [`crate::rigid_fit`]).
//!
//! A disc of radius r at distance D along a ray γ off the optical axis, its normal n at the
//! unit direction ĉ, covers Ω = π r² |n·ĉ| / D² steradians, and a steradian there covers
//! f²/cos³γ px² (f = √(fx fy)): A = π r² f² |n·ĉ| / (D² cos³γ). The normal is unknown until
//! the body's rotation is, so the first pass takes the disc as facing the camera
//! (|n·ĉ| = cos γ) and further passes use the rotation just fitted, until it settles. The
//! measured area is first divided by the lens distortion's local area scale at the blob
//! ([`crate::lens_area_scale`]), which turns it into the area a pinhole camera would see. Area noise goes
//! straight into the distances: the method is as poor as the paper says.

use dualcam_model::camera::Rig;
use nalgebra::Vector3;

use crate::{BODY_NUMBERS, EstimateError, Observations, Pose, body_point, ray, rigid_fit};

/// The direct estimate.
pub fn estimate(obs: &Observations, rig: &Rig) -> Result<Pose, EstimateError> {
    let k = &rig.ground;
    let f = (k.fx * k.fy).sqrt();
    let mut seen = Vec::new();
    for &n in &BODY_NUMBERS {
        let Some(o) = obs.ground.iter().find(|o| o.number == n) else {
            continue;
        };
        let r = ray(k, o, "ground")?;
        if o.area.is_nan() || o.area <= 0.0 {
            return Err(EstimateError::bad_input(
                "ground",
                n,
                format!("area {} is not positive", o.area),
            ));
        }
        // the lens's local stretch of area at the blob undone: what a pinhole would have drawn
        let area = o.area / crate::lens_area_scale(k, r.x / r.z, r.y / r.z);
        seen.push((n, r, area));
    }
    if seen.len() < 3 {
        return Err(EstimateError::missing("ground", crate::first_unseen(obs)));
    }
    let g = rig.ground_in_world;
    let body: Vec<Vector3<f64>> = seen
        .iter()
        .map(|(n, _, _)| body_point(rig, *n).expect("a body blob"))
        .collect();
    let mut normal_cam: Option<Vector3<f64>> = None;
    let mut fit = None;
    for _ in 0..40 {
        let world: Vec<Vector3<f64>> = seen
            .iter()
            .map(|(_, r, area)| {
                let cos_g = r.z;
                let facing = normal_cam.map_or(cos_g, |n| n.dot(r).abs().max(1e-3));
                let d = (std::f64::consts::PI * (rig.layout.radius * f).powi(2) * facing
                    / (area * cos_g.powi(3)))
                .sqrt();
                g.apply(&(r * d))
            })
            .collect();
        let fitted = rigid_fit(&body, &world)?;
        // the blobs' normal (−z_B) in the ground camera's frame
        let n = g.rotation.transpose() * fitted.rotation * Vector3::new(0.0, 0.0, -1.0);
        let settled = normal_cam.is_some_and(|old| (old - n).norm() < 1e-13);
        normal_cam = Some(n);
        fit = Some(fitted);
        if settled {
            break;
        }
    }
    let fit = fit.expect("four passes ran");
    Ok(Pose {
        rotation: fit.rotation,
        position: fit.translation,
    })
}
