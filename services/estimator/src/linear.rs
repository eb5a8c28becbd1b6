//! The linear method of Sharp, Shakernia & Sastry (2001): the body blobs lie in one plane
//! (z_B = c, the rig's blob plane), so their images are a homography of their plane coordinates:
//! x̃ ∝ H (x, y, 1)ᵀ with H ∝ [r₁ r₂ t′], t′ = t + c·r₃ (c the plane's z_B). H comes from the
//! direct linear transform (SVD, four points or more); its scale makes |r₁| and |r₂| one on
//! average, its sign puts the blobs in front of the camera; r₃ = r₁ × r₂ and the nearest
//! rotation to [r₁ r₂ r₃] (SVD) re-orthogonalises it.

use dualcam_model::camera::Rig;
use nalgebra::{DMatrix, Matrix3, Vector3};

use crate::{BODY_NUMBERS, EstimateError, Observations, Pose, body_point, closest_rotation, ray};

/// The linear (homography) estimate, from the ground camera alone.
pub fn estimate(obs: &Observations, rig: &Rig) -> Result<Pose, EstimateError> {
    let mut pts = Vec::new();
    for &n in &BODY_NUMBERS {
        if let Some(o) = obs.ground.iter().find(|o| o.number == n) {
            let r = ray(&rig.ground, o, "ground")?;
            pts.push((body_point(rig, n).expect("a body blob"), r / r.z));
        }
    }
    if pts.len() < 4 {
        return Err(EstimateError::missing("ground", crate::first_unseen(obs)));
    }
    crate::check_spread(rig, &crate::seen_body(obs))?;
    let mut a = DMatrix::zeros(2 * pts.len(), 9);
    for (i, (l, x)) in pts.iter().enumerate() {
        let (px, py) = (l.x, l.y);
        let (u, v) = (x.x, x.y);
        let row0 = [px, py, 1.0, 0.0, 0.0, 0.0, -u * px, -u * py, -u];
        let row1 = [0.0, 0.0, 0.0, px, py, 1.0, -v * px, -v * py, -v];
        for c in 0..9 {
            a[(2 * i, c)] = row0[c];
            a[(2 * i + 1, c)] = row1[c];
        }
    }
    // the null vector of A: the right singular vector of the least singular value
    let ata = a.transpose() * &a;
    let eig = ata.symmetric_eigen();
    let (imin, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.total_cmp(y.1))
        .expect("nine eigenvalues");
    let h = eig.eigenvectors.column(imin);
    // a second (near-)null vector means the blobs do not fix the homography (three of four
    // on a line)
    let mut sorted: Vec<f64> = eig.eigenvalues.iter().copied().collect();
    sorted.sort_by(f64::total_cmp);
    if sorted[1] < 1e-9 * sorted[8] {
        return Err(EstimateError::Degenerate(
            "the blobs seen do not fix a homography (three on a line?)".into(),
        ));
    }
    let mut hm = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let (n1, n2) = (hm.column(0).norm(), hm.column(1).norm());
    if n1 < 1e-12 || n2 < 1e-12 {
        return Err(EstimateError::Degenerate(
            "the homography is singular".into(),
        ));
    }
    hm *= 2.0 / (n1 + n2);
    if hm[(2, 2)] < 0.0 {
        hm = -hm;
    }
    let (r1, r2) = (hm.column(0).into_owned(), hm.column(1).into_owned());
    let r = closest_rotation(&Matrix3::from_columns(&[r1, r2, r1.cross(&r2)]));
    let t_prime: Vector3<f64> = hm.column(2).into_owned();
    // the plane of the body blobs, z_B = c
    let c = body_point(rig, 1).expect("blob 1").z;
    let t = t_prime - c * r.column(2);
    let g = rig.ground_in_world;
    Ok(Pose {
        rotation: g.rotation * r,
        position: g.apply(&t),
    })
}
