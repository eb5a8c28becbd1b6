//! Flight physics of the quadrotor of the paper (§2): the full Newton–Euler model of
//! eqs. (3)–(13) with drag (eq. 9), rotor forces and the mixing matrix N (eq. 13), integrated
//! by fixed-step RK4; and the simplified model of eqs. (17)/(19) the controllers are derived
//! on.
//!
//! One implementation, two drivers: [`Plant::step`] advances the truth by one fixed step, so
//! the offline simulator calls it in lock-step and the live plant process calls it from its
//! clock.
//!
//! ```
//! use dualcam_plant::{Plant, QuadParams, State};
//! let p = QuadParams::PAPER;
//! let mut plant = Plant::new(p, State::at(0.0, 0.0, 1.0), 0.001);
//! let hover = [p.hover_force(); 4];
//! for _ in 0..1000 { plant.step(hover); }
//! assert!((plant.state().position.z - 1.0).abs() < 1e-9);
//! ```
//!
//! ## Inputs: a fix to eq. (18)
//! Eq. (13) (kept here, and in `DESIGN.md`) makes −F1−F2+F3+F4 the moment about body *x*
//! (roll) and −F1+F2+F3−F4 the moment about *y* (pitch). Eq. (18) as printed calls
//! u2 = (−F1−F2+F3+F4)/J1 the *pitch* input, and eq. (19) lets u2 drive θ, the rotation about
//! y: the two cannot both hold. We keep the plant of eq. (13) and the control design of
//! eq. (19), and pair each input with the moment that really drives its angle:
//! u2 = My/(l·Iy) drives pitch (θ̈ = l·u2), u3 = Mx/(l·Ix) drives roll (ψ̈ = l·u3),
//! u4 = Mz/Iz drives yaw (φ̈ = u4), u1 = T/m.

use nalgebra::{Matrix3, Vector3};

pub use disturb::{Disturbances, Env};

pub mod carried;
pub mod disturb;
pub mod imu;
pub mod service;

pub use dualcam_model::frames::{self, euler_rates, rotation, yaw_pitch_roll};
pub use dualcam_model::vehicle::{
    QuadParams, forces_from_inputs, inputs_from_wrench, mix, saturate_forces, unmix,
    wrench_from_inputs,
};

/// The rigid-body state of the full model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// Position of the centre of gravity in W, m.
    pub position: Vector3<f64>,
    /// Velocity in the body frame V^b, m/s (eq. 3).
    pub body_velocity: Vector3<f64>,
    /// Euler angles (roll ψ, pitch θ, yaw φ), rad (eq. 5).
    pub euler: Vector3<f64>,
    /// Body rates ω^b = (p, q, r), rad/s (eq. 4).
    pub body_rates: Vector3<f64>,
}

impl State {
    /// The truth as a controller's estimate (the offline simulator's perfect sensing).
    pub fn estimate(&self) -> dualcam_model::estimate::Estimate {
        dualcam_model::estimate::Estimate {
            position: self.position,
            velocity: self.world_velocity(),
            euler: self.euler,
            euler_rates: self.euler_rates(),
            disturbance: Vector3::zeros(),
        }
    }

    /// At rest, level, at (x, y, z).
    pub fn at(x: f64, y: f64, z: f64) -> Self {
        Self {
            position: Vector3::new(x, y, z),
            body_velocity: Vector3::zeros(),
            euler: Vector3::zeros(),
            body_rates: Vector3::zeros(),
        }
    }

    /// The same state with yaw, pitch, roll set.
    pub fn with_attitude(mut self, yaw: f64, pitch: f64, roll: f64) -> Self {
        self.euler = Vector3::new(roll, pitch, yaw);
        self
    }

    /// Roll ψ.
    pub fn roll(&self) -> f64 {
        self.euler.x
    }
    /// Pitch θ.
    pub fn pitch(&self) -> f64 {
        self.euler.y
    }
    /// Yaw φ.
    pub fn yaw(&self) -> f64 {
        self.euler.z
    }

    /// R of eq. (1), body → world.
    pub fn rotation(&self) -> Matrix3<f64> {
        rotation(self.yaw(), self.pitch(), self.roll())
    }

    /// Velocity in W, m/s.
    pub fn world_velocity(&self) -> Vector3<f64> {
        self.rotation() * self.body_velocity
    }

    /// Euler-angle rates (roll, pitch, yaw rates), eq. (2).
    pub fn euler_rates(&self) -> Vector3<f64> {
        euler_rates(self.roll(), self.pitch(), &self.body_rates)
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.position.iter().all(|v| v.is_finite())
            && self.body_velocity.iter().all(|v| v.is_finite())
            && self.euler.iter().all(|v| v.is_finite())
            && self.body_rates.iter().all(|v| v.is_finite())
    }

    fn axpy(&self, k: f64, d: &State) -> State {
        State {
            position: self.position + d.position * k,
            body_velocity: self.body_velocity + d.body_velocity * k,
            euler: self.euler + d.euler * k,
            body_rates: self.body_rates + d.body_rates * k,
        }
    }
}

/// Time derivative of the full model, eqs. (3)–(9), for rotor forces `f` (already
/// saturated by the caller).
pub fn derivative(p: &QuadParams, s: &State, f: [f64; 4]) -> State {
    derivative_in(p, s, f, &Env::CALM)
}

/// [`derivative`] in wind, with an external force (both in W, from `env`).
pub fn derivative_in(p: &QuadParams, s: &State, f: [f64; 4], env: &Env) -> State {
    let [t, mx, my, mz] = mix(p, f);
    let r = s.rotation();
    let v = s.body_velocity;
    let w = s.body_rates;
    // eq. (9): drag = C·V², opposing the motion through the air along each body axis
    let air = v - r.transpose() * env.wind;
    let drag = p.drag_force(&air);
    // eq. (6): gravity enters the body frame through Rᵀ (R maps body to world here)
    let gravity_body = r.transpose() * Vector3::new(0.0, 0.0, -p.mass * p.g);
    let f_ext = Vector3::new(0.0, 0.0, t) - drag + gravity_body + r.transpose() * env.force;
    // eq. (3)
    let dv = f_ext / p.mass - w.cross(&v);
    // eq. (4) with a diagonal inertia
    let inertia = Vector3::new(p.ix, p.iy, p.iz);
    let iw = w.component_mul(&inertia);
    let dw = (Vector3::new(mx, my, mz) - w.cross(&iw)).component_div(&inertia);
    State {
        position: r * v,
        body_velocity: dv,
        euler: s.euler_rates(), // eq. (5)
        body_rates: dw,
    }
}

/// One classical RK4 step of length `dt` with the forces held over the step.
pub fn rk4(p: &QuadParams, s: &State, f: [f64; 4], dt: f64) -> State {
    rk4_in(p, s, f, dt, &Env::CALM)
}

/// [`rk4`] with the wind and external force of `env` held over the step.
pub fn rk4_in(p: &QuadParams, s: &State, f: [f64; 4], dt: f64, env: &Env) -> State {
    let k1 = derivative_in(p, s, f, env);
    let k2 = derivative_in(p, &s.axpy(dt / 2.0, &k1), f, env);
    let k3 = derivative_in(p, &s.axpy(dt / 2.0, &k2), f, env);
    let k4 = derivative_in(p, &s.axpy(dt, &k3), f, env);
    State {
        position: s.position
            + (k1.position + k2.position * 2.0 + k3.position * 2.0 + k4.position) * (dt / 6.0),
        body_velocity: s.body_velocity
            + (k1.body_velocity
                + k2.body_velocity * 2.0
                + k3.body_velocity * 2.0
                + k4.body_velocity)
                * (dt / 6.0),
        euler: s.euler + (k1.euler + k2.euler * 2.0 + k3.euler * 2.0 + k4.euler) * (dt / 6.0),
        body_rates: s.body_rates
            + (k1.body_rates + k2.body_rates * 2.0 + k3.body_rates * 2.0 + k4.body_rates)
                * (dt / 6.0),
    }
}

/// Accelerations of the simplified model, eq. (19) with drag zero and the input pairing of
/// the crate docs: (ẍ, ÿ, z̈) and (ψ̈ roll, θ̈ pitch, φ̈ yaw).
pub fn simplified_accel(
    p: &QuadParams,
    euler: &Vector3<f64>,
    u: [f64; 4],
) -> (Vector3<f64>, Vector3<f64>) {
    let (roll, pitch, yaw) = (euler.x, euler.y, euler.z);
    let (sf, cf) = yaw.sin_cos();
    let (st, ct) = pitch.sin_cos();
    let (sp, cp) = roll.sin_cos();
    let lin = Vector3::new(
        u[0] * (cf * st * cp + sf * sp),
        u[0] * (sf * st * cp - cf * sp),
        u[0] * ct * cp - p.g,
    );
    let ang = Vector3::new(u[2] * p.arm, u[1] * p.arm, u[3]);
    (lin, ang)
}

/// The simulated vehicle: state, parameters and a fixed step.
#[derive(Debug, Clone)]
pub struct Plant {
    params: QuadParams,
    state: State,
    dt: f64,
    time: f64,
    forces: [f64; 4],
    /// When true the vehicle rests on the ground plane z = `ground` (it cannot sink below).
    pub ground: Option<f64>,
    /// The velocity of that ground in W (a moving platform carries what rests on it), m/s,
    /// and its yaw rate, rad/s.
    pub ground_velocity: Vector3<f64>,
    pub ground_yaw_rate: f64,
    disturb: Option<Disturbances>,
    /// The wind and external force of the last step.
    env: Env,
}

impl Plant {
    /// A plant at `state` stepping `dt` seconds (≤ 1 ms for the paper's dynamics).
    pub fn new(params: QuadParams, state: State, dt: f64) -> Self {
        Self {
            params,
            state,
            dt,
            time: 0.0,
            forces: [0.0; 4],
            ground: None,
            ground_velocity: Vector3::zeros(),
            ground_yaw_rate: 0.0,
            disturb: None,
            env: Env::CALM,
        }
    }

    /// The same plant in the real world of `cfg` (wind, tether, rotor lag, battery; see
    /// [`disturb`]); nothing changes when `cfg` turns nothing on.
    pub fn with_realism(mut self, cfg: &dualcam_model::realism::PlantRealism) -> Self {
        self.disturb = (!cfg.is_off())
            .then(|| Disturbances::new(cfg, self.dt, self.params.hover_force(), self.params.g));
        self
    }

    /// The disturbances, when any is on.
    pub fn disturbances(&self) -> Option<&Disturbances> {
        self.disturb.as_ref()
    }

    /// Advances one step with rotor forces `f` (saturated to [0, Fmax] here).
    pub fn step(&mut self, f: [f64; 4]) {
        let f = saturate_forces(&self.params, f);
        let (f, env) = match self.disturb.as_mut() {
            Some(d) => (d.rotor_forces(f, self.dt), d.env(&self.state.position)),
            None => (f, Env::CALM),
        };
        self.forces = f;
        self.env = env;
        let before = self.state;
        self.state = rk4_in(&self.params, &self.state, f, self.dt, &env);
        if let Some(g) = self.ground
            && self.state.position.z < g
        {
            // resting contact: no penetration, no vertical speed into the ground
            let v = self.state.world_velocity();
            let gv = self.ground_velocity;
            if v.z < gv.z {
                let mut vw = v - gv;
                vw.z = 0.0;
                vw = vw * 0.5 + gv; // friction while in contact
                self.state.body_velocity = self.state.rotation().transpose() * vw;
            }
            if self.disturb.is_some() {
                // a vehicle resting on its stand is held there by friction: a gust or the
                // tether does not slide or turn it (the ideal plant has nothing to push it);
                // a moving stand carries it
                self.state.body_velocity = self.state.rotation().transpose() * gv;
                self.state.body_rates = Vector3::zeros();
                self.state.euler = before.euler;
                self.state.euler.z += self.ground_yaw_rate * self.dt;
                self.state.position.x = before.position.x + gv.x * self.dt;
                self.state.position.y = before.position.y + gv.y * self.dt;
            }
            self.state.position.z = g;
        }
        self.time += self.dt;
    }

    /// The current state.
    pub fn state(&self) -> &State {
        &self.state
    }
    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.time
    }
    /// The step, s.
    pub fn dt(&self) -> f64 {
        self.dt
    }
    /// The parameters.
    pub fn params(&self) -> &QuadParams {
        &self.params
    }
    /// The specific force (acceleration minus gravity) in the body frame, m/s², what an
    /// accelerometer at the centre of gravity measures: the thrust, the drag and the
    /// external force of the last step over the mass; the ground's support when resting on
    /// it.
    pub fn specific_force(&self) -> Vector3<f64> {
        let s = &self.state;
        if self.ground.is_some_and(|g| s.position.z <= g + 1e-9) {
            return imu::at_rest(s, self.params.g);
        }
        let d = derivative_in(&self.params, s, self.forces, &self.env);
        let gravity_body = s.rotation().transpose() * Vector3::new(0.0, 0.0, -self.params.g);
        d.body_velocity + s.body_rates.cross(&s.body_velocity) - gravity_body
    }

    /// The forces applied during the last step (after saturation).
    pub fn forces(&self) -> [f64; 4] {
        self.forces
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_specific_force_is_what_an_accelerometer_feels() {
        let p = QuadParams::PAPER;
        // hovering level: the thrust over the mass, along the body's z
        let mut plant = Plant::new(p, State::at(0.0, 0.0, 1.0), 0.001);
        plant.step([p.hover_force(); 4]);
        let f = plant.specific_force();
        assert!((f - Vector3::new(0.0, 0.0, p.g)).norm() < 1e-6, "{f}");
        // resting on the ground, motors off: the ground's support, +g up
        let mut plant = Plant::new(p, State::at(0.0, 0.0, 0.0), 0.001);
        plant.ground = Some(0.0);
        plant.step([0.0; 4]);
        assert!((plant.specific_force() - Vector3::new(0.0, 0.0, p.g)).norm() < 1e-9);
        // free fall: nothing
        let mut plant = Plant::new(p, State::at(0.0, 0.0, 10.0), 0.001);
        plant.step([0.0; 4]);
        assert!(
            plant.specific_force().norm() < 1e-3,
            "{}",
            plant.specific_force()
        );
    }

    const P: QuadParams = QuadParams::PAPER;

    #[test]
    fn hover_holds_with_thrust_equal_to_weight() {
        let mut plant = Plant::new(P, State::at(0.3, -0.2, 1.0), 0.001);
        let f = [P.hover_force(); 4];
        assert!((mix(&P, f)[0] - P.mass * P.g).abs() < 1e-12);
        for _ in 0..10_000 {
            plant.step(f);
        }
        let s = plant.state();
        assert!(
            (s.position - Vector3::new(0.3, -0.2, 1.0)).norm() < 1e-9,
            "{s:?}"
        );
        assert!(s.body_velocity.norm() < 1e-9 && s.euler.norm() < 1e-12);
    }

    #[test]
    fn free_fall_without_drag_follows_half_g_t_squared() {
        let p = P.without_drag();
        let mut plant = Plant::new(p, State::at(0.0, 0.0, 100.0), 0.001);
        for _ in 0..2000 {
            plant.step([0.0; 4]);
        }
        let t = plant.time();
        let expect = 100.0 - 0.5 * p.g * t * t;
        assert!((plant.state().position.z - expect).abs() < 1e-9);
        assert!((plant.state().world_velocity().z + p.g * t).abs() < 1e-9);
    }

    #[test]
    fn free_fall_with_drag_approaches_terminal_velocity() {
        let mut plant = Plant::new(P, State::at(0.0, 0.0, 1000.0), 0.001);
        for _ in 0..20_000 {
            plant.step([0.0; 4]);
        }
        // m g = Cz v² → v = sqrt(m g / Cz)
        let terminal = (P.mass * P.g / P.drag[2]).sqrt();
        assert!((plant.state().world_velocity().z + terminal).abs() < 1e-3);
    }

    #[test]
    fn pure_yaw_torque_spins_about_z_only() {
        let mut plant = Plant::new(P, State::at(0.0, 0.0, 1.0), 0.001);
        let h = P.hover_force();
        let d = 0.01;
        // F1 + F3 up, F2 + F4 down: Mz = 4 C d, T unchanged, Mx = My = 0
        let f = [h + d, h - d, h + d, h - d];
        let w = mix(&P, f);
        assert!((w[0] - 4.0 * h).abs() < 1e-12 && w[1].abs() < 1e-12 && w[2].abs() < 1e-12);
        for _ in 0..500 {
            plant.step(f);
        }
        let s = plant.state();
        let t = plant.time();
        let expect_yaw = 0.5 * (4.0 * P.c * d / P.iz) * t * t;
        assert!(
            (s.yaw() - expect_yaw).abs() < 1e-6,
            "{} vs {expect_yaw}",
            s.yaw()
        );
        assert!(s.roll().abs() < 1e-12 && s.pitch().abs() < 1e-12);
        assert!((s.position - Vector3::new(0.0, 0.0, 1.0)).norm() < 1e-9);
    }

    #[test]
    fn mixing_inverts() {
        let f = [1.0, 2.0, 3.5, 0.25];
        let back = unmix(&P, mix(&P, f));
        for i in 0..4 {
            assert!((back[i] - f[i]).abs() < 1e-12);
        }
        let u = [9.0, 3.0, -2.0, 0.5];
        let back = inputs_from_wrench(&P, wrench_from_inputs(&P, u));
        for i in 0..4 {
            assert!((back[i] - u[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn full_and_simplified_models_agree_at_small_angles() {
        let p = P.without_drag();
        let s = State::at(0.0, 0.0, 1.0).with_attitude(0.3, 0.02, -0.015);
        let u = [p.g * 1.01, 2.0, -1.5, 0.3];
        let f = forces_from_inputs(&p, u);
        let d = derivative(&p, &s, f);
        let world_acc = s.rotation() * d.body_velocity; // at rest: no ω×V, no Ṙ V term
        let (lin, ang) = simplified_accel(&p, &s.euler, u);
        assert!((world_acc - lin).norm() < 1e-9, "{world_acc} vs {lin}");
        // at rest ω = 0 so ζ̈ = J ω̇ ≈ ω̇ at small angles
        let euler_acc = euler_rates(s.roll(), s.pitch(), &d.body_rates);
        assert!(
            (euler_acc - ang).norm() / ang.norm() < 0.03,
            "{euler_acc} vs {ang}"
        );
    }

    #[test]
    fn halving_the_step_changes_a_10s_trajectory_by_less_than_a_micrometre() {
        // a manoeuvring input, held on a 10 ms grid that both step sizes hit exactly, so the
        // difference is the integrator's alone (RK4: O(dt⁴))
        let run = |dt: f64| {
            let mut plant = Plant::new(P, State::at(0.0, 0.0, 1.0), dt);
            let steps = (10.0 / dt).round() as usize;
            let per_hold = (0.01 / dt).round() as usize;
            for i in 0..steps {
                let t = (i / per_hold) as f64 * 0.01;
                let u = [
                    P.g * 1.02,
                    0.5 * (1.3 * t).sin(),
                    0.4 * (0.7 * t).cos(),
                    0.2 * (0.5 * t).sin(),
                ];
                plant.step(forces_from_inputs(&P, u));
            }
            *plant.state()
        };
        let a = run(0.001);
        let b = run(0.0005);
        let dp = (a.position - b.position).norm();
        let de = (a.euler - b.euler).norm();
        assert!(
            a.position.norm() > 1.0,
            "the manoeuvre moves the vehicle: {a:?}"
        );
        assert!(dp < 1e-6, "position differs by {dp} m");
        assert!(de < 1e-6, "attitude differs by {de} rad");
    }

    #[test]
    fn a_steady_wind_carries_a_hovering_vehicle_at_its_own_speed() {
        let cfg = dualcam_model::realism::PlantRealism {
            wind: Some(dualcam_model::realism::Wind {
                mean: [1.5, -0.5, 0.0],
                intensity: 0.0,
                length_scale: 1.0,
            }),
            ..Default::default()
        };
        let mut plant = Plant::new(P, State::at(0.0, 0.0, 1.0), 0.001).with_realism(&cfg);
        for _ in 0..30_000 {
            plant.step([P.hover_force(); 4]);
        }
        // the drag of eq. (9) acts on the air's speed past the body, C·r|r| per axis, so the
        // speed relative to the air falls as r₀/(1 + (C/m)·r₀·t) toward none
        let v = plant.state().world_velocity();
        let k = P.drag[0] / P.mass;
        let rel = |w: f64| w / (1.0 + k * w.abs() * 30.0);
        assert!((v.x - (1.5 - rel(1.5))).abs() < 1e-3, "{v}");
        assert!((v.y - (-0.5 - rel(-0.5))).abs() < 1e-3, "{v}");
        assert!(v.z.abs() < 1e-6, "{v}");
        // and nothing is on without the section
        let calm = Plant::new(P, State::at(0.0, 0.0, 1.0), 0.001).with_realism(&Default::default());
        assert!(calm.disturbances().is_none());
    }

    #[test]
    fn gusts_do_not_slide_a_vehicle_resting_on_its_stand() {
        let cfg = dualcam_model::realism::PlantRealism {
            wind: Some(dualcam_model::realism::Wind {
                mean: [2.0, 0.0, 0.0],
                intensity: 0.5,
                length_scale: 1.0,
            }),
            ..Default::default()
        };
        let mut plant = Plant::new(P, State::at(0.0, 0.0, 0.8), 0.001).with_realism(&cfg);
        plant.ground = Some(0.8);
        for _ in 0..5000 {
            plant.step([0.5; 4]);
        }
        assert!((plant.state().position - Vector3::new(0.0, 0.0, 0.8)).norm() < 1e-9);
        // and it lifts off once the rotors carry it, and the wind takes it
        for _ in 0..2000 {
            plant.step([P.hover_force() * 1.2; 4]);
        }
        assert!(plant.state().position.z > 0.85 && plant.state().position.x > 0.01);
    }

    #[test]
    fn a_moving_stand_carries_what_rests_on_it() {
        let cfg = dualcam_model::realism::PlantRealism {
            motor_time_constant_s: 0.05,
            ..Default::default()
        };
        for realism in [false, true] {
            let mut plant = Plant::new(P, State::at(0.0, 0.0, 0.6), 0.001);
            if realism {
                plant = plant.with_realism(&cfg);
            }
            plant.ground = Some(0.6);
            plant.ground_velocity = Vector3::new(0.5, -0.2, 0.0);
            for _ in 0..4000 {
                plant.step([0.0; 4]);
            }
            let v = plant.state().world_velocity();
            assert!((v - plant.ground_velocity).norm() < 1e-3, "{v:?}");
            assert!((plant.state().position.x - 2.0).abs() < 0.05);
            assert_eq!(plant.state().position.z, 0.6);
        }
    }

    #[test]
    fn a_hanging_tether_is_weight_the_rotors_must_carry() {
        let cable = dualcam_model::realism::Tether {
            anchor: [0.0, 0.0, 0.0],
            length: 3.0,
            density: 0.05,
            stiffness: 200.0,
        };
        let cfg = dualcam_model::realism::PlantRealism {
            tether: Some(cable),
            ..Default::default()
        };
        let p = P.without_drag();
        let mut plant = Plant::new(p, State::at(0.0, 0.0, 1.0), 0.001).with_realism(&cfg);
        // hover thrust plus the weight of 1 m of cable holds the vehicle at 1 m
        let extra = 0.05 * p.g * 1.0 / 4.0;
        for _ in 0..2000 {
            plant.step([p.hover_force() + extra; 4]);
        }
        assert!((plant.state().position.z - 1.0).abs() < 1e-9);
        // hover thrust alone lets it sink
        let mut plant = Plant::new(p, State::at(0.0, 0.0, 1.0), 0.001).with_realism(&cfg);
        for _ in 0..2000 {
            plant.step([p.hover_force(); 4]);
        }
        assert!(
            plant.state().position.z < 0.99,
            "{}",
            plant.state().position.z
        );
    }

    #[test]
    fn forces_saturate_to_what_a_rotor_can_do() {
        let f = saturate_forces(&P, [-1.0, 5.0, 20.0, f64::NAN]);
        assert_eq!(f, [0.0, 5.0, 10.0, 0.0]);
    }
}
