//! The filter on known trajectories: an IMU and cameras synthesised from an analytic flight,
//! with the noise the filter models (so its covariance can be held to account).

use super::*;
use proptest::prelude::*;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};

const G: f64 = 9.81;
const MS: u64 = 1_000_000;

/// A smooth flight: position, velocity and acceleration in W at `t` s.
fn path(t: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
    let w = Vector3::new(0.5, 0.7, 0.3);
    let a = Vector3::new(0.5, 0.3, 0.2);
    let p = Vector3::new(
        a.x * (w.x * t).sin(),
        a.y * (w.y * t).sin(),
        1.0 + a.z * (w.z * t).sin(),
    );
    let v = Vector3::new(
        a.x * w.x * (w.x * t).cos(),
        a.y * w.y * (w.y * t).cos(),
        a.z * w.z * (w.z * t).cos(),
    );
    let acc = Vector3::new(
        -a.x * w.x * w.x * (w.x * t).sin(),
        -a.y * w.y * w.y * (w.y * t).sin(),
        -a.z * w.z * w.z * (w.z * t).sin(),
    );
    (p, v, acc)
}

/// Body rates of the flight at `t` s.
fn rates(t: f64) -> Vector3<f64> {
    Vector3::new(
        0.2 * (0.9 * t).sin(),
        0.15 * (0.6 * t).cos(),
        0.1 * (0.2 * t).sin(),
    )
}

/// The truth and what the sensors gave, sample by sample.
struct Flight {
    t_ns: u64,
    q: UnitQuaternion<f64>,
    bg: Vector3<f64>,
    ba: Vector3<f64>,
    rng: StdRng,
    cfg: FusionConfig,
    noisy: bool,
}

/// 1 kHz.
const DT_NS: u64 = MS;

impl Flight {
    fn new(seed: u64, cfg: FusionConfig, noisy: bool) -> Self {
        let mut rng = StdRng::seed_from_u64(seed);
        let n = |rng: &mut StdRng, s: f64| {
            Vector3::from_fn(|_, _| Normal::new(0.0, s).unwrap().sample(rng))
        };
        let (bg, ba) = if noisy {
            (
                n(&mut rng, cfg.init_gyro_bias_std * 0.5),
                n(&mut rng, cfg.init_accel_bias_std * 0.5),
            )
        } else {
            (Vector3::zeros(), Vector3::zeros())
        };
        Self {
            t_ns: 1_000 * MS,
            q: UnitQuaternion::from_euler_angles(0.05, -0.03, 0.4),
            bg,
            ba,
            rng,
            cfg,
            noisy,
        }
    }

    fn t(&self) -> f64 {
        (self.t_ns - 1_000 * MS) as f64 * 1e-9
    }

    fn truth_p(&self) -> Vector3<f64> {
        path(self.t()).0
    }

    /// The IMU sample at the current instant, then one step of the truth.
    fn sample(&mut self) -> ImuSample {
        let dt = DT_NS as f64 * 1e-9;
        let (_, _, acc) = path(self.t());
        let w = rates(self.t());
        let mut gyro = w + self.bg;
        let mut accel = self.q.inverse() * (acc + Vector3::new(0.0, 0.0, G)) + self.ba;
        if self.noisy {
            let sg = self.cfg.gyro_noise / dt.sqrt();
            let sa = self.cfg.accel_noise / dt.sqrt();
            let ng = Normal::new(0.0, sg).unwrap();
            let na = Normal::new(0.0, sa).unwrap();
            gyro += Vector3::from_fn(|_, _| ng.sample(&mut self.rng));
            accel += Vector3::from_fn(|_, _| na.sample(&mut self.rng));
            let wg = Normal::new(0.0, self.cfg.gyro_bias_walk * dt.sqrt()).unwrap();
            let wa = Normal::new(0.0, self.cfg.accel_bias_walk * dt.sqrt()).unwrap();
            self.bg += Vector3::from_fn(|_, _| wg.sample(&mut self.rng));
            self.ba += Vector3::from_fn(|_, _| wa.sample(&mut self.rng));
        }
        let s = ImuSample {
            t_ns: self.t_ns,
            gyro,
            accel,
        };
        self.q *= UnitQuaternion::from_scaled_axis(w * dt);
        self.t_ns += DT_NS;
        s
    }

    /// A camera pose of the current instant, with noise of these standard deviations.
    fn pose(&mut self, pos_std: f64, att_std: f64) -> PoseMeasurement {
        let mut p = self.truth_p();
        let mut q = self.q;
        if self.noisy {
            let np = Normal::new(0.0, pos_std).unwrap();
            let na = Normal::new(0.0, att_std).unwrap();
            p += Vector3::from_fn(|_, _| np.sample(&mut self.rng));
            q *=
                UnitQuaternion::from_scaled_axis(Vector3::from_fn(|_, _| na.sample(&mut self.rng)));
        }
        PoseMeasurement::pose(self.t_ns, p, q, pos_std, att_std)
    }
}

/// Runs the flight for `secs` with poses at 30 Hz delivered `delay_ms` late; returns the
/// filter and, at each pose, the position NEES at the horizon (the pose's instant) and the
/// position error of the state at the newest sample.
fn fly(seed: u64, secs: f64, delay_ms: u64, noisy: bool) -> (Fusion, Vec<f64>, Vec<f64>) {
    let cfg = FusionConfig::default();
    let mut f = Fusion::new(cfg, G);
    let mut fl = Flight::new(seed, cfg, noisy);
    let mut pending: VecDeque<(u64, PoseMeasurement, Vector3<f64>, UnitQuaternion<f64>)> =
        VecDeque::new();
    let (pos_std, att_std) = (0.01, 0.02);
    let mut nees = Vec::new();
    let mut err_now = Vec::new();
    let steps = (secs * 1000.0) as u64;
    for k in 0..steps {
        if k % 33 == 0 {
            let truth = (fl.truth_p(), fl.q);
            let m = fl.pose(pos_std, att_std);
            pending.push_back((fl.t_ns + delay_ms * MS, m, truth.0, truth.1));
        }
        let s = fl.sample();
        f.on_imu(&s).unwrap();
        while pending.front().is_some_and(|(due, ..)| *due <= s.t_ns) {
            let (_, m, p_true, q_true) = pending.pop_front().unwrap();
            let out = f.on_pose(&m);
            // a consistent filter's gate (p = 0.999) refuses one pose in a thousand
            if out == Outcome::Rejected(Rejection::Gate) {
                continue;
            }
            assert!(
                matches!(out, Outcome::Applied | Outcome::Initialised),
                "{out:?}"
            );
            let h = f.h.as_ref().unwrap();
            assert_eq!(h.nav.t_ns, m.t_ns, "applied at its capture instant");
            if f.counters.applied > 30 {
                let mut e = SVector::<f64, 6>::zeros();
                e.fixed_rows_mut::<3>(0).copy_from(&(h.nav.p - p_true));
                e.fixed_rows_mut::<3>(3)
                    .copy_from(&(h.nav.q.inverse() * q_true).scaled_axis());
                let mut c = SMatrix::<f64, 6, 6>::zeros();
                c.fixed_view_mut::<3, 3>(0, 0)
                    .copy_from(&h.cov.fixed_view::<3, 3>(P, P));
                c.fixed_view_mut::<3, 3>(0, 3)
                    .copy_from(&h.cov.fixed_view::<3, 3>(P, TH));
                c.fixed_view_mut::<3, 3>(3, 0)
                    .copy_from(&h.cov.fixed_view::<3, 3>(TH, P));
                c.fixed_view_mut::<3, 3>(3, 3)
                    .copy_from(&h.cov.fixed_view::<3, 3>(TH, TH));
                nees.push((e.transpose() * c.try_inverse().unwrap() * e)[(0, 0)]);
            }
            let now = f.now().unwrap();
            err_now.push((now.p - path((now.t_ns - 1_000 * MS) as f64 * 1e-9).0).norm());
        }
    }
    (f, nees, err_now)
}

#[test]
fn the_nees_stays_inside_its_chi2_bounds_over_a_minute_of_a_known_flight() {
    // 6 degrees of freedom: χ²₆ 2.5 % and 97.5 % points 1.24 and 14.45
    let mut inside = 0usize;
    let mut total = 0usize;
    let mut mean_sum = 0.0;
    for seed in 0..3 {
        let (f, nees, _) = fly(seed, 60.0, 60, true);
        assert!(nees.len() > 1500, "{}", nees.len());
        assert!(f.counters.rejected_gate <= 10, "{:?}", f.counters);
        inside += nees.iter().filter(|n| (1.24..=14.45).contains(*n)).count();
        total += nees.len();
        mean_sum += nees.iter().sum::<f64>() / nees.len() as f64;
    }
    let frac = inside as f64 / total as f64;
    let mean = mean_sum / 3.0;
    assert!(frac > 0.9, "{:.1} % inside the 95 % bounds", frac * 100.0);
    assert!(
        (4.0..8.5).contains(&mean),
        "mean NEES {mean:.2} (6 expected)"
    );
}

#[test]
fn biases_converge_on_a_moving_flight() {
    let (mut f, _, _) = fly(7, 40.0, 60, true);
    let fl = Flight::new(7, FusionConfig::default(), true);
    let nav = f.now().unwrap();
    // the truth's biases wander by their walk: compare with the starting ones loosely
    let eg = (nav.bg - fl.bg).norm();
    let ea = (nav.ba - fl.ba).norm();
    assert!(
        eg < 0.01,
        "gyro bias off by {eg} rad/s (was {})",
        fl.bg.norm()
    );
    assert!(
        ea < 0.1,
        "accel bias off by {ea} m/s² (was {})",
        fl.ba.norm()
    );
    assert!(fl.ba.norm() > 0.05, "the test had a bias to find");
}

#[test]
fn a_delayed_pose_is_applied_at_its_instant_as_if_it_had_come_at_once() {
    // filter A gets the pose as soon as it is captured, B 80 ms later: the same state after
    let cfg = FusionConfig::default();
    let mut a = Fusion::new(cfg, G);
    let mut b = Fusion::new(cfg, G);
    let mut fl = Flight::new(3, cfg, true);
    let mut late = VecDeque::new();
    for k in 0..3000u64 {
        if k % 33 == 0 {
            let m = fl.pose(0.01, 0.02);
            late.push_back((m.t_ns + 80 * MS, m));
            let s = fl.sample();
            a.on_imu(&s).unwrap();
            b.on_imu(&s).unwrap();
            a.on_pose(&m);
        } else {
            let s = fl.sample();
            a.on_imu(&s).unwrap();
            b.on_imu(&s).unwrap();
        }
        while late.front().is_some_and(|(due, _)| *due <= fl.t_ns) {
            let (_, m) = late.pop_front().unwrap();
            b.on_pose(&m);
        }
    }
    while let Some((_, m)) = late.pop_front() {
        b.on_pose(&m);
    }
    let (na, nb) = (a.now().unwrap(), b.now().unwrap());
    assert_eq!(na.t_ns, nb.t_ns);
    // bit for bit: where the horizon was when a pose came changes nothing
    assert_eq!(
        na.p.map(f64::to_bits),
        nb.p.map(f64::to_bits),
        "{} {}",
        na.p,
        nb.p
    );
    assert_eq!(na.q.coords.map(f64::to_bits), nb.q.coords.map(f64::to_bits));
    assert_eq!(na.ba.map(f64::to_bits), nb.ba.map(f64::to_bits));
    assert_eq!(
        a.std_now().unwrap().map(f64::to_bits),
        b.std_now().unwrap().map(f64::to_bits)
    );
    assert_eq!(a.counters.applied, b.counters.applied);
}

#[test]
fn applying_a_late_pose_as_current_is_worse_than_at_its_instant() {
    // the same flight, the poses 100 ms late: at their instant (this filter) against a
    // filter that takes them as of their arrival
    let cfg = FusionConfig::default();
    let mut right = Fusion::new(cfg, G);
    let mut naive = Fusion::new(cfg, G);
    let mut fl = Flight::new(5, cfg, true);
    let mut late = VecDeque::new();
    let (mut e_right, mut e_naive, mut n) = (0.0, 0.0, 0);
    for k in 0..20_000u64 {
        if k % 33 == 0 {
            late.push_back(fl.pose(0.003, 0.01));
        }
        let s = fl.sample();
        right.on_imu(&s).unwrap();
        naive.on_imu(&s).unwrap();
        while late.front().is_some_and(|m| m.t_ns + 100 * MS <= s.t_ns) {
            let m = late.pop_front().unwrap();
            right.on_pose(&m);
            naive.on_pose(&PoseMeasurement { t_ns: s.t_ns, ..m });
            if k > 3000 {
                let truth = path((s.t_ns - 1_000 * MS) as f64 * 1e-9).0;
                e_right += (right.now().unwrap().p - truth).norm();
                e_naive += (naive.now().unwrap().p - truth).norm();
                n += 1;
            }
        }
    }
    let (e_right, e_naive) = (e_right / n as f64, e_naive / n as f64);
    assert!(
        e_right * 2.0 < e_naive,
        "at the instant {:.2} cm, as current {:.2} cm",
        e_right * 100.0,
        e_naive * 100.0
    );
    assert!(e_right < 0.01, "{:.2} cm", e_right * 100.0);
}

#[test]
fn old_out_of_order_and_outlying_poses_are_refused_and_counted() {
    let cfg = FusionConfig::default();
    let mut f = Fusion::new(cfg, G);
    let mut fl = Flight::new(1, cfg, false);
    let m0 = fl.pose(0.01, 0.02);
    assert_eq!(f.on_pose(&m0), Outcome::Rejected(Rejection::NoImu));
    for _ in 0..10 {
        f.on_imu(&fl.sample()).unwrap();
    }
    let m = fl.pose(0.01, 0.02);
    // a pose from well ahead of the IMU (the IMU stalled) is refused
    let ahead = PoseMeasurement {
        t_ns: m.t_ns + 200 * MS,
        ..m
    };
    assert_eq!(f.on_pose(&ahead), Outcome::Rejected(Rejection::AheadOfImu));
    assert_eq!(f.on_pose(&m), Outcome::Initialised);
    for _ in 0..500 {
        f.on_imu(&fl.sample()).unwrap();
    }
    // captured before the one applied
    assert_eq!(f.on_pose(&m0), Outcome::Rejected(Rejection::TooOld));
    let good = fl.pose(0.01, 0.02);
    let good = PoseMeasurement {
        t_ns: good.t_ns - 5 * MS,
        position: path((good.t_ns - 5 * MS - 1_000 * MS) as f64 * 1e-9).0,
        ..good
    };
    let out = f.on_pose(&good);
    assert!(matches!(out, Outcome::Applied), "{out:?}");
    let before = PoseMeasurement {
        t_ns: good.t_ns - 2 * MS,
        ..good
    };
    assert_eq!(f.on_pose(&before), Outcome::Rejected(Rejection::OutOfOrder));
    // one metre off: the gate
    f.on_imu(&fl.sample()).unwrap();
    let mut off = fl.pose(0.01, 0.02);
    off.position.x += 1.0;
    assert_eq!(f.on_pose(&off), Outcome::Rejected(Rejection::Gate));
    let nan = PoseMeasurement {
        position: Vector3::new(f64::NAN, 0.0, 0.0),
        ..off
    };
    assert_eq!(f.on_pose(&nan), Outcome::Rejected(Rejection::NonFinite));
    let c = f.counters;
    assert_eq!(
        (
            c.rejected_no_imu,
            c.rejected_ahead_of_imu,
            c.rejected_too_old,
            c.rejected_out_of_order,
            c.rejected_gate,
            c.rejected_non_finite
        ),
        (1, 1, 1, 1, 1, 1)
    );
    assert_eq!(c.rejected(), 6);
    // the cameras were right and the filter wrong: after reset-after gated poses in a row,
    // it starts again from them
    // (one gated already above)
    let mut last = Outcome::Applied;
    for _ in 1..cfg.reset_after {
        for _ in 0..33 {
            f.on_imu(&fl.sample()).unwrap();
        }
        let mut m = fl.pose(0.01, 0.02);
        m.position.x += 3.0;
        last = f.on_pose(&m);
    }
    assert_eq!(last, Outcome::Reset);
    assert_eq!(f.counters.resets, 1);
}

#[test]
fn coasting_without_poses_keeps_the_state_and_grows_the_covariance() {
    let (mut f, _, _) = fly(11, 20.0, 40, true);
    let std0 = f.std_now().unwrap();
    let mut fl = Flight::new(11, FusionConfig::default(), true);
    // continue the same flight's IMU from where it ended (re-run to the same instant)
    for _ in 0..20_000 {
        fl.sample();
    }
    let mut worst: f64 = 0.0;
    for _ in 0..1000 {
        let s = fl.sample();
        f.on_imu(&s).unwrap();
        let now = f.now().unwrap();
        worst = worst.max((now.p - path((now.t_ns - 1_000 * MS) as f64 * 1e-9).0).norm());
    }
    let std1 = f.std_now().unwrap();
    assert!(
        worst < 0.1,
        "1 s on the IMU alone: {:.1} cm off",
        worst * 100.0
    );
    assert!(std1[0] > 2.0 * std0[0], "{} {}", std0[0], std1[0]);
    // the covariance says what the error is, roughly: within 4 sigma
    assert!(worst < 4.0 * std1[0].max(std1[1]).max(std1[2]) + 0.005);
}

#[test]
fn the_disturbance_converges_to_the_external_pull() {
    // hovering still against a steady pull: the thrust tilts to cancel it, and the
    // accelerometer feels only (0, 0, g) in W
    let cfg = FusionConfig::default();
    let mut f = Fusion::new(cfg, G);
    let d = Vector3::new(0.6, -0.3, -0.4);
    let thrust = Vector3::new(0.0, 0.0, G) - d;
    let q = UnitQuaternion::rotation_between(&Vector3::z(), &thrust).unwrap();
    let accel = q.inverse() * Vector3::new(0.0, 0.0, G);
    let p = Vector3::new(0.1, 0.2, 1.2);
    for k in 0..5000u64 {
        let t = 1_000 * MS + k * MS;
        f.on_thrust(t, thrust.norm());
        f.on_imu(&ImuSample {
            t_ns: t,
            gyro: Vector3::zeros(),
            accel,
        })
        .unwrap();
        if k % 33 == 5 {
            f.on_pose(&PoseMeasurement::pose(t - 2 * MS, p, q, 0.01, 0.02));
        }
    }
    let e = (f.disturbance() - d).norm();
    assert!(e < 0.02, "{} against {d}", f.disturbance());
    assert!((f.now().unwrap().p - p).norm() < 1e-3);
}

#[test]
fn the_same_messages_give_the_same_state_bit_for_bit() {
    let (mut a, _, _) = fly(21, 5.0, 50, true);
    let (mut b, _, _) = fly(21, 5.0, 50, true);
    let (na, nb) = (a.now().unwrap(), b.now().unwrap());
    assert_eq!(na.p.map(f64::to_bits), nb.p.map(f64::to_bits));
    assert_eq!(na.q.coords.map(f64::to_bits), nb.q.coords.map(f64::to_bits));
}

#[test]
fn implausible_and_repeated_imu_samples_are_refused() {
    let mut f = Fusion::new(FusionConfig::default(), G);
    let s = ImuSample {
        t_ns: 5,
        gyro: Vector3::zeros(),
        accel: Vector3::new(0.0, 0.0, G),
    };
    assert_eq!(f.on_imu(&s), Ok(()));
    assert_eq!(f.on_imu(&s), Err(ImuRefusal::OutOfOrder));
    let bad = ImuSample {
        t_ns: 6,
        gyro: Vector3::new(f64::NAN, 0.0, 0.0),
        ..s
    };
    assert_eq!(f.on_imu(&bad), Err(ImuRefusal::Implausible));
    let fast = ImuSample {
        t_ns: 7,
        gyro: Vector3::new(100.0, 0.0, 0.0),
        ..s
    };
    assert_eq!(f.on_imu(&fast), Err(ImuRefusal::Implausible));
    assert_eq!(
        (
            f.counters.imu,
            f.counters.imu_out_of_order,
            f.counters.imu_implausible
        ),
        (1, 1, 2)
    );
    assert!(FusionConfig::default().check().is_ok());
    let e = FusionConfig {
        history_s: -1.0,
        ..FusionConfig::default()
    }
    .check()
    .unwrap_err();
    assert!(e.to_string().contains("history-s"), "{e}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Whatever a peer sends (any stamps, any numbers), the filter neither panics nor goes
    /// non-finite.
    #[test]
    fn no_input_panics_it_or_makes_it_non_finite(
        events in proptest::collection::vec(
            (0u8..3, 0u64..400_000_000, proptest::array::uniform3(-1e3f64..1e3),
             proptest::array::uniform3(-200f64..200.0), -1.0f64..2.0, any::<bool>()),
            1..300)
    ) {
        let mut f = Fusion::new(FusionConfig::default(), G);
        let mut t = 1_000_000_000u64;
        for (kind, dt, a, b, s, special) in events {
            t = t.wrapping_add(dt % 20_000_000);
            let weird = if special { f64::NAN } else { 1.0 };
            match kind {
                0 => {
                    let _ = f.on_imu(&ImuSample {
                        t_ns: t,
                        gyro: Vector3::from(b) * 0.2,
                        accel: Vector3::from(b) * weird,
                    });
                }
                1 => {
                    let q = UnitQuaternion::from_scaled_axis(Vector3::from(b) * 0.01);
                    let _ = f.on_pose(&PoseMeasurement::pose(
                        t.saturating_sub(dt % 300_000_000),
                        Vector3::from(a),
                        q,
                        s.abs() * 0.1 + if special { 0.0 } else { 0.001 },
                        0.02,
                    ));
                }
                _ => f.on_thrust(t, s * 20.0 * weird),
            }
            if let Some(n) = f.now() {
                prop_assert!(n.p.iter().chain(n.v.iter()).all(|v| v.is_finite()), "{n:?}");
                prop_assert!(n.q.coords.iter().all(|v| v.is_finite()));
            }
            let _ = f.predict(t + 30_000_000);
            if let Some(s) = f.std_now() {
                prop_assert!(s.iter().all(|v| v.is_finite()));
            }
            prop_assert!(f.disturbance().iter().all(|v| v.is_finite()));
        }
    }
}
