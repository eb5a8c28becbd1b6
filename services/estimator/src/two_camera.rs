//! The two-camera method of §4.1, derived again.
//!
//! **Premise** (the layout of Fig. 11, `dualcam_model::camera`): blob 1 is at the on-board
//! camera's optical centre O₂ and blob 2 at the ground camera's optical centre O₁.
//!
//! **Derivation.** Let w₁ be the unit ray from O₁ to blob 1 (in W) and w₂ the unit ray from O₂
//! to blob 2 (in the on-board camera frame C₂). The two cameras see each other along one line,
//! so the rotation C₂ → W maps w₂ onto −w₁:
//!
//! R_WC₂ · w₂ = −w₁. (i)
//!
//! (i) fixes two of the three rotational degrees of freedom; what remains is a turn α about
//! w₁: R_WC₂(α) = Rot(w₁, α) · R₀, with R₀ any rotation taking w₂ to −w₁ (we take the
//! smallest). The body rotation is R(α) = R_WC₂(α) · R_BC₂ᵀ. This is eq. (37) with the frames
//! made explicit: the paper's Rot(w₁ × w₂, θ) with θ = acos(w₁ · w₂) (eq. 38) is R₀ only when
//! w₂ is already expressed in W, which it cannot be before R is known; the correct pairing is
//! w₂ against −w₁, through the camera's mounting R_BC₂.
//!
//! For an arm blob i with body offset Lᵢ − L₁ from blob 1 (eq. 34):
//!
//! λᵢ wᵢ = λ₁ w₁ + R(α)(Lᵢ − L₁). (ii)
//!
//! So R(α)(Lᵢ − L₁) lies in the plane of w₁ and wᵢ: with nᵢ = w₁ × wᵢ / |w₁ × wᵢ|,
//! nᵢ · R(α)(Lᵢ − L₁) = 0 — eqs. (35)–(36), whose double cross product reduces to this
//! scalar. Writing vᵢ = R₀ R_BC₂ᵀ (Lᵢ − L₁) and expanding Rot(w₁, α) by Rodrigues (eq. 41),
//! the w₁(w₁·v)(1 − cos α) term vanishes because nᵢ ⟂ w₁, leaving
//!
//! Aᵢ cos α + Bᵢ sin α = 0, with Aᵢ = nᵢ · vᵢ, Bᵢ = nᵢ · (w₁ × vᵢ). (iii)
//!
//! This is eqs. (42)–(43) with C = 0; the printed C ≠ 0 and its arcsin come from mixing the
//! frames above. One blob gives α up to the ± of eq. (43) (α and α + π); with several, (cos α,
//! sin α) is the eigenvector of Σ [Aᵢ Bᵢ]ᵀ[Aᵢ Bᵢ] of least eigenvalue (least squares), again
//! up to sign. As the paper says after eq. (43), the sign is picked by checking the blobs: the
//! choice for which every depth λ of (ii) is positive and the residual of (ii) least.
//!
//! **Depths and position** (eqs. 44–45). With R known, (ii) for all arm blobs is linear in
//! λ₁ and the λᵢ; we solve it jointly in least squares (instead of λ₁ from eq. 35 alone and
//! the normalisation the paper mentions). The centre of gravity is the average over blob 1
//! and the arm blobs of λⱼ wⱼ − R Lⱼ (eq. 45 averages λᵢwᵢ over 3–6, i.e. the point R·mean(Lᵢ)
//! away from the centre of gravity; subtracting R Lⱼ gives the centre itself).

use dualcam_model::camera::Rig;
use nalgebra::{DMatrix, DVector, Matrix2, Matrix3, Rotation3, Unit, Vector3};

use crate::{ARM_NUMBERS, EstimateError, Observations, Pose, body_point, ray, rays_of};

/// The smallest rotation taking unit `a` onto unit `b`.
pub fn rotation_between(a: &Vector3<f64>, b: &Vector3<f64>) -> Matrix3<f64> {
    let axis = a.cross(b);
    let s = axis.norm();
    let c = a.dot(b);
    if s < 1e-12 {
        if c > 0.0 {
            return Matrix3::identity();
        }
        // opposite: a half turn about any axis perpendicular to a
        let p = if a.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let axis = Unit::new_normalize(a.cross(&p));
        return *Rotation3::from_axis_angle(&axis, std::f64::consts::PI).matrix();
    }
    *Rotation3::from_axis_angle(&Unit::new_normalize(axis), s.atan2(c)).matrix()
}

/// The two-camera estimate.
pub fn estimate(obs: &Observations, rig: &Rig) -> Result<Pose, EstimateError> {
    let g = rig.ground_in_world;
    let (_, w1c) = rays_of(&rig.ground, &obs.ground, &[1], "ground")?[0];
    let w1 = g.apply_dir(&w1c);
    let b2 = obs
        .onboard
        .iter()
        .find(|o| o.number == 2)
        .ok_or(EstimateError::missing("onboard", 2))?;
    let w2 = ray(&rig.onboard, b2, "onboard")?;
    let arms: Vec<(u8, Vector3<f64>)> = ARM_NUMBERS
        .iter()
        .filter_map(|&n| {
            let o = obs.ground.iter().find(|o| o.number == n)?;
            Some(ray(&rig.ground, o, "ground").map(|r| (n, g.apply_dir(&r))))
        })
        .collect::<Result<_, _>>()?;
    if arms.is_empty() {
        return Err(EstimateError::missing("ground", 3));
    }
    let l1 = body_point(rig, 1).expect("blob 1 is on the body");
    let r_bc = rig.onboard_in_body.rotation;
    let r0 = rotation_between(&w2, &(-w1));
    let base = r0 * r_bc.transpose();
    // (iii) for every usable arm blob
    let mut m = Matrix2::zeros();
    let mut used = 0;
    for (n, wi) in &arms {
        let cross = w1.cross(wi);
        if cross.norm() < 1e-9 {
            continue; // the blob lies on the line of sight of blob 1
        }
        let ni = cross.normalize();
        let vi = base * (body_point(rig, *n).expect("an arm blob") - l1);
        let ab = nalgebra::Vector2::new(ni.dot(&vi), ni.dot(&w1.cross(&vi)));
        m += ab * ab.transpose();
        used += 1;
    }
    if used == 0 {
        return Err(EstimateError::Degenerate(
            "every arm blob is on the line of sight of blob 1".into(),
        ));
    }
    let eig = m.symmetric_eigen();
    let k = if eig.eigenvalues[0] <= eig.eigenvalues[1] {
        0
    } else {
        1
    };
    let e = eig.eigenvectors.column(k).into_owned();
    if e.norm() < 1e-12 || !e.iter().all(|v| v.is_finite()) {
        return Err(EstimateError::Degenerate(
            "the turn about the line of sight is undetermined".into(),
        ));
    }
    let mut best: Option<(f64, Pose)> = None;
    for sign in [1.0, -1.0] {
        let alpha = (sign * e[1]).atan2(sign * e[0]);
        let rot_w1 = *Rotation3::from_axis_angle(&Unit::new_normalize(w1), alpha).matrix();
        let r = rot_w1 * base;
        // (ii) for all arm blobs, unknowns [λ₁, λ_i…]
        let k = arms.len();
        let mut a = DMatrix::zeros(3 * k, 1 + k);
        let mut b = DVector::zeros(3 * k);
        for (row, (n, wi)) in arms.iter().enumerate() {
            let rhs = r * (body_point(rig, *n).expect("an arm blob") - l1);
            for c in 0..3 {
                a[(3 * row + c, 0)] = -w1[c];
                a[(3 * row + c, 1 + row)] = wi[c];
                b[3 * row + c] = rhs[c];
            }
        }
        let Ok(x) = a.clone().svd(true, true).solve(&b, 1e-12) else {
            continue;
        };
        if x.iter().any(|l| l.is_nan() || *l <= 0.0) {
            continue;
        }
        let residual = (a * &x - &b).norm();
        // centre of gravity: average over blob 1 and the arm blobs of λ w − R L
        let mut p = x[0] * w1 + g.translation - r * l1;
        for (row, (n, wi)) in arms.iter().enumerate() {
            p += x[1 + row] * wi + g.translation - r * body_point(rig, *n).expect("an arm blob");
        }
        p /= (1 + k) as f64;
        let pose = Pose {
            rotation: r,
            position: p,
        };
        if best.as_ref().is_none_or(|(res, _)| residual < *res) {
            best = Some((residual, pose));
        }
    }
    best.map(|(_, p)| p).ok_or_else(|| {
        EstimateError::Degenerate(
            "no turn about the line of sight puts every blob in front of the ground camera".into(),
        )
    })
}
