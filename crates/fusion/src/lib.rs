//! The fusing estimator's filter: an error-state Kalman filter (ESKF) of position, velocity,
//! attitude and the gyro and accelerometer biases, propagated by the IMU at its own rate and
//! corrected by the cameras' poses at their **capture** instants, however late they arrive.
//! No I/O and no clock: every instant is a message's stamp (`u64` ns), so the same messages
//! in the same order give the same state, bit for bit.
//!
//! **Why an ESKF** (and not a UKF): the state's only strong non-linearity is the attitude,
//! which the error state keeps small and three-dimensional (no quaternion constraint in the
//! covariance); the IMU's 1 kHz propagation needs a cheap step (one 15×15 product), and the
//! Jacobians are few and known in closed form. PX4's EKF2 and most VIO filters make the same
//! choice.
//!
//! **Delayed measurements** (how capture instants are honoured). The filter's state and
//! covariance live at a *horizon*: the newest camera measurement applied, or at most
//! [`FusionConfig::history_s`] behind the newest IMU sample. The IMU samples after the horizon
//! are kept; a camera pose captured at `t` advances the horizon to `t` through them (the
//! covariance propagated sample by sample), is applied there, and the state at the newest IMU
//! instant is the horizon's re-propagated through the kept samples (the nominal state only,
//! a few hundred flops a sample). Each IMU sample's covariance step is thus taken once, and a
//! measurement costs one update however late it came. A pose captured before the horizon (older
//! than the history, or than a pose already applied) is refused and counted, never used as
//! current. This is EKF2's delayed horizon with its output predictor, but the horizon follows
//! the measurements instead of a fixed delay.
//!
//! **Disturbance.** The accelerometer measures every force but gravity, so the acceleration
//! the thrust does not explain, `R(a − b_a) − (T/m)·R e₃`, is the external force per mass
//! (a tether's pull, a steady wind, drag); with the applied thrust given ([`Fusion::on_thrust`])
//! it is low-passed into [`Fusion::disturbance`] for the controllers' feed-forward.
//!
//! ```
//! use dualcam_fusion::{Fusion, FusionConfig, ImuSample, PoseMeasurement, Outcome};
//! use nalgebra::{UnitQuaternion, Vector3};
//! let mut f = Fusion::new(FusionConfig::default(), 9.81);
//! for k in 0..100u64 {
//!     let s = ImuSample { t_ns: k * 1_000_000, gyro: Vector3::zeros(), accel: Vector3::new(0.0, 0.0, 9.81) };
//!     f.on_imu(&s).unwrap();
//! }
//! let pose = PoseMeasurement::pose(50_000_000, Vector3::new(0.0, 0.0, 1.0), UnitQuaternion::identity(), 0.01, 0.02);
//! assert_eq!(f.on_pose(&pose), Outcome::Initialised);
//! let now = f.now().unwrap();
//! assert_eq!(now.t_ns, 99_000_000);
//! assert!((now.p.z - 1.0).abs() < 1e-9);
//! ```

use std::collections::VecDeque;

use nalgebra::{Matrix3, SMatrix, SVector, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Dimension of the error state: δp, δv, δθ, δb_g, δb_a.
pub const N: usize = 15;
type Mat = SMatrix<f64, N, N>;

/// Offsets of the error state's blocks.
const P: usize = 0;
const V: usize = 3;
const TH: usize = 6;
const BG: usize = 9;
const BA: usize = 12;

/// The filter's settings: the IMU's noise as the filter models it, the history, the gate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct FusionConfig {
    /// Gyro white noise density, rad/s/√Hz (rotor vibration included).
    pub gyro_noise: f64,
    /// Accelerometer white noise density, m/s²/√Hz (rotor vibration included).
    pub accel_noise: f64,
    /// Gyro bias random walk, rad/s/√s.
    pub gyro_bias_walk: f64,
    /// Accelerometer bias random walk, m/s²/√s.
    pub accel_bias_walk: f64,
    /// The longest a camera pose may lag the newest IMU sample and still be applied, s.
    pub history_s: f64,
    /// χ² bound of a pose's innovation (6 degrees of freedom; 22.46 is p = 0.999).
    pub gate: f64,
    /// Consecutive gated poses after which the filter is reset to the cameras (the
    /// prediction, not the cameras, has gone wrong).
    pub reset_after: u32,
    /// Time constant of the disturbance estimate, s.
    pub disturbance_tau_s: f64,
    /// Initial standard deviations: velocity (m/s), gyro bias (rad/s), accelerometer bias
    /// (m/s²). Position and attitude start at the first pose's own.
    pub init_velocity_std: f64,
    pub init_gyro_bias_std: f64,
    pub init_accel_bias_std: f64,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            gyro_noise: 0.005,
            accel_noise: 0.1,
            gyro_bias_walk: 1e-4,
            accel_bias_walk: 2e-3,
            history_s: 0.3,
            gate: 22.46,
            reset_after: 15,
            disturbance_tau_s: 0.5,
            init_velocity_std: 0.05,
            init_gyro_bias_std: 0.05,
            init_accel_bias_std: 0.3,
        }
    }
}

/// Why a configuration is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// A value out of its range: the key, the value, and the range.
    #[error("fusion setting {0} = {1}: give {2}")]
    OutOfRange(&'static str, f64, &'static str),
}

impl FusionConfig {
    /// Checks every value's range.
    pub fn check(&self) -> Result<(), ConfigError> {
        let checks: [(&'static str, f64, f64, f64, &'static str); 11] = [
            (
                "gyro-noise",
                self.gyro_noise,
                1e-7,
                10.0,
                "1e-7 to 10 rad/s/√Hz",
            ),
            (
                "accel-noise",
                self.accel_noise,
                1e-6,
                100.0,
                "1e-6 to 100 m/s²/√Hz",
            ),
            (
                "gyro-bias-walk",
                self.gyro_bias_walk,
                0.0,
                1.0,
                "0 to 1 rad/s/√s",
            ),
            (
                "accel-bias-walk",
                self.accel_bias_walk,
                0.0,
                10.0,
                "0 to 10 m/s²/√s",
            ),
            ("history-s", self.history_s, 0.005, 5.0, "0.005 to 5 s"),
            ("gate", self.gate, 1.0, 1e6, "1 to 1e6"),
            (
                "reset-after",
                f64::from(self.reset_after),
                1.0,
                1e6,
                "1 to 1000000",
            ),
            (
                "disturbance-tau-s",
                self.disturbance_tau_s,
                0.01,
                100.0,
                "0.01 to 100 s",
            ),
            (
                "init-velocity-std",
                self.init_velocity_std,
                1e-4,
                100.0,
                "1e-4 to 100 m/s",
            ),
            (
                "init-gyro-bias-std",
                self.init_gyro_bias_std,
                1e-6,
                1.0,
                "1e-6 to 1 rad/s",
            ),
            (
                "init-accel-bias-std",
                self.init_accel_bias_std,
                1e-5,
                10.0,
                "1e-5 to 10 m/s²",
            ),
        ];
        for (key, v, lo, hi, range) in checks {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(ConfigError::OutOfRange(key, v, range));
            }
        }
        Ok(())
    }
}

/// One IMU sample in the body frame (z up): what the sensor gave, biases and noise included.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSample {
    /// Instant of sampling, ns.
    pub t_ns: u64,
    /// Angular rate, rad/s.
    pub gyro: Vector3<f64>,
    /// Specific force, m/s² (+g along z at rest, level).
    pub accel: Vector3<f64>,
}

/// Largest |gyro| taken, rad/s (2000 °/s, a MEMS gyro's top range).
pub const MAX_GYRO: f64 = 35.0;
/// Largest |accel| taken, m/s² (16 g).
pub const MAX_ACCEL: f64 = 160.0;

impl ImuSample {
    fn plausible(&self) -> bool {
        self.gyro
            .iter()
            .all(|v| v.is_finite() && v.abs() <= MAX_GYRO)
            && self
                .accel
                .iter()
                .all(|v| v.is_finite() && v.abs() <= MAX_ACCEL)
    }
}

/// A camera measurement: a position (and, when known, an attitude) at a capture instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseMeasurement {
    /// Capture instant, ns.
    pub t_ns: u64,
    /// Position of the centre of gravity in W, m.
    pub position: Vector3<f64>,
    /// Attitude body → world, when the method gave one.
    pub attitude: Option<UnitQuaternion<f64>>,
    /// Standard deviation of the position, m, per axis.
    pub position_std: Vector3<f64>,
    /// Standard deviation of the attitude, rad, per body axis.
    pub attitude_std: Vector3<f64>,
}

impl PoseMeasurement {
    /// A full pose with isotropic standard deviations.
    pub fn pose(
        t_ns: u64,
        position: Vector3<f64>,
        attitude: UnitQuaternion<f64>,
        position_std: f64,
        attitude_std: f64,
    ) -> Self {
        Self {
            t_ns,
            position,
            attitude: Some(attitude),
            position_std: Vector3::repeat(position_std),
            attitude_std: Vector3::repeat(attitude_std),
        }
    }

    fn finite(&self) -> bool {
        let pos_ok = self.position.iter().all(|v| v.is_finite() && v.abs() < 1e4);
        let std_ok = self
            .position_std
            .iter()
            .chain(self.attitude_std.iter())
            .all(|s| s.is_finite() && *s > 1e-6 && *s < 1e3);
        let att_ok = self
            .attitude
            .is_none_or(|q| q.coords.iter().all(|v| v.is_finite()));
        pos_ok && std_ok && att_ok
    }
}

/// The nominal state at an instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Nav {
    /// The instant, ns.
    pub t_ns: u64,
    /// Position in W, m.
    pub p: Vector3<f64>,
    /// Velocity in W, m/s.
    pub v: Vector3<f64>,
    /// Attitude body → world.
    pub q: UnitQuaternion<f64>,
    /// Gyro bias, rad/s.
    pub bg: Vector3<f64>,
    /// Accelerometer bias, m/s².
    pub ba: Vector3<f64>,
}

impl Nav {
    /// Advances by `dt` s with the sample `imu` held over the step (gravity `g` along −z).
    fn step(&mut self, imu: &ImuSample, dt: f64, g: f64) {
        let w = imu.gyro - self.bg;
        let a = self.q * (imu.accel - self.ba) + Vector3::new(0.0, 0.0, -g);
        self.p += self.v * dt + a * (0.5 * dt * dt);
        self.v += a * dt;
        self.q *= UnitQuaternion::from_scaled_axis(w * dt);
        self.t_ns += (dt * 1e9).round() as u64;
    }

    /// Body rates with the bias removed, from a gyro sample.
    pub fn body_rates(&self, imu: &ImuSample) -> Vector3<f64> {
        imu.gyro - self.bg
    }
}

/// What became of a camera pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Applied at its capture instant.
    Applied,
    /// The filter's first pose: it starts there.
    Initialised,
    /// The innovation failed the χ² gate too many times in a row: the filter was reset to it.
    Reset,
    /// Refused: the reason.
    Rejected(Rejection),
}

/// Why a camera pose was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// Captured longer ago than the history.
    TooOld,
    /// Captured before a pose already applied.
    OutOfOrder,
    /// Captured after the newest IMU sample by more than [`MAX_AHEAD_NS`] (the IMU stalled).
    AheadOfImu,
    /// No IMU sample yet to start from.
    NoImu,
    /// Non-finite or absurd numbers.
    NonFinite,
    /// The innovation failed the χ² gate.
    Gate,
    /// The innovation's covariance could not be inverted.
    Singular,
}

/// How far past the newest IMU sample a pose may be captured and still be applied (the
/// newest sample held), ns.
pub const MAX_AHEAD_NS: u64 = 50_000_000;
/// Longest step a single IMU sample is held over, s (past it, the IMU has stalled: the
/// covariance grows as for this step only, so a resumed IMU does not make it infinite).
pub const MAX_STEP_S: f64 = 0.1;

/// Why an IMU sample was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImuRefusal {
    /// Not after the newest sample.
    OutOfOrder,
    /// Non-finite, or beyond the sensor's range.
    Implausible,
}

/// What the filter did, for the estimator's summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Counters {
    pub imu: u64,
    pub imu_out_of_order: u64,
    pub imu_implausible: u64,
    pub applied: u64,
    pub initialised: u64,
    pub resets: u64,
    pub rejected_too_old: u64,
    pub rejected_out_of_order: u64,
    pub rejected_ahead_of_imu: u64,
    pub rejected_no_imu: u64,
    pub rejected_non_finite: u64,
    pub rejected_gate: u64,
    pub rejected_singular: u64,
}

impl Counters {
    /// Poses refused, all causes.
    pub fn rejected(&self) -> u64 {
        self.rejected_too_old
            + self.rejected_out_of_order
            + self.rejected_ahead_of_imu
            + self.rejected_no_imu
            + self.rejected_non_finite
            + self.rejected_gate
            + self.rejected_singular
    }

    fn count(&mut self, r: Rejection) {
        *match r {
            Rejection::TooOld => &mut self.rejected_too_old,
            Rejection::OutOfOrder => &mut self.rejected_out_of_order,
            Rejection::AheadOfImu => &mut self.rejected_ahead_of_imu,
            Rejection::NoImu => &mut self.rejected_no_imu,
            Rejection::NonFinite => &mut self.rejected_non_finite,
            Rejection::Gate => &mut self.rejected_gate,
            Rejection::Singular => &mut self.rejected_singular,
        } += 1;
    }
}

/// The state and covariance at the horizon, and the IMU sample in force there.
#[derive(Debug, Clone)]
struct Horizon {
    nav: Nav,
    /// The covariance at `nav.t_ns − chunk.dt`: the steps of the open chunk are not in it yet.
    cov: Mat,
    hold: ImuSample,
    chunk: Chunk,
}

/// IMU steps whose covariance propagation is taken as one: the attitude at the chunk's start
/// and the mean corrected specific force and rate over it. The nominal state is stepped at
/// every sample; the covariance once per cell of [`COV_STEP_NS`] (EKF2 downsamples the same way),
/// which keeps a late pose's catching-up cheap.
#[derive(Debug, Clone, Copy, Default)]
struct Chunk {
    dt: f64,
    r0: Matrix3<f64>,
    a_dt: Vector3<f64>,
    w_dt: Vector3<f64>,
}

impl Chunk {
    /// Adds a step of `dt` s from `nav` with the sample `hold` held.
    fn add(&mut self, nav: &Nav, hold: &ImuSample, dt: f64) {
        if self.dt == 0.0 {
            self.r0 = nav.q.to_rotation_matrix().into_inner();
        }
        self.dt += dt;
        self.a_dt += (hold.accel - nav.ba) * dt;
        self.w_dt += (hold.gyro - nav.bg) * dt;
    }
}

/// The grid of the covariance propagation's steps, ns (a step spans at most one cell; a
/// camera pose splits the one it falls in).
pub const COV_STEP_NS: u64 = 5_000_000;

/// The filter.
#[derive(Debug, Clone)]
pub struct Fusion {
    cfg: FusionConfig,
    g: f64,
    h: Option<Horizon>,
    /// IMU samples after the horizon (before initialisation: the recent ones), oldest first.
    buf: VecDeque<ImuSample>,
    newest: Option<ImuSample>,
    /// The state at the newest IMU sample, kept up to date sample by sample.
    now: Option<Nav>,
    /// Applied thrust per mass (T/m, m/s²) from an instant on, newest last.
    thrust: VecDeque<(u64, f64)>,
    disturbance: Vector3<f64>,
    last_measurement_ns: Option<u64>,
    gated_in_row: u32,
    /// Counters.
    pub counters: Counters,
}

/// The skew-symmetric matrix of `v`.
fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

impl Fusion {
    /// A filter of settings `cfg` (checked by the caller, [`FusionConfig::check`]) under
    /// gravity `g`, m/s².
    pub fn new(cfg: FusionConfig, g: f64) -> Self {
        Self {
            cfg,
            g,
            h: None,
            buf: VecDeque::with_capacity(512),
            newest: None,
            now: None,
            thrust: VecDeque::with_capacity(64),
            disturbance: Vector3::zeros(),
            last_measurement_ns: None,
            gated_in_row: 0,
            counters: Counters::default(),
        }
    }

    /// True once a camera pose has started the filter.
    pub fn initialised(&self) -> bool {
        self.h.is_some()
    }

    fn history_ns(&self) -> u64 {
        (self.cfg.history_s * 1e9) as u64
    }

    /// Takes an IMU sample: propagates the state at the newest instant, and moves the horizon
    /// up to the history's length behind it. Bounded time: one covariance step at most per
    /// sample in steady state.
    pub fn on_imu(&mut self, s: &ImuSample) -> Result<(), ImuRefusal> {
        if !s.plausible() {
            self.counters.imu_implausible += 1;
            return Err(ImuRefusal::Implausible);
        }
        if self.newest.is_some_and(|n| s.t_ns <= n.t_ns) {
            self.counters.imu_out_of_order += 1;
            return Err(ImuRefusal::OutOfOrder);
        }
        self.counters.imu += 1;
        let prev = self.newest.replace(*s);
        if let (Some(now), Some(prev)) = (self.now.as_mut(), prev) {
            let dt = (s.t_ns.saturating_sub(now.t_ns) as f64 * 1e-9).min(MAX_STEP_S);
            now.step(&prev, dt, self.g);
            now.t_ns = s.t_ns;
        }
        self.buf.push_back(*s);
        let history = self.history_ns();
        if let Some(h) = &self.h {
            // the horizon trails the newest sample by the history at most
            let t = s.t_ns.saturating_sub(history);
            if h.nav.t_ns < t {
                self.advance_to(t, false);
            }
        } else {
            while self
                .buf
                .front()
                .is_some_and(|f| s.t_ns.saturating_sub(f.t_ns) > history)
            {
                self.buf.pop_front();
            }
        }
        Ok(())
    }

    /// The applied thrust per mass (T/m, m/s²) from instant `t_ns` on (the transmitter's
    /// output), for the disturbance estimate. Older than the newest is ignored.
    pub fn on_thrust(&mut self, t_ns: u64, thrust_per_mass: f64) {
        if !thrust_per_mass.is_finite() || self.thrust.back().is_some_and(|b| b.0 >= t_ns) {
            return;
        }
        self.thrust
            .push_back((t_ns, thrust_per_mass.clamp(0.0, 1e3)));
        let horizon = self.h.as_ref().map_or(0, |h| h.nav.t_ns);
        // keep the newest entry at or before the horizon, and everything after it
        while self.thrust.len() > 1 && self.thrust[1].0 <= horizon {
            self.thrust.pop_front();
        }
        while self.thrust.len() > 256 {
            self.thrust.pop_front();
        }
    }

    fn thrust_at(&self, t_ns: u64) -> Option<f64> {
        self.thrust
            .iter()
            .rev()
            .find(|(t, _)| *t <= t_ns)
            .filter(|(t, _)| t_ns - t < 500_000_000)
            .map(|(_, u)| *u)
    }

    /// Propagates the horizon (state, covariance, disturbance) to `t_ns` through the kept
    /// samples, holding the last one past them.
    /// `close` (before an update): to `t_ns` exactly, the newest sample held past the last
    /// one, and the covariance brought there too. Otherwise through the whole samples up to
    /// `t_ns` only (never a partial step, which would split a step where a replay might not),
    /// and the last chunk may stay open.
    fn advance_to(&mut self, t_ns: u64, close: bool) {
        let Some(mut h) = self.h.take() else {
            return;
        };
        while let Some(next) = self.buf.front().copied() {
            if next.t_ns > t_ns {
                break;
            }
            self.buf.pop_front();
            if next.t_ns > h.nav.t_ns {
                self.propagate(&mut h, next.t_ns);
            }
            h.hold = next;
        }
        if close {
            if t_ns > h.nav.t_ns {
                self.propagate(&mut h, t_ns);
            }
            flush(&self.cfg, &mut h);
        }
        self.h = Some(h);
    }

    /// One step of the horizon to `t_ns` with its held sample, the disturbance with it.
    fn propagate(&mut self, h: &mut Horizon, t_ns: u64) {
        let dt = ((t_ns - h.nav.t_ns) as f64 * 1e-9).min(MAX_STEP_S);
        // the disturbance: what the accelerometer feels that the thrust does not explain
        if let Some(u1) = self.thrust_at(h.nav.t_ns) {
            let r = h.nav.q.to_rotation_matrix().into_inner();
            let sample = r * (h.hold.accel - h.nav.ba) - r.column(2) * u1;
            let k = (dt / self.cfg.disturbance_tau_s).min(1.0);
            self.disturbance += (sample - self.disturbance) * k;
        }
        h.chunk.add(&h.nav, &h.hold, dt);
        let from = h.nav.t_ns;
        h.nav.step(&h.hold, dt, self.g);
        h.nav.t_ns = t_ns;
        // chunks end on a fixed grid of instants, so that where the horizon was when a
        // sample came does not change the covariance: the same messages, the same state
        if t_ns / COV_STEP_NS != from / COV_STEP_NS {
            flush(&self.cfg, h);
        }
    }

    /// Takes a camera pose captured at `m.t_ns`: applied there (the state re-propagated to the
    /// newest IMU sample), or refused with the reason, counted.
    pub fn on_pose(&mut self, m: &PoseMeasurement) -> Outcome {
        let out = self.apply(m);
        match out {
            Outcome::Applied => self.counters.applied += 1,
            Outcome::Initialised => self.counters.initialised += 1,
            Outcome::Reset => self.counters.resets += 1,
            Outcome::Rejected(r) => self.counters.count(r),
        }
        out
    }

    fn apply(&mut self, m: &PoseMeasurement) -> Outcome {
        if !m.finite() {
            return Outcome::Rejected(Rejection::NonFinite);
        }
        let Some(newest) = self.newest else {
            return Outcome::Rejected(Rejection::NoImu);
        };
        if m.t_ns > newest.t_ns + MAX_AHEAD_NS {
            return Outcome::Rejected(Rejection::AheadOfImu);
        }
        if newest.t_ns.saturating_sub(m.t_ns) > self.history_ns() {
            return Outcome::Rejected(Rejection::TooOld);
        }
        let Some(h) = self.h.as_ref() else {
            self.start_at(m);
            return Outcome::Initialised;
        };
        if m.t_ns < h.nav.t_ns {
            return Outcome::Rejected(Rejection::OutOfOrder);
        }
        self.advance_to(m.t_ns, true);
        let h = self.h.as_mut().expect("initialised above");
        // residuals: position in W, attitude in the body (R_true = R·Exp(δθ))
        let rp = m.position - h.nav.p;
        let gate_and_update = match m.attitude {
            Some(qm) => {
                let rth = (h.nav.q.inverse() * qm).scaled_axis();
                let mut r = SVector::<f64, 6>::zeros();
                r.fixed_rows_mut::<3>(0).copy_from(&rp);
                r.fixed_rows_mut::<3>(3).copy_from(&rth);
                let mut hm = SMatrix::<f64, 6, N>::zeros();
                hm.fixed_view_mut::<3, 3>(0, P)
                    .copy_from(&Matrix3::identity());
                hm.fixed_view_mut::<3, 3>(3, TH)
                    .copy_from(&Matrix3::identity());
                let mut rn = SVector::<f64, 6>::zeros();
                rn.fixed_rows_mut::<3>(0)
                    .copy_from(&m.position_std.component_mul(&m.position_std));
                rn.fixed_rows_mut::<3>(3)
                    .copy_from(&m.attitude_std.component_mul(&m.attitude_std));
                update(h, &hm, &r, &SMatrix::from_diagonal(&rn), self.cfg.gate)
            }
            None => {
                let mut hm = SMatrix::<f64, 3, N>::zeros();
                hm.fixed_view_mut::<3, 3>(0, P)
                    .copy_from(&Matrix3::identity());
                let rn = m.position_std.component_mul(&m.position_std);
                // the gate scaled to 3 degrees of freedom (the same tail probability, near
                // enough: χ²₃ at p = 0.999 is 16.3 against χ²₆'s 22.5)
                let gate = self.cfg.gate * 16.27 / 22.46;
                update(h, &hm, &rp, &SMatrix::from_diagonal(&rn), gate)
            }
        };
        match gate_and_update {
            Ok(()) => {
                self.gated_in_row = 0;
                self.last_measurement_ns = Some(m.t_ns);
                self.now = None;
                Outcome::Applied
            }
            Err(Rejection::Gate) => {
                self.gated_in_row += 1;
                if self.gated_in_row >= self.cfg.reset_after && m.attitude.is_some() {
                    self.start_at(m);
                    self.gated_in_row = 0;
                    return Outcome::Reset;
                }
                Outcome::Rejected(Rejection::Gate)
            }
            Err(r) => Outcome::Rejected(r),
        }
    }

    /// Starts (or restarts) the filter at a pose, at rest, the biases kept when it restarts.
    fn start_at(&mut self, m: &PoseMeasurement) {
        let old = self.h.take();
        let hold = self
            .buf
            .iter()
            .rev()
            .find(|s| s.t_ns <= m.t_ns)
            .or(self.buf.front())
            .copied()
            .or(self.newest)
            .expect("a pose is only taken after an IMU sample");
        while self.buf.front().is_some_and(|s| s.t_ns <= m.t_ns) {
            self.buf.pop_front();
        }
        // it starts at rest (the velocity's prior is `init_velocity_std`)
        let (bg, ba) = old
            .as_ref()
            .map_or((Vector3::zeros(), Vector3::zeros()), |o| {
                (o.nav.bg, o.nav.ba)
            });
        let q = m.attitude.unwrap_or_else(UnitQuaternion::identity);
        let mut d = SVector::<f64, N>::zeros();
        let att = if m.attitude.is_some() {
            m.attitude_std
        } else {
            Vector3::repeat(0.5)
        };
        for i in 0..3 {
            d[P + i] = m.position_std[i].powi(2);
            d[V + i] = self.cfg.init_velocity_std.powi(2);
            d[TH + i] = att[i].powi(2);
            d[BG + i] = self.cfg.init_gyro_bias_std.powi(2);
            d[BA + i] = self.cfg.init_accel_bias_std.powi(2);
        }
        if let Some(o) = &old {
            // a reset keeps what the biases had learnt
            for i in BG..N {
                d[i] = o.cov[(i, i)];
            }
        }
        self.h = Some(Horizon {
            nav: Nav {
                t_ns: m.t_ns,
                p: m.position,
                v: Vector3::zeros(),
                q,
                bg,
                ba,
            },
            cov: Mat::from_diagonal(&d),
            hold,
            chunk: Chunk::default(),
        });
        self.last_measurement_ns = Some(m.t_ns);
        self.now = None;
    }

    /// The state at the newest IMU sample (`None` before the first pose).
    pub fn now(&mut self) -> Option<Nav> {
        if self.now.is_none() {
            let h = self.h.as_ref()?;
            let mut nav = h.nav;
            let mut hold = h.hold;
            for s in &self.buf {
                let dt = ((s.t_ns - nav.t_ns) as f64 * 1e-9).min(MAX_STEP_S);
                nav.step(&hold, dt, self.g);
                nav.t_ns = s.t_ns;
                hold = *s;
            }
            self.now = Some(nav);
        }
        self.now
    }

    /// The state predicted to `t_ns` (the newest IMU sample held past it, at most a quarter
    /// of a second): where the vehicle will be when a command computed now takes effect.
    pub fn predict(&mut self, t_ns: u64) -> Option<Nav> {
        let mut nav = self.now()?;
        let newest = self.newest?;
        if t_ns > nav.t_ns {
            let dt = ((t_ns - nav.t_ns) as f64 * 1e-9).min(0.25);
            nav.step(&newest, dt, self.g);
        }
        Some(nav)
    }

    /// The newest IMU sample.
    pub fn newest_imu(&self) -> Option<&ImuSample> {
        self.newest.as_ref()
    }

    /// The disturbance estimate: the external acceleration in W, m/s².
    pub fn disturbance(&self) -> Vector3<f64> {
        self.disturbance
    }

    /// The capture instant of the newest camera pose applied.
    pub fn last_measurement_ns(&self) -> Option<u64> {
        self.last_measurement_ns
    }

    /// Standard deviations of the error state at the newest IMU sample (the horizon's
    /// covariance grown over the time since, in one step).
    pub fn std_now(&self) -> Option<[f64; N]> {
        let h = self.h.as_ref()?;
        let newest = self.newest?;
        let mut probe = h.clone();
        if newest.t_ns > probe.nav.t_ns {
            // the time since the horizon as one more step of the open chunk
            let dt = ((newest.t_ns - probe.nav.t_ns) as f64 * 1e-9).min(MAX_STEP_S * 10.0);
            probe.chunk.add(&probe.nav, &probe.hold, dt);
        }
        flush(&self.cfg, &mut probe);
        let mut out = [0.0; N];
        for (i, o) in out.iter_mut().enumerate() {
            *o = probe.cov[(i, i)].max(0.0).sqrt();
        }
        Some(out)
    }
}

/// Propagates the covariance over the open chunk and closes it (no allocation: a 15×15
/// product on the stack).
fn flush(cfg: &FusionConfig, h: &mut Horizon) {
    let c = std::mem::take(&mut h.chunk);
    if c.dt <= 0.0 {
        return;
    }
    let dt = c.dt;
    let (a, w, r) = (c.a_dt / dt, c.w_dt / dt, c.r0);
    let mut f = Mat::identity();
    f.fixed_view_mut::<3, 3>(P, V)
        .copy_from(&(Matrix3::identity() * dt));
    f.fixed_view_mut::<3, 3>(V, TH)
        .copy_from(&(-r * skew(&a) * dt));
    f.fixed_view_mut::<3, 3>(V, BA).copy_from(&(-r * dt));
    f.fixed_view_mut::<3, 3>(TH, TH).copy_from(
        &UnitQuaternion::from_scaled_axis(-w * dt)
            .to_rotation_matrix()
            .into_inner(),
    );
    f.fixed_view_mut::<3, 3>(TH, BG)
        .copy_from(&(-Matrix3::identity() * dt));
    let mut cov = f * h.cov * f.transpose();
    let q = [
        (V, cfg.accel_noise.powi(2) * dt),
        (TH, cfg.gyro_noise.powi(2) * dt),
        (BG, cfg.gyro_bias_walk.powi(2) * dt),
        (BA, cfg.accel_bias_walk.powi(2) * dt),
    ];
    for (block, var) in q {
        for i in 0..3 {
            cov[(block + i, block + i)] += var;
        }
    }
    h.cov = (cov + cov.transpose()) * 0.5;
}

/// The Kalman update of the horizon with measurement matrix `hm`, residual `r` and noise `rn`,
/// after the χ² gate; the error injected into the nominal state (Joseph form for the
/// covariance).
fn update<const M: usize>(
    h: &mut Horizon,
    hm: &SMatrix<f64, M, N>,
    r: &SVector<f64, M>,
    rn: &SMatrix<f64, M, M>,
    gate: f64,
) -> Result<(), Rejection> {
    let pht = h.cov * hm.transpose();
    let s = hm * pht + rn;
    let Some(s_inv) = s.try_inverse() else {
        return Err(Rejection::Singular);
    };
    let chi2 = (r.transpose() * s_inv * r)[(0, 0)];
    if !chi2.is_finite() {
        return Err(Rejection::Singular);
    }
    if chi2 > gate {
        return Err(Rejection::Gate);
    }
    let k = pht * s_inv;
    let dx = k * r;
    let ikh = Mat::identity() - k * hm;
    let cov = ikh * h.cov * ikh.transpose() + k * rn * k.transpose();
    h.cov = (cov + cov.transpose()) * 0.5;
    let n = &mut h.nav;
    n.p += dx.fixed_rows::<3>(P);
    n.v += dx.fixed_rows::<3>(V);
    n.q *= UnitQuaternion::from_scaled_axis(dx.fixed_rows::<3>(TH).into_owned());
    n.bg += dx.fixed_rows::<3>(BG);
    n.ba += dx.fixed_rows::<3>(BA);
    Ok(())
}

#[cfg(test)]
mod tests;
