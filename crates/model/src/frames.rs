//! Rotations and Euler angles in the paper's convention: R = Rot(z, yaw)·Rot(y, pitch)·
//! Rot(x, roll) (eq. 1), R maps body vectors to the world frame. In code the angles are named
//! yaw, pitch, roll (the paper's φ, θ, ψ).

use nalgebra::{Matrix3, Vector3};

/// R of eq. (1) for yaw φ, pitch θ, roll ψ.
pub fn rotation(yaw: f64, pitch: f64, roll: f64) -> Matrix3<f64> {
    let (sf, cf) = yaw.sin_cos();
    let (st, ct) = pitch.sin_cos();
    let (sp, cp) = roll.sin_cos();
    Matrix3::new(
        cf * ct,
        cf * st * sp - sf * cp,
        cf * st * cp + sf * sp,
        sf * ct,
        sf * st * sp + cf * cp,
        sf * st * cp - cf * sp,
        -st,
        ct * sp,
        ct * cp,
    )
}

/// (yaw, pitch, roll) of a rotation, the inverse of [`rotation`] for |pitch| < 90°.
pub fn yaw_pitch_roll(r: &Matrix3<f64>) -> (f64, f64, f64) {
    let pitch = (-r[(2, 0)]).clamp(-1.0, 1.0).asin();
    let yaw = r[(1, 0)].atan2(r[(0, 0)]);
    let roll = r[(2, 1)].atan2(r[(2, 2)]);
    (yaw, pitch, roll)
}

/// The map J of eq. (2): (roll, pitch, yaw) rates from body rates (p, q, r).
/// Singular at pitch = ±90°, which the tilt limits keep far away.
pub fn euler_rates(roll: f64, pitch: f64, body_rates: &Vector3<f64>) -> Vector3<f64> {
    let (sp, cp) = roll.sin_cos();
    let (st, ct) = pitch.sin_cos();
    let tt = st / ct;
    let (p, q, r) = (body_rates.x, body_rates.y, body_rates.z);
    Vector3::new(
        p + sp * tt * q + cp * tt * r,
        cp * q - sp * r,
        (sp * q + cp * r) / ct,
    )
}

/// The inverse of J: body rates from (roll, pitch, yaw) rates.
pub fn body_rates(roll: f64, pitch: f64, euler_rates: &Vector3<f64>) -> Vector3<f64> {
    let (sp, cp) = roll.sin_cos();
    let (st, ct) = pitch.sin_cos();
    let (dr, dp, dy) = (euler_rates.x, euler_rates.y, euler_rates.z);
    Vector3::new(
        dr - st * dy,
        cp * dp + sp * ct * dy,
        -sp * dp + cp * ct * dy,
    )
}

/// The angle of the rotation R_a⁻¹·R_b, in radians (the paper's eq. 46 angular error).
pub fn rotation_angle_between(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let d = a.transpose() * b;
    ((d.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
}

/// Wraps an angle to (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = a - t * ((a + std::f64::consts::PI) / t).floor();
    if w <= -std::f64::consts::PI { w + t } else { w }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn euler_round_trip(yaw in -3.1f64..3.1, pitch in -1.5f64..1.5, roll in -3.1f64..3.1) {
            let r = rotation(yaw, pitch, roll);
            prop_assert!((r.determinant() - 1.0).abs() < 1e-12);
            prop_assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-12);
            let (y, p, q) = yaw_pitch_roll(&r);
            prop_assert!((y - yaw).abs() < 1e-9 && (p - pitch).abs() < 1e-9 && (q - roll).abs() < 1e-9);
        }

        #[test]
        fn j_and_its_inverse_agree(roll in -1.0f64..1.0, pitch in -1.0f64..1.0,
                                   p in -3.0f64..3.0, q in -3.0f64..3.0, r in -3.0f64..3.0) {
            let w = Vector3::new(p, q, r);
            let back = body_rates(roll, pitch, &euler_rates(roll, pitch, &w));
            prop_assert!((back - w).norm() < 1e-9);
        }
    }

    #[test]
    fn body_z_tilts_towards_plus_x_with_positive_pitch() {
        let z = rotation(0.0, 0.2, 0.0) * Vector3::z();
        assert!(z.x > 0.0);
        let z = rotation(0.0, 0.0, 0.2) * Vector3::z();
        assert!(
            z.y < 0.0,
            "positive roll tilts thrust towards -y, as eq. (17) says"
        );
    }

    #[test]
    fn wrap() {
        assert!((wrap_angle(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_angle(-0.5) + 0.5).abs() < 1e-15);
    }
}
