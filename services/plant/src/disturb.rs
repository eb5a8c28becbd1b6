//! What the real world adds to the ideal plant (`[sim.plant]` of a rig; see
//! `dualcam_model::realism`): wind, a tether, rotor lag and battery sag. Each is seeded and
//! deterministic, and each is off unless configured.
//!
//! - **Wind**: a steady part plus gusts from the Dryden spectra of MIL-F-8785C: the horizontal
//!   axes take the longitudinal form σ·√(2L/πV)/(1 + (L/V)s), the vertical one the form
//!   σ·√(L/πV)·(1 + √3(L/V)s)/(1 + (L/V)s)². A hovering vehicle has no airspeed to carry it
//!   through the turbulence, so the frozen field passes at the steady wind's speed (Taylor's
//!   hypothesis), at least 1 m/s. Each filter is discretised at the plant's step and scaled so
//!   that its stationary rms is exactly σ (a discrete Lyapunov equation, solved once). The
//!   wind acts through the drag of eq. (9), which now opposes the velocity *relative to the
//!   air*.
//! - **Tether**: a cable of length ℓ and density λ from an anchor on the floor. Slack, it lies
//!   on the floor and hangs straight down from the vehicle (a pull of λ·g·h). Once the
//!   vehicle is far enough that it must leave the floor at a slant, it hangs as a catenary
//!   from the point where it leaves the floor, whose horizontal tension λ·g·a (a the
//!   catenary's parameter, found by bisection) pulls toward the anchor; once no cable lies on
//!   the floor, the catenary spans anchor and vehicle; once the vehicle is beyond the
//!   cable's reach, the cable is a stiff spring. The cable's own air drag is left out.
//! - **Rotor lag**: each rotor's thrust follows its command through a first-order lag of time
//!   constant τ (discretised exactly per step).
//! - **Battery**: the open-circuit voltage falls linearly from 4.2 V to 3.5 V per cell with the
//!   charge spent (a LiPo's curve is flatter in the middle and steeper at the end: a
//!   simplification), less the current times the pack's resistance; the current scales as
//!   thrust^1.5 from its hover value; the thrust for a command scales as (V/V₀)², V₀ the
//!   voltage in hover at the start (the command-to-thrust map is calibrated there).

use dualcam_model::realism::{Battery, PlantRealism, Tether, Wind};
use nalgebra::{Matrix2, Vector2, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, StandardNormal};

/// A Dryden gust filter on one axis, discretised at a fixed step.
#[derive(Debug, Clone)]
pub struct Gust {
    a: f64,
    /// Output weights on the two stages.
    c: [f64; 2],
    scale: f64,
    x: [f64; 2],
}

impl Gust {
    /// The longitudinal form (first order) when `vertical` is false, the vertical one
    /// otherwise; time constant `tc` s, rms `sigma`, step `dt`.
    pub fn new(vertical: bool, tc: f64, sigma: f64, dt: f64) -> Self {
        let a = (-dt / tc).exp();
        let b = 1.0 - a;
        // x1 ← a·x1 + b·n; x2 ← a·x2 + b·x1 (the new x1)
        let am = Matrix2::new(a, 0.0, b * a, a);
        let bm = Vector2::new(b, b * b);
        let c = if vertical {
            // (1 + √3·T·s)·x2 = x2 + √3·(x1 − x2)
            [3f64.sqrt(), 1.0 - 3f64.sqrt()]
        } else {
            [1.0, 0.0]
        };
        // P = A P Aᵀ + B Bᵀ by doubling: P ← P + Aᵏ P Aᵏᵀ, Aᵏ ← Aᵏ·Aᵏ
        let mut p = bm * bm.transpose();
        let mut ak = am;
        for _ in 0..64 {
            p += ak * p * ak.transpose();
            ak *= ak;
        }
        let cv = Vector2::new(c[0], c[1]);
        let var = (cv.transpose() * p * cv)[(0, 0)];
        let scale = if var > 0.0 { sigma / var.sqrt() } else { 0.0 };
        Self {
            a,
            c,
            scale,
            x: [0.0; 2],
        }
    }

    /// Starts in the stationary distribution (no spin-up transient): draws the state.
    fn start(&mut self, rng: &mut StdRng, steps: usize) {
        for _ in 0..steps {
            self.step(StandardNormal.sample(rng));
        }
    }

    /// Advances one step with a standard normal draw `n`; returns the gust, m/s.
    pub fn step(&mut self, n: f64) -> f64 {
        let b = 1.0 - self.a;
        self.x[0] = self.a * self.x[0] + b * n;
        self.x[1] = self.a * self.x[1] + b * self.x[0];
        self.value()
    }

    /// The current gust, m/s.
    pub fn value(&self) -> f64 {
        self.scale * (self.c[0] * self.x[0] + self.c[1] * self.x[1])
    }
}

/// Wind in W: the steady part plus three gust filters.
#[derive(Debug, Clone)]
pub struct WindField {
    mean: Vector3<f64>,
    gusts: [Gust; 3],
    rng: StdRng,
}

impl WindField {
    /// The wind of `w` at step `dt`, seeded.
    pub fn new(w: &Wind, dt: f64, seed: u64) -> Self {
        let mean = Vector3::from(w.mean);
        let speed = mean.norm().max(1.0);
        let tc = w.length_scale / speed;
        let mut rng = StdRng::seed_from_u64(seed ^ 0x5749_4E44);
        let mut gusts = [
            Gust::new(false, tc, w.intensity, dt),
            Gust::new(false, tc, w.intensity, dt),
            Gust::new(true, tc, w.intensity, dt),
        ];
        // ten time constants of spin-up: the first gust is already a stationary one
        let warm = ((10.0 * tc / dt).ceil() as usize).min(2_000_000);
        for g in &mut gusts {
            g.start(&mut rng, warm);
        }
        Self { mean, gusts, rng }
    }

    /// Advances one step; returns the wind, m/s in W.
    pub fn step(&mut self) -> Vector3<f64> {
        let mut v = self.mean;
        for (k, g) in self.gusts.iter_mut().enumerate() {
            v[k] += g.step(StandardNormal.sample(&mut self.rng));
        }
        v
    }

    /// The wind now.
    pub fn value(&self) -> Vector3<f64> {
        self.mean
            + Vector3::new(
                self.gusts[0].value(),
                self.gusts[1].value(),
                self.gusts[2].value(),
            )
    }
}

/// How a tether pulls, and in which regime.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TetherPull {
    /// Force on the vehicle, N in W.
    pub force: Vector3<f64>,
    /// Cable lying on the floor, m.
    pub on_floor: f64,
    /// The cable is stretched beyond its length.
    pub taut: bool,
}

/// a·(cosh(x/a) − 1) without overflow for small a.
fn sag(a: f64, x: f64) -> f64 {
    let r = x / a;
    if r > 700.0 {
        f64::INFINITY
    } else {
        a * (r.cosh() - 1.0)
    }
}

/// Bisection of a function that is positive at `lo` and negative at `hi` (or the reverse).
fn bisect(mut lo: f64, mut hi: f64, f: impl Fn(f64) -> f64) -> f64 {
    let flo = f(lo) > 0.0;
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if (f(mid) > 0.0) == flo {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// The tether's pull on a vehicle at `p` (W), gravity `g`.
pub fn tether_pull(t: &Tether, g: f64, p: &Vector3<f64>) -> TetherPull {
    let anchor = Vector3::from(t.anchor);
    let rel = p - anchor;
    let h = rel.z;
    let horiz = Vector3::new(rel.x, rel.y, 0.0);
    let d = horiz.norm();
    let toward = if d > 1e-9 {
        -horiz / d
    } else {
        Vector3::zeros()
    };
    let w = t.density * g;
    let len = t.length;
    if h <= 0.0 {
        // the vehicle is on the floor: the cable lies beside it
        return TetherPull {
            force: Vector3::zeros(),
            on_floor: len,
            taut: false,
        };
    }
    let reach = (d * d + h * h).sqrt();
    if w == 0.0 {
        // a massless cable: no pull until it is stretched
        let stretch = (reach - len).max(0.0);
        return TetherPull {
            force: -rel / reach * t.stiffness * stretch,
            on_floor: 0.0,
            taut: stretch > 0.0,
        };
    }
    if d + h <= len {
        // slack: the cable hangs straight down to the floor
        return TetherPull {
            force: Vector3::new(0.0, 0.0, -w * h),
            on_floor: len - h,
            taut: false,
        };
    }
    if h < len {
        // it leaves the floor at a slant: a catenary from its lowest point on the floor.
        // With parameter a, the hanging arc is s = √(h² + 2ah) and spans x = d − (ℓ − s); h
        // must equal a·(cosh(x/a) − 1), which falls from +∞ (a → 0) to below h (a large)
        // while cable still lies on the floor
        let span = |a: f64| d - len + (h * h + 2.0 * a * h).sqrt();
        let f = |a: f64| sag(a, span(a).max(0.0)) - h;
        // the largest a for which some cable still lies on the floor: s = ℓ
        let a_floor = (len * len - h * h) / (2.0 * h);
        if f(a_floor) <= 0.0 {
            let a = bisect(1e-9, a_floor, f);
            let s = (h * h + 2.0 * a * h).sqrt();
            return TetherPull {
                force: toward * (w * a) + Vector3::new(0.0, 0.0, -w * s),
                on_floor: (len - s).max(0.0),
                taut: false,
            };
        }
    }
    // no cable on the floor: the catenary from the anchor to the vehicle. A cable of length
    // ℓ' spans the chord when √(ℓ'² − h²) = 2a·sinh(d/2a); the cable stretches under its
    // tension H = w·a as ℓ' = ℓ + H/k, so that the pull grows without a jump into the taut
    // regime (an inextensible one's tension would grow without bound as the chord nears ℓ)
    let a_of = |lx: f64| {
        let chord = (lx * lx - h * h).max(0.0).sqrt();
        if lx <= reach || d <= 1e-12 {
            return f64::INFINITY;
        }
        bisect(1e-9, 1e9, |a| {
            2.0 * a * (d / (2.0 * a)).min(700.0).sinh() - chord
        })
    };
    let tension = bisect(0.0, 1e7, |hh| w * a_of(len + hh / t.stiffness) - hh);
    let lx = len + tension / t.stiffness;
    let a = (tension / w).max(1e-12);
    let x0 = d / 2.0 - a * (h / lx).min(1.0 - 1e-15).atanh();
    let s_vehicle = a * ((d - x0) / a).min(700.0).sinh();
    if d <= 1e-12 {
        // straight above the anchor: the cable hangs, stretched, along the vertical
        let stretch = (h - len).max(0.0);
        return TetherPull {
            force: Vector3::new(0.0, 0.0, -w * len - t.stiffness * stretch),
            on_floor: 0.0,
            taut: stretch > 0.0,
        };
    }
    TetherPull {
        force: toward * tension + Vector3::new(0.0, 0.0, -w * s_vehicle),
        on_floor: 0.0,
        taut: reach >= len,
    }
}

/// A battery pack as the rotors see it.
#[derive(Debug, Clone)]
pub struct Pack {
    b: Battery,
    charge: f64,
    hover_force: f64,
    v0: f64,
    volts: f64,
    amps: f64,
}

impl Pack {
    /// A pack for a vehicle whose rotors hover at `hover_force` N each.
    pub fn new(b: Battery, hover_force: f64) -> Self {
        let mut p = Self {
            b,
            charge: b.charge,
            hover_force,
            v0: 1.0,
            volts: 0.0,
            amps: 0.0,
        };
        p.v0 = p.open_circuit() - b.hover_current_a * b.resistance_ohm;
        p.volts = p.v0;
        p
    }

    fn open_circuit(&self) -> f64 {
        f64::from(self.b.cells) * (3.5 + 0.7 * self.charge)
    }

    /// The thrust the rotors give for commanded forces `f`, and one step `dt` of drain.
    pub fn step(&mut self, f: [f64; 4], dt: f64) -> [f64; 4] {
        let load: f64 = f
            .iter()
            .map(|x| (x.max(0.0) / self.hover_force).powf(1.5))
            .sum::<f64>()
            / 4.0;
        self.amps = self.b.hover_current_a * load;
        self.volts = (self.open_circuit() - self.amps * self.b.resistance_ohm).max(0.0);
        self.charge = (self.charge - self.amps * dt / (self.b.capacity_mah * 3.6)).max(0.0);
        let k = (self.volts / self.v0).powi(2);
        f.map(|x| x * k)
    }

    /// Terminal voltage, V.
    pub fn volts(&self) -> f64 {
        self.volts
    }
    /// Current, A.
    pub fn amps(&self) -> f64 {
        self.amps
    }
    /// Charge left, 0–1.
    pub fn charge(&self) -> f64 {
        self.charge
    }
}

/// What the disturbances put on one plant step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Env {
    /// Wind, m/s in W.
    pub wind: Vector3<f64>,
    /// External force, N in W (the tether's).
    pub force: Vector3<f64>,
}

impl Env {
    /// No wind, no force.
    pub const CALM: Env = Env {
        wind: Vector3::new(0.0, 0.0, 0.0),
        force: Vector3::new(0.0, 0.0, 0.0),
    };
}

/// Every configured disturbance, stepped with the plant.
#[derive(Debug, Clone)]
pub struct Disturbances {
    cfg: PlantRealism,
    g: f64,
    lag: f64,
    rotors: Option<[f64; 4]>,
    wind: Option<WindField>,
    pack: Option<Pack>,
    last: Env,
    tether: Option<TetherPull>,
}

impl Disturbances {
    /// The disturbances of `cfg` for a plant stepping `dt` with rotors hovering at
    /// `hover_force` N, gravity `g`.
    pub fn new(cfg: &PlantRealism, dt: f64, hover_force: f64, g: f64) -> Self {
        let tau = cfg.motor_time_constant_s;
        Self {
            cfg: cfg.clone(),
            g,
            lag: if tau > 0.0 {
                1.0 - (-dt / tau).exp()
            } else {
                1.0
            },
            rotors: None,
            wind: cfg.wind.as_ref().map(|w| WindField::new(w, dt, cfg.seed)),
            pack: cfg.battery.map(|b| Pack::new(b, hover_force)),
            last: Env::CALM,
            tether: None,
        }
    }

    /// The thrust the rotors give this step for saturated commands `f`.
    pub fn rotor_forces(&mut self, f: [f64; 4], dt: f64) -> [f64; 4] {
        let f = match self.pack.as_mut() {
            Some(p) => p.step(f, dt),
            None => f,
        };
        let now = match self.rotors {
            // the first command is taken as already reached (the plant starts settled)
            None => f,
            Some(prev) => std::array::from_fn(|i| prev[i] + self.lag * (f[i] - prev[i])),
        };
        self.rotors = Some(now);
        now
    }

    /// The wind and external force for this step at position `p`.
    pub fn env(&mut self, p: &Vector3<f64>) -> Env {
        let wind = self.wind.as_mut().map_or(Vector3::zeros(), WindField::step);
        self.tether = self.cfg.tether.as_ref().map(|t| tether_pull(t, self.g, p));
        let force = self.tether.map_or(Vector3::zeros(), |t| t.force);
        self.last = Env { wind, force };
        self.last
    }

    /// The last step's wind and force.
    pub fn last(&self) -> Env {
        self.last
    }
    /// The last step's tether pull.
    pub fn tether(&self) -> Option<TetherPull> {
        self.tether
    }
    /// The battery.
    pub fn pack(&self) -> Option<&Pack> {
        self.pack.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stats(v: &[f64]) -> (f64, f64) {
        let n = v.len() as f64;
        let m = v.iter().sum::<f64>() / n;
        (
            m,
            (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt(),
        )
    }

    fn autocorr(v: &[f64], lag: usize) -> f64 {
        let (m, s) = stats(v);
        let n = v.len() - lag;
        (0..n).map(|i| (v[i] - m) * (v[i + lag] - m)).sum::<f64>() / n as f64 / (s * s)
    }

    #[test]
    fn gusts_have_the_rms_and_correlation_time_of_their_spectrum() {
        let w = Wind {
            mean: [2.0, 0.0, 0.0],
            intensity: 0.5,
            length_scale: 2.0,
        };
        let dt = 0.01;
        let mut f = WindField::new(&w, dt, 3);
        let n = 400_000; // 4000 s: 4000 time constants of 1 s
        let (mut xs, mut zs) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for _ in 0..n {
            let v = f.step();
            xs.push(v.x);
            zs.push(v.z);
        }
        let (mx, sx) = stats(&xs);
        let (mz, sz) = stats(&zs);
        assert!((mx - 2.0).abs() < 0.05, "mean {mx}");
        assert!(mz.abs() < 0.05, "mean {mz}");
        assert!((sx - 0.5).abs() < 0.03, "rms {sx}");
        assert!((sz - 0.5).abs() < 0.03, "rms {sz}");
        // the longitudinal form is first order: correlation e^(−τ/T) at T = L/V = 1 s
        let r = autocorr(&xs, 100);
        assert!((r - (-1f64).exp()).abs() < 0.05, "r(1 s) = {r}");
        // the vertical one, (1 + √3 T s)/(1 + T s)², has r(τ) = (1 − τ/2T)·e^(−τ/T)
        let rz = autocorr(&zs, 100);
        assert!((rz - 0.5 * (-1f64).exp()).abs() < 0.05, "r_w(1 s) = {rz}");
        let rz2 = autocorr(&zs, 200);
        assert!(rz2.abs() < 0.05, "r_w(2 s) = {rz2}");
    }

    #[test]
    fn the_same_seed_gives_the_same_wind() {
        let w = Wind {
            mean: [0.0, 1.0, 0.0],
            intensity: 0.3,
            length_scale: 5.0,
        };
        let mut a = WindField::new(&w, 0.001, 9);
        let mut b = WindField::new(&w, 0.001, 9);
        let mut c = WindField::new(&w, 0.001, 10);
        let (va, vb, vc) = (a.step(), b.step(), c.step());
        assert_eq!(va, vb);
        assert_ne!(va, vc);
    }

    const CABLE: Tether = Tether {
        anchor: [-1.0, 0.0, 0.0],
        length: 2.5,
        density: 0.03,
        stiffness: 200.0,
    };

    #[test]
    fn a_slack_tether_hangs_straight_down() {
        let g = 9.81;
        let p = Vector3::new(-0.5, 0.0, 1.0); // d 0.5 + h 1.0 < 2.5
        let t = tether_pull(&CABLE, g, &p);
        assert!((t.force - Vector3::new(0.0, 0.0, -0.03 * g * 1.0)).norm() < 1e-12);
        assert!((t.on_floor - 1.5).abs() < 1e-12 && !t.taut);
    }

    #[test]
    fn a_slanted_tether_is_a_catenary_that_pulls_toward_the_anchor() {
        let g = 9.81;
        let (d, h) = (1.8, 1.0); // d + h = 2.8 > 2.5: it leaves the floor at a slant
        let p = Vector3::new(-1.0 + d, 0.0, h);
        let t = tether_pull(&CABLE, g, &p);
        let w = 0.03 * g;
        let a = -t.force.x / w; // H = w·a, pointing to −x (the anchor)
        let s = -t.force.z / w; // the hanging arc's weight
        assert!(a > 0.0 && t.force.y.abs() < 1e-12);
        // the catenary's own relations: s² = h² + 2ah, and the span from its foot
        assert!((s * s - (h * h + 2.0 * a * h)).abs() < 1e-9);
        let span = d - t.on_floor;
        assert!((a * ((span / a).cosh() - 1.0) - h).abs() < 1e-6);
        assert!((s + t.on_floor - CABLE.length).abs() < 1e-9);
        // it pulls harder the farther the vehicle goes
        let t2 = tether_pull(&CABLE, g, &Vector3::new(-1.0 + 2.0, 0.0, h));
        assert!(t2.force.x < t.force.x);
    }

    #[test]
    fn the_tether_pull_is_continuous_across_its_regimes() {
        let g = 9.81;
        let h = 1.0;
        let mut last: Option<Vector3<f64>> = None;
        // from slack through the floor catenary and the spanning one to taut
        let mut d = 0.2;
        while d < 2.6 {
            let f = tether_pull(&CABLE, g, &Vector3::new(-1.0 + d, 0.0, h)).force;
            if let Some(l) = last {
                // no jump: at most the stretched cable's stiffness times the step
                assert!((f - l).norm() < 0.3, "a jump at d = {d}: {l} → {f}");
            }
            last = Some(f);
            d += 0.001;
        }
        let beyond = tether_pull(&CABLE, g, &Vector3::new(-1.0 + 2.4, 0.0, h));
        assert!(beyond.taut && beyond.force.x < -10.0, "{beyond:?}");
        // stretched by a little more than (reach − ℓ) (a sagging cable is longer than its
        // chord): the spring's pull along the chord, within 10 %
        let reach = (2.4f64 * 2.4 + 1.0).sqrt();
        let pull = beyond.force.x.hypot(beyond.force.z);
        let spring = 200.0 * (reach - 2.5);
        assert!(pull > spring && pull < 1.1 * spring, "{pull} vs {spring}");
        let slope = beyond.force.z / beyond.force.x;
        assert!((slope - 1.0 / 2.4).abs() < 0.05, "{slope}");
    }

    #[test]
    fn rotors_lag_their_commands_by_the_time_constant() {
        let cfg = PlantRealism {
            motor_time_constant_s: 0.05,
            ..Default::default()
        };
        let dt = 0.001;
        let mut d = Disturbances::new(&cfg, dt, 1.0, 9.81);
        d.rotor_forces([1.0; 4], dt);
        let mut t = 0.0;
        let mut f = [1.0; 4];
        while t < 0.05 - 1e-9 {
            f = d.rotor_forces([2.0; 4], dt);
            t += dt;
        }
        // 1 − e⁻¹ of the way after one time constant
        assert!((f[0] - (1.0 + (1.0 - (-1f64).exp()))).abs() < 1e-9, "{f:?}");
    }

    #[test]
    fn the_battery_sags_with_load_and_with_the_charge_spent() {
        let b = Battery {
            cells: 3,
            capacity_mah: 1000.0,
            resistance_ohm: 0.1,
            hover_current_a: 10.0,
            charge: 1.0,
        };
        let mut p = Pack::new(b, 1.0);
        // hover at the start: the calibration point, thrust as commanded
        let f = p.step([1.0; 4], 0.001);
        assert!((f[0] - 1.0).abs() < 1e-6, "{f:?}");
        assert!((p.volts() - (12.6 - 1.0)).abs() < 1e-6);
        // more thrust draws more current: 2^1.5 the hover current, and a lower voltage
        let f2 = p.step([2.0; 4], 0.001);
        assert!((p.amps() - 10.0 * 2f64.powf(1.5)).abs() < 1e-9);
        assert!(f2[0] < 2.0);
        // six minutes of hover spend 10 A · 0.1 h = 1000 mAh: all of it
        let mut p = Pack::new(b, 1.0);
        for _ in 0..3600 {
            p.step([1.0; 4], 0.1);
        }
        assert!(p.charge() < 1e-6, "{}", p.charge());
        let f = p.step([1.0; 4], 0.001);
        let expect = ((3.0 * 3.5 - 1.0) / 11.6f64).powi(2);
        assert!((f[0] - expect).abs() < 1e-6, "{} vs {expect}", f[0]);
    }
}
