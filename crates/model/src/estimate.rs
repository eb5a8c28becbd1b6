//! What a controller knows of the vehicle.

use nalgebra::Vector3;

/// What a controller knows of the vehicle: pose and its rates, in W, SI units.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Estimate {
    /// Position, m.
    pub position: Vector3<f64>,
    /// Velocity, m/s.
    pub velocity: Vector3<f64>,
    /// (roll ψ, pitch θ, yaw φ), rad.
    pub euler: Vector3<f64>,
    /// (roll, pitch, yaw) rates, rad/s.
    pub euler_rates: Vector3<f64>,
    /// The external acceleration in W that the thrust does not explain (a tether's pull, a
    /// steady wind), m/s², as the fusing estimator measures it; zero when unknown. The
    /// controllers feed it forward, so a hold has no steady offset.
    pub disturbance: Vector3<f64>,
}

impl Estimate {
    /// Level and at rest at (x, y, z).
    pub fn at_rest(x: f64, y: f64, z: f64) -> Self {
        Self {
            position: Vector3::new(x, y, z),
            ..Self::default()
        }
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        [self.position, self.velocity, self.euler, self.euler_rates]
            .iter()
            .all(|v| v.iter().all(|x| x.is_finite()))
    }

    /// Roll ψ, rad.
    pub fn roll(&self) -> f64 {
        self.euler.x
    }
    /// Pitch θ, rad.
    pub fn pitch(&self) -> f64 {
        self.euler.y
    }
    /// Yaw φ, rad.
    pub fn yaw(&self) -> f64 {
        self.euler.z
    }
}
