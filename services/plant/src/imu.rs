//! The simulated MEMS IMU: the plant's true body rates and specific force, as a small
//! quadrotor's gyro and accelerometer give them (`[sim.imu]` of the rig: white noise, power-on
//! bias and its random walk, scale errors, the rotors' vibration). Seeded: one seed, one
//! sequence of samples.

use dualcam_model::realism::ImuRealism;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};

use crate::State;

/// One IMU.
#[derive(Debug, Clone)]
pub struct ImuModel {
    cfg: ImuRealism,
    rng: StdRng,
    gyro_bias: Vector3<f64>,
    accel_bias: Vector3<f64>,
    gyro_scale: Vector3<f64>,
    accel_scale: Vector3<f64>,
    /// Rotor phase per axis, rad.
    phase: Vector3<f64>,
    /// Hover thrust, N (vibration scales with thrust over it).
    hover_thrust: f64,
}

fn normal3(rng: &mut StdRng, std: f64) -> Vector3<f64> {
    if std <= 0.0 {
        return Vector3::zeros();
    }
    let n = Normal::new(0.0, std).expect("a positive standard deviation");
    Vector3::from_fn(|_, _| n.sample(rng))
}

impl ImuModel {
    /// An IMU of the rig's `[sim.imu]`, on a vehicle hovering at `hover_thrust` N.
    pub fn new(cfg: &ImuRealism, hover_thrust: f64) -> Self {
        let mut rng = StdRng::seed_from_u64(cfg.seed ^ 0x1D0C_AB1E);
        let gyro_bias = normal3(&mut rng, cfg.gyro_bias);
        let accel_bias = normal3(&mut rng, cfg.accel_bias);
        let gyro_scale = Vector3::repeat(1.0) + normal3(&mut rng, cfg.scale_error);
        let accel_scale = Vector3::repeat(1.0) + normal3(&mut rng, cfg.scale_error);
        let phase = Vector3::new(0.0, 2.1, 4.2);
        Self {
            cfg: cfg.clone(),
            rng,
            gyro_bias,
            accel_bias,
            gyro_scale,
            accel_scale,
            phase,
            hover_thrust: hover_thrust.max(1e-6),
        }
    }

    /// The sample period, s.
    pub fn period(&self) -> f64 {
        1.0 / self.cfg.rate_hz
    }

    /// The biases now (the truth, for tests and reports).
    pub fn biases(&self) -> (Vector3<f64>, Vector3<f64>) {
        (self.gyro_bias, self.accel_bias)
    }

    /// A sample of the true body rates and specific force (body frame, m/s²) with the rotors
    /// giving `thrust` N; advances the noise processes by one period.
    pub fn sample(
        &mut self,
        body_rates: &Vector3<f64>,
        specific_force: &Vector3<f64>,
        thrust: f64,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let dt = self.period();
        let mut gyro = body_rates.component_mul(&self.gyro_scale) + self.gyro_bias;
        let mut accel = specific_force.component_mul(&self.accel_scale) + self.accel_bias;
        gyro += normal3(&mut self.rng, self.cfg.gyro_noise / dt.sqrt());
        accel += normal3(&mut self.rng, self.cfg.accel_noise / dt.sqrt());
        if let Some(v) = self.cfg.vibration {
            let level = (thrust / self.hover_thrust).clamp(0.0, 4.0);
            let hz = v.hz * level.sqrt();
            self.phase += Vector3::new(1.0, 1.03, 0.97) * (std::f64::consts::TAU * hz * dt);
            self.phase = self.phase.map(|p| p % std::f64::consts::TAU);
            let s = self.phase.map(f64::sin);
            accel += s * (v.accel * level);
            gyro += s * (v.gyro * level);
        }
        self.gyro_bias += normal3(&mut self.rng, self.cfg.gyro_bias_walk * dt.sqrt());
        self.accel_bias += normal3(&mut self.rng, self.cfg.accel_bias_walk * dt.sqrt());
        (gyro, accel)
    }
}

/// The specific force (acceleration minus gravity) in the body frame of a vehicle resting
/// still: the ground's support, +g along the world's z.
pub fn at_rest(s: &State, g: f64) -> Vector3<f64> {
    s.rotation().transpose() * Vector3::new(0.0, 0.0, g)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_perfect_imu_gives_the_truth_and_a_real_one_its_errors() {
        let perfect = ImuRealism::default();
        let mut imu = ImuModel::new(&perfect, 5.5);
        let w = Vector3::new(0.1, -0.2, 0.3);
        let f = Vector3::new(0.5, 0.0, 9.81);
        assert_eq!(imu.sample(&w, &f, 5.5), (w, f));
        let real = ImuRealism {
            gyro_noise: 9e-5,
            accel_noise: 1.5e-3,
            gyro_bias: 0.005,
            accel_bias: 0.4,
            gyro_bias_walk: 2e-5,
            accel_bias_walk: 4e-4,
            scale_error: 0.005,
            vibration: Some(dualcam_model::realism::Vibration {
                accel: 1.5,
                gyro: 0.03,
                hz: 160.0,
            }),
            ..perfect
        };
        let mut imu = ImuModel::new(&real, 5.5);
        let (bg, ba) = imu.biases();
        let n = 4000;
        let (mut mean_a, mut var_a) = (Vector3::zeros(), 0.0);
        let samples: Vec<_> = (0..n).map(|_| imu.sample(&w, &f, 5.5).1).collect();
        for a in &samples {
            mean_a += a / n as f64;
        }
        for a in &samples {
            var_a += (a - mean_a).norm_squared() / n as f64;
        }
        // the vibration averages out; the bias (and scale) stays
        assert!((mean_a - f - ba).norm() < 0.1, "{mean_a} {ba}");
        assert!(ba.norm() > 0.05, "a bias was drawn: {ba}");
        // 1.5 m/s² amplitude on three axes: variance 3 × 1.5²/2 plus the white noise's
        assert!((2.5..4.5).contains(&var_a), "variance {var_a}");
        assert!(bg.norm() > 1e-4);
        // one seed, one sequence
        let mut again = ImuModel::new(&real, 5.5);
        assert_eq!(again.sample(&w, &f, 5.5).1, samples[0]);
    }
}
