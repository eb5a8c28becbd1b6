//! The paper's physical parameters (§3.4), with the equation each one enters.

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

    /// Thrust per rotor in hover, N.
    pub fn hover_force(&self) -> f64 {
        self.mass * self.g / 4.0
    }
}
