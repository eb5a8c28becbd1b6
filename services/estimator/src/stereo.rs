//! The stereo method: two ground cameras, the second a baseline d along x_W from the first,
//! with the same intrinsics, parallel to it or both aimed at one point ([`Setup`]). Each body blob both see is triangulated (the midpoint
//! of the shortest segment between the two rays) and the body fitted to the points.

use nalgebra::Vector3;

use crate::{BODY_NUMBERS, EstimateError, Observations, Pose, Setup, body_point, ray, rigid_fit};

/// The midpoint of the shortest segment between rays o₁ + s·d₁ and o₂ + t·d₂; `None` for
/// parallel rays or a point behind either camera.
pub fn triangulate(
    o1: &Vector3<f64>,
    d1: &Vector3<f64>,
    o2: &Vector3<f64>,
    d2: &Vector3<f64>,
) -> Option<Vector3<f64>> {
    let w = o1 - o2;
    let (a, b, c) = (d1.dot(d1), d1.dot(d2), d2.dot(d2));
    let (d, e) = (d1.dot(&w), d2.dot(&w));
    let den = a * c - b * b;
    if den.abs() < 1e-12 {
        return None;
    }
    let s = (b * e - c * d) / den;
    let t = (a * e - b * d) / den;
    (s > 0.0 && t > 0.0).then(|| (o1 + s * d1 + o2 + t * d2) / 2.0)
}

/// The stereo estimate.
pub fn estimate(obs: &Observations, setup: &Setup) -> Result<Pose, EstimateError> {
    let rig = &setup.rig;
    let g = rig.ground_in_world;
    let o1 = g.translation;
    let s2 = setup.stereo_camera();
    let o2 = s2.translation;
    let (mut body, mut world) = (Vec::new(), Vec::new());
    for &n in &BODY_NUMBERS {
        let (Some(a), Some(b)) = (
            obs.ground.iter().find(|o| o.number == n),
            obs.stereo.iter().find(|o| o.number == n),
        ) else {
            continue;
        };
        let d1 = g.apply_dir(&ray(&rig.ground, a, "ground")?);
        let d2 = s2.apply_dir(&ray(&rig.ground, b, "stereo")?);
        if let Some(p) = triangulate(&o1, &d1, &o2, &d2) {
            body.push(body_point(&setup.rig, n).expect("a body blob"));
            world.push(p);
        }
    }
    if body.len() < 3 {
        return Err(EstimateError::Degenerate(format!(
            "only {} blobs triangulated by the stereo pair; three are needed",
            body.len()
        )));
    }
    let fit = rigid_fit(&body, &world)?;
    Ok(Pose {
        rotation: fit.rotation,
        position: fit.translation,
    })
}
