//! The vehicle: the paper's physical parameters (§3.4), with the equation each one enters,
//! and the rotor mixing of eq. (13) between rotor forces, the wrench and the inputs u1..u4
//! (the pairing of each input with its moment is documented in `dualcam_plant`).

use serde::{Deserialize, Serialize};

/// Physical parameters of the quadrotor and its environment, SI units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct QuadParams {
    /// Mass m, kg (eqs. 3, 17, 18): 0.56.
    pub mass: f64,
    /// Arm length l from the centre of gravity to a rotor, m (eq. 13): 0.21.
    pub arm: f64,
    /// Inertia Ix = J2 about body x (roll), kg m² (eq. 4): 0.0142.
    pub ix: f64,
    /// Inertia Iy = J1 about body y (pitch), kg m² (eq. 4): 0.0142.
    pub iy: f64,
    /// Inertia Iz = J3 about body z (yaw), kg m² (eq. 4): 0.0071.
    pub iz: f64,
    /// Force-to-moment factor C, Mi = C·Fi (eqs. 12–13), m: 1.3 (the paper's experimental
    /// value).
    pub c: f64,
    /// Drag coefficients Cx, Cy, Cz of eq. (9), drag = C·V·|V|, N s²/m²: 0.6, 0.6, 0.9.
    pub drag: [f64; 3],
    /// Gravity g, m/s² (eq. 6): 9.81.
    pub g: f64,
    /// Largest force one rotor produces, N (eq. 32): 10.
    pub fmax: f64,
}

impl Default for QuadParams {
    fn default() -> Self {
        Self::PAPER
    }
}

impl QuadParams {
    /// The values of §3.4.
    pub const PAPER: QuadParams = QuadParams {
        mass: 0.56,
        arm: 0.21,
        ix: 0.0142,
        iy: 0.0142,
        iz: 0.0071,
        c: 1.3,
        drag: [0.6, 0.6, 0.9],
        g: 9.81,
        fmax: 10.0,
    };

    /// The same vehicle without drag (the controllers' design model, §3.1: "we assume the
    /// drag is zero").
    pub fn without_drag(self) -> Self {
        Self {
            drag: [0.0; 3],
            ..self
        }
    }

    /// The drag of eq. (9) for a velocity through the air `air` in the body's axes, N in the
    /// body's axes: C·V·|V| along each, opposing the motion (subtract it).
    pub fn drag_force(&self, air: &nalgebra::Vector3<f64>) -> nalgebra::Vector3<f64> {
        nalgebra::Vector3::new(
            self.drag[0] * air.x * air.x.abs(),
            self.drag[1] * air.y * air.y.abs(),
            self.drag[2] * air.z * air.z.abs(),
        )
    }

    /// Thrust per rotor in hover, N.
    pub fn hover_force(&self) -> f64 {
        self.mass * self.g / 4.0
    }
}

/// Total thrust and body moments [T, Mx, My, Mz] from rotor forces, eq. (13).
pub fn mix(p: &QuadParams, f: [f64; 4]) -> [f64; 4] {
    let l = p.arm;
    [
        f[0] + f[1] + f[2] + f[3],
        l * (-f[0] - f[1] + f[2] + f[3]),
        l * (-f[0] + f[1] + f[2] - f[3]),
        p.c * (f[0] - f[1] + f[2] - f[3]),
    ]
}

/// Rotor forces from [T, Mx, My, Mz]: N⁻¹ of eq. (13) in closed form (N is full rank for
/// l, C ≠ 0). Not saturated.
pub fn unmix(p: &QuadParams, w: [f64; 4]) -> [f64; 4] {
    let t = w[0];
    let a = w[1] / p.arm;
    let b = w[2] / p.arm;
    let c = w[3] / p.c;
    [
        (t - a - b + c) / 4.0,
        (t - a + b - c) / 4.0,
        (t + a + b + c) / 4.0,
        (t + a - b - c) / 4.0,
    ]
}

/// [T, Mx, My, Mz] from the inputs u1..u4 (see the crate docs for the pairing).
pub fn wrench_from_inputs(p: &QuadParams, u: [f64; 4]) -> [f64; 4] {
    [
        p.mass * u[0],
        p.arm * p.ix * u[2],
        p.arm * p.iy * u[1],
        p.iz * u[3],
    ]
}

/// u1..u4 from [T, Mx, My, Mz].
pub fn inputs_from_wrench(p: &QuadParams, w: [f64; 4]) -> [f64; 4] {
    [
        w[0] / p.mass,
        w[2] / (p.arm * p.iy),
        w[1] / (p.arm * p.ix),
        w[3] / p.iz,
    ]
}

/// Rotor forces for inputs u1..u4 (eq. 18 inverted), not saturated.
pub fn forces_from_inputs(p: &QuadParams, u: [f64; 4]) -> [f64; 4] {
    unmix(p, wrench_from_inputs(p, u))
}

/// Clamps each rotor force to what a rotor can produce, [0, Fmax].
pub fn saturate_forces(p: &QuadParams, f: [f64; 4]) -> [f64; 4] {
    f.map(|x| {
        if x.is_finite() {
            x.clamp(0.0, p.fmax)
        } else {
            0.0
        }
    })
}
