//! The fusing estimator's policy (no I/O; time is the messages' stamps): the filter of
//! [`dualcam_fusion`] fed with the IMU, the applied thrust and the camera poses, and what the
//! controllers get from it.
//!
//! - Each camera pose (valid) is applied at its capture instant; the pose published for it is
//!   the filter's state **predicted to the instant the command takes effect**: the newest IMU
//!   sample plus the lead (the measured estimate → transmitted latency plus the output's frame
//!   period, [`Fuser::set_lead_ns`]).
//! - A fused pose's `trace.capture_ns` is the newest IMU sample's stamp: the age of the state a
//!   command is computed from, which the transmitter bounds. Its seq is the camera pose's.
//! - **Coasting.** Without camera poses, a pose is published on the IMU's clock every frame
//!   period ([`Fuser::coast`]) while the newest camera measurement was applied at most `coast` ago and
//!   the position's standard deviation stays under `max_std`; past either, an invalid pose:
//!   the controllers stop, and the transmitter's watchdog takes over as it always did.

use dualcam_fusion::{Fusion, FusionConfig, ImuSample, Nav, Outcome, PoseMeasurement};
use dualcam_ipc::{Actuation, FusedState, Imu, PoseEstimate, PoseMethod, Trace};
use dualcam_model::frames::{euler_rates, yaw_pitch_roll};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde::Serialize;

/// How the fused poses are made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FuserConfig {
    /// The filter's settings.
    pub filter: FusionConfig,
    /// Longest flight on the prediction alone (since the newest camera pose was applied), ns.
    pub coast_ns: u64,
    /// Largest position standard deviation (any axis) flown on, m.
    pub max_std: f64,
    /// The cameras' frame period, ns (coasted poses come at this period).
    pub period_ns: u64,
    /// The output's frame period, ns, added to the measured estimate → transmitted latency
    /// to give the lead.
    pub output_period_ns: u64,
    /// How long the filter runs on the cameras' poses before its state is flown, ns: until
    /// then (and while its velocity's standard deviation is over `ready_velocity_std`) the
    /// camera poses fly as they are, as a flight controller arms only on a converged filter.
    pub warm_up_ns: u64,
    /// The velocity's standard deviation (any axis) under which the filter is ready, m/s.
    pub ready_velocity_std: f64,
    /// Standard deviations of a two-camera pose: position (m), attitude (rad).
    pub paired_std: (f64, f64),
    /// The same for a ground-camera-only pose.
    pub fallback_std: (f64, f64),
}

impl Default for FuserConfig {
    fn default() -> Self {
        Self {
            filter: FusionConfig::default(),
            coast_ns: 1_500_000_000,
            max_std: 0.15,
            period_ns: 33_333_333,
            output_period_ns: 0,
            warm_up_ns: 1_000_000_000,
            ready_velocity_std: 0.1,
            paired_std: (0.015, 0.03),
            fallback_std: (0.03, 0.06),
        }
    }
}

/// Counts of the fused poses.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct FuserCounts {
    /// Fused poses published, valid, and of those coasted (no camera pose of their own).
    pub published: u64,
    pub valid: u64,
    pub coasted: u64,
    /// Invalid because the coast lasted too long, or the covariance grew past the bound.
    pub coast_expired: u64,
    pub covariance_too_large: u64,
    /// Camera poses passed on as they were, for want of an IMU.
    pub vision_only: u64,
    /// Camera poses passed on as they were while the filter warmed up.
    pub warming_up: u64,
    /// Age of the camera poses applied (the newest IMU sample's instant less the capture),
    /// ms: what the cameras' delivery, the tracker's and a bridge's time cost, and the
    /// filter compensates.
    pub applied_age_ms_mean: f64,
    pub applied_age_ms_max: f64,
    /// The filter's own counters.
    pub filter: dualcam_fusion::Counters,
}

/// The fusing policy.
#[derive(Debug, Clone)]
pub struct Fuser {
    cfg: FuserConfig,
    f: Fusion,
    /// The running mean of the estimate → transmitted latency, ns.
    latency_ns: Option<f64>,
    /// IMU stamp of the last pose published, and its seq and trace.
    last_out_ns: Option<u64>,
    last_trace: Trace,
    newest_imu: Option<Imu>,
    /// The gyro low-passed (the rotors' vibration out of the rates the controllers damp on).
    gyro_lp: Option<Vector3<f64>>,
    /// The IMU instant at which the newest camera measurement was applied: the coast is
    /// the time flown on the prediction alone since then.
    applied_at_ns: Option<u64>,
    /// The last pose published was a coasted one.
    coasting: bool,
    /// The IMU instant the filter started at, and whether it has been flown since.
    started_ns: Option<u64>,
    ready: bool,
    pub counts: FuserCounts,
}

/// Largest upward disturbance passed to the controllers, m/s².
pub const MAX_UPWARD: f64 = 0.2;

/// An IMU silent this long before a pose's capture is not there: the pose is flown alone, ns.
pub const IMU_STALE_NS: u64 = 100_000_000;

/// Time constant of the gyro's low-pass for the controllers' rates, s (a 160 Hz vibration is
/// cut tenfold, a 10 ms lag).
pub const RATE_LOWPASS_S: f64 = 0.01;

impl Fuser {
    /// A fuser of `cfg` under gravity `g`.
    pub fn new(cfg: FuserConfig, g: f64) -> Self {
        Self {
            f: Fusion::new(cfg.filter, g),
            cfg,
            latency_ns: None,
            last_out_ns: None,
            last_trace: Trace::default(),
            newest_imu: None,
            gyro_lp: None,
            applied_at_ns: None,
            coasting: false,
            started_ns: None,
            ready: false,
            counts: FuserCounts::default(),
        }
    }

    /// The filter.
    pub fn filter(&self) -> &Fusion {
        &self.f
    }

    /// How far ahead of the newest IMU sample the controllers' state is predicted, ns: the
    /// measured estimate → transmitted latency (none measured yet: 0) plus the output's
    /// period, at most 200 ms.
    pub fn lead_ns(&self) -> u64 {
        ((self.latency_ns.unwrap_or(0.0) + self.cfg.output_period_ns as f64) as u64)
            .min(200_000_000)
    }

    /// Takes what the transmitter sent (`transmitted`): its u1 = T/m is the applied thrust of
    /// the disturbance estimate (its forces are the sim link's business, zero there), its
    /// estimated → transmitted stage the lead's running mean.
    pub fn on_transmitted(&mut self, a: &Actuation) {
        if a.armed == 1 && a.trace.transmitted_ns > 0 && a.u[0].is_finite() {
            self.f.on_thrust(a.trace.transmitted_ns, a.u[0]);
        }
        if let Some(d) = dualcam_ipc::stage(a.trace.estimated_ns, a.trace.transmitted_ns) {
            let d = d as f64;
            self.latency_ns = Some(self.latency_ns.map_or(d, |l| l + (d - l) * 0.05));
        }
    }

    /// Takes an IMU sample (refused ones are counted by the filter).
    pub fn on_imu(&mut self, imu: &Imu) {
        let s = ImuSample {
            t_ns: imu.stamp_ns,
            gyro: Vector3::from(imu.gyro),
            accel: Vector3::from(imu.accel),
        };
        if self.f.on_imu(&s).is_ok() {
            let dt = self
                .newest_imu
                .map_or(0.0, |n| (imu.stamp_ns - n.stamp_ns) as f64 * 1e-9);
            let k = (dt / RATE_LOWPASS_S).min(1.0);
            self.gyro_lp = Some(match self.gyro_lp {
                Some(lp) => lp + (s.gyro - lp) * k,
                None => s.gyro,
            });
            self.newest_imu = Some(*imu);
        }
    }

    /// The applied thrust per mass (T/m) from `t_ns` on.
    pub fn on_thrust(&mut self, t_ns: u64, u1: f64) {
        self.f.on_thrust(t_ns, u1);
    }

    /// Takes a camera pose; returns the fused pose to publish for it. Without an IMU (none
    /// yet, or none for [`IMU_STALE_NS`] before the pose's capture) the camera pose itself: a
    /// set with no IMU flies on vision as it always did.
    pub fn on_pose(&mut self, pose: &PoseEstimate) -> PoseEstimate {
        let imu_live = self
            .newest_imu
            .is_some_and(|i| pose.trace.capture_ns <= i.stamp_ns + IMU_STALE_NS);
        if !imu_live {
            self.counts.vision_only += 1;
            self.coasting = false;
            return *pose;
        }
        let finite = pose
            .rotation
            .iter()
            .chain(&pose.position)
            .all(|v| v.is_finite());
        if pose.valid == 1 && finite {
            let (ps, rs) = if pose.fallback == 1 {
                self.cfg.fallback_std
            } else {
                self.cfg.paired_std
            };
            // a poorer fit is trusted less (quality 1: the nominal; 0.5: twice the spread)
            let k = 1.0 / f64::from(pose.quality).clamp(0.25, 1.0);
            let r = Matrix3::from_row_slice(&pose.rotation);
            // at most 20 iterations to the nearest rotation (an unbounded search would not end
            // on a malformed matrix)
            let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_eps(
                &r,
                1e-9,
                20,
                Rotation3::identity(),
            ));
            let m = PoseMeasurement::pose(
                pose.trace.capture_ns,
                Vector3::from(pose.position),
                q,
                ps * k,
                rs * k,
            );
            if matches!(
                self.f.on_pose(&m),
                Outcome::Applied | Outcome::Initialised | Outcome::Reset
            ) {
                self.applied_at_ns = self.newest_imu.map(|i| i.stamp_ns.max(m.t_ns));
                if self.started_ns.is_none() {
                    self.started_ns = self.applied_at_ns;
                }
                let age = self
                    .newest_imu
                    .map_or(0.0, |i| i.stamp_ns.saturating_sub(m.t_ns) as f64 / 1e6);
                let n = (self.counts.filter.applied + self.counts.filter.initialised + 1) as f64;
                let c = &mut self.counts;
                c.applied_age_ms_mean += (age - c.applied_age_ms_mean) / n;
                c.applied_age_ms_max = c.applied_age_ms_max.max(age);
            }
        }
        self.last_trace = pose.trace;
        self.counts.filter = self.f.counters;
        if !self.is_ready() {
            self.counts.warming_up += 1;
            self.coasting = false;
            return *pose;
        }
        let out = self.make(pose.trace, pose.quality, pose.fallback, pose.sim_time_ns);
        self.finish(out, false)
    }

    /// Whether the filter's state is flown: warmed up and converged once (then for good: a
    /// coast's growing covariance is bounded by `max_std`, not by this).
    fn is_ready(&mut self) -> bool {
        if self.ready {
            return true;
        }
        let (Some(start), Some(imu)) = (self.started_ns, self.newest_imu) else {
            return false;
        };
        let std = self.f.std_now().unwrap_or([f64::INFINITY; 15]);
        self.ready = imu.stamp_ns.saturating_sub(start) >= self.cfg.warm_up_ns
            && std[3].max(std[4]).max(std[5]) <= self.cfg.ready_velocity_std;
        self.ready
    }

    /// A coasted pose when one is due: none published for 1.5 frame periods of IMU time since
    /// the last camera pose, then one a frame period.
    pub fn coast(&mut self) -> Option<PoseEstimate> {
        let newest = self.newest_imu?;
        if !self.f.initialised() || !self.ready {
            return None;
        }
        let last = self.last_out_ns?;
        // the first a period and a half after the last camera pose (which may just be late),
        // then one a period
        let wait = if self.coasting {
            self.cfg.period_ns
        } else {
            self.cfg.period_ns * 3 / 2
        };
        if newest.stamp_ns < last + wait {
            return None;
        }
        let out = self.make(self.last_trace, 0.0, 0, newest.sim_time_ns);
        Some(self.finish(out, true))
    }

    fn finish(&mut self, out: PoseEstimate, coasted: bool) -> PoseEstimate {
        self.coasting = coasted;
        self.counts.published += 1;
        if out.valid == 1 {
            self.counts.valid += 1;
            self.counts.coasted += u64::from(coasted);
        }
        if let Some(imu) = self.newest_imu {
            self.last_out_ns = Some(imu.stamp_ns);
        }
        self.counts.filter = self.f.counters;
        out
    }

    /// The state predicted to the newest IMU sample plus the lead, as a pose; invalid (every
    /// number zero) when the filter has not started, the coast is too long, or the covariance
    /// too large.
    fn make(&mut self, camera: Trace, quality: f32, fallback: u8, sim_ns: u64) -> PoseEstimate {
        let mut out = PoseEstimate {
            trace: camera,
            sim_time_ns: sim_ns,
            method: PoseMethod::Fused as u8,
            fallback,
            ..PoseEstimate::default()
        };
        let (Some(imu), Some(last_meas), Some(applied)) = (
            self.newest_imu,
            self.f.last_measurement_ns(),
            self.applied_at_ns,
        ) else {
            return out;
        };
        out.trace.capture_ns = imu.stamp_ns;
        let std = self.f.std_now().unwrap_or([f64::INFINITY; 15]);
        let pos_std = std[0].max(std[1]).max(std[2]);
        out.vision_age_ms = (imu.stamp_ns.saturating_sub(last_meas) as f64 / 1e6) as f32;
        if imu.stamp_ns.saturating_sub(applied) > self.cfg.coast_ns {
            self.counts.coast_expired += 1;
            return out;
        }
        if pos_std.is_nan() || pos_std > self.cfg.max_std {
            self.counts.covariance_too_large += 1;
            return out;
        }
        let Some(nav) = self.f.predict(imu.stamp_ns + self.lead_ns()) else {
            return out;
        };
        fill(
            &mut out,
            &nav,
            &self.gyro_lp.unwrap_or(Vector3::from(imu.gyro)),
        );
        if !out.position.iter().all(|v| v.is_finite()) {
            return PoseEstimate {
                trace: out.trace,
                method: out.method,
                ..PoseEstimate::default()
            };
        }
        out.valid = 1;
        out.quality = quality;
        let d = self.f.disturbance();
        // nothing in the air pushes a quadrotor up but a little: an upward "disturbance" is
        // the ground's support (on the stand, at touch-down), and feeding it forward would
        // hold the vehicle down; so the vertical part is bounded above
        out.disturbance = [d.x, d.y, d.z.min(MAX_UPWARD)];
        out.position_std = [std[0] as f32, std[1] as f32, std[2] as f32];
        out
    }

    /// The fused state at the newest IMU sample (for the `fused` topic).
    pub fn state(&mut self) -> Option<FusedState> {
        let imu = self.newest_imu?;
        let nav = self.f.now()?;
        let std = self.f.std_now()?;
        let r = nav.q.to_rotation_matrix().into_inner();
        let (yaw, pitch, roll) = yaw_pitch_roll(&r);
        let d = self.f.disturbance();
        let mut s = FusedState {
            stamp_ns: nav.t_ns,
            sim_time_ns: imu.sim_time_ns,
            position: nav.p.into(),
            velocity: nav.v.into(),
            yaw_pitch_roll: [yaw, pitch, roll],
            body_rates: (Vector3::from(imu.gyro) - nav.bg).into(),
            gyro_bias: nav.bg.into(),
            accel_bias: nav.ba.into(),
            disturbance: [d.x, d.y, d.z],
            initialised: 1,
            vision_age_ms: self
                .f
                .last_measurement_ns()
                .map_or(0.0, |m| (nav.t_ns.saturating_sub(m) as f64 / 1e6) as f32),
            ..FusedState::default()
        };
        for (o, v) in s.std.iter_mut().zip(std) {
            *o = v as f32;
        }
        Some(s)
    }
}

/// A pose's numbers from the filter's state.
fn fill(out: &mut PoseEstimate, nav: &Nav, gyro: &Vector3<f64>) {
    let r = nav.q.to_rotation_matrix().into_inner();
    for i in 0..3 {
        for j in 0..3 {
            out.rotation[3 * i + j] = r[(i, j)];
        }
    }
    let (yaw, pitch, roll) = yaw_pitch_roll(&r);
    out.yaw_pitch_roll = [yaw, pitch, roll];
    out.position = nav.p.into();
    out.velocity = nav.v.into();
    let w = gyro - nav.bg;
    out.angular_velocity = euler_rates(roll, pitch, &w).into();
}

#[cfg(test)]
mod tests {
    use super::*;

    fn imu(t_ms: u64) -> Imu {
        Imu {
            stamp_ns: 1_000_000_000 + t_ms * 1_000_000,
            accel: [0.0, 0.0, 9.81],
            ..Imu::default()
        }
    }

    fn pose(seq: u64, t_ms: u64, valid: bool) -> PoseEstimate {
        PoseEstimate {
            trace: Trace::new(seq, 1_000_000_000 + t_ms * 1_000_000),
            valid: u8::from(valid),
            quality: 1.0,
            rotation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            position: if valid { [0.1, 0.2, 1.2] } else { [0.0; 3] },
            ..PoseEstimate::default()
        }
    }

    /// Flown from the first pose on (no warm-up).
    fn at_once() -> FuserConfig {
        FuserConfig {
            warm_up_ns: 0,
            ready_velocity_std: 10.0,
            ..FuserConfig::default()
        }
    }

    #[test]
    fn the_camera_poses_fly_until_the_filter_has_warmed_up_and_converged() {
        let mut f = Fuser::new(FuserConfig::default(), 9.81);
        let mut fused_from = None;
        for t in 0..6000u64 {
            f.on_imu(&imu(t));
            if t % 33 == 20 && t > 40 {
                let p = f.on_pose(&pose(t, t - 20, true));
                if p.method == PoseMethod::Fused as u8 {
                    fused_from.get_or_insert(t);
                } else {
                    assert!(fused_from.is_none(), "once ready, always fused");
                    assert_eq!(
                        p.trace.capture_ns,
                        imu(t - 20).stamp_ns,
                        "the camera's pose"
                    );
                }
            }
        }
        let from = fused_from.expect("fused once warmed up");
        assert!((1000..2500).contains(&from), "fused from {from} ms");
        assert!(f.counts.warming_up > 25);
    }

    #[test]
    fn through_a_vision_gap_it_coasts_then_gives_up_and_its_stamps_are_the_imus() {
        let mut f = Fuser::new(at_once(), 9.81);
        let mut out = Vec::new();
        let mut seq = 0;
        for t in 0..3000u64 {
            f.on_imu(&imu(t));
            // poses every 33 ms, 20 ms late, but none from 1 s to 2.6 s
            if t % 33 == 20 && !(1000..2600).contains(&t) && t > 40 {
                seq += 1;
                out.push((t, false, f.on_pose(&pose(seq, t - 20, true))));
            }
            if let Some(p) = f.coast() {
                out.push((t, true, p));
            }
        }
        let coasted: Vec<_> = out.iter().filter(|(_, c, _)| *c).collect();
        let valid_coasted = coasted.iter().filter(|(_, _, p)| p.valid == 1).count();
        // 1 s without a pose at a 33 ms period: about 30 coasted poses flown, then invalid
        assert!((27..=32).contains(&valid_coasted), "{valid_coasted}");
        assert!(coasted.iter().any(|(t, _, p)| p.valid == 0 && *t > 2000));
        for (t, _, p) in &out {
            assert_eq!(p.method, PoseMethod::Fused as u8);
            if p.valid == 1 {
                assert_eq!(p.trace.capture_ns, imu(*t).stamp_ns, "the IMU's stamp");
                let e = (Vector3::from(p.position) - Vector3::new(0.1, 0.2, 1.2)).norm();
                assert!(e < 0.02, "at {t} ms: {e} m");
            } else {
                assert_eq!(p.position, [0.0; 3], "an invalid pose's numbers are zero");
            }
        }
        // vision back: valid at once
        let last = out.last().unwrap();
        assert_eq!(last.2.valid, 1);
        assert!(f.counts.coast_expired > 0);
        assert_eq!(f.counts.filter.rejected(), 0, "{:?}", f.counts.filter);
        let s = f.state().unwrap();
        assert_eq!(s.initialised, 1);
        assert!(s.std.iter().all(|v| v.is_finite() && *v > 0.0));
    }

    #[test]
    fn what_the_transmitter_sent_gives_the_lead_and_the_thrust() {
        let mut f = Fuser::new(
            FuserConfig {
                output_period_ns: 4_000_000,
                ..at_once()
            },
            9.81,
        );
        assert_eq!(f.lead_ns(), 4_000_000, "the output's period alone");
        let sent = |t_ms: u64, u1: f64| Actuation {
            trace: Trace {
                estimated_ns: 1_000_000_000 + t_ms * 1_000_000,
                transmitted_ns: 1_000_000_000 + t_ms * 1_000_000 + 500_000,
                ..Trace::default()
            },
            armed: 1,
            u: [u1, 0.0, 0.0, 0.0],
            ..Actuation::default()
        };
        // level, at rest, the accelerometer feeling g; a thrust of g - 0.5 says the rest is
        // pushed up: a disturbance of +0.5 m/s² (the stand's support)
        for t in 0..2000u64 {
            f.on_transmitted(&sent(t, 9.31));
            f.on_imu(&imu(t));
            if t % 33 == 20 {
                f.on_pose(&pose(t, t - 20, true));
            }
        }
        assert_eq!(
            f.lead_ns(),
            4_500_000,
            "0.5 ms estimate → transmitted and the period"
        );
        assert!(
            (f.filter().disturbance().z - 0.5).abs() < 0.05,
            "{}",
            f.filter().disturbance()
        );
        let p = f.on_pose(&pose(99, 1990, true));
        assert_eq!(p.disturbance[2], MAX_UPWARD, "bounded upward");
    }

    #[test]
    fn a_malformed_pose_is_no_measurement() {
        let mut f = Fuser::new(at_once(), 9.81);
        for t in 0..100 {
            f.on_imu(&imu(t));
        }
        let mut bad = pose(1, 90, true);
        bad.rotation = [f64::NAN; 9];
        f.on_pose(&bad);
        bad.rotation = [1e300; 9];
        bad.position = [f64::INFINITY, 0.0, 0.0];
        f.on_pose(&bad);
        assert!(!f.filter().initialised(), "{:?}", f.counts);
        // a matrix that is no rotation is taken as its nearest one
        let mut skew = pose(2, 95, true);
        skew.rotation = [2.0, 0.1, 0.0, 0.0, 0.5, 0.0, 0.3, 0.0, 1.0];
        let out = f.on_pose(&skew);
        assert!(out.rotation.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn without_an_imu_the_camera_poses_fly_as_they_are() {
        let mut f = Fuser::new(at_once(), 9.81);
        let p = pose(1, 10, true);
        assert_eq!(f.on_pose(&p), p, "no IMU at all");
        for t in 0..50 {
            f.on_imu(&imu(t));
        }
        let late = pose(2, 400, true);
        assert_eq!(f.on_pose(&late), late, "the IMU silent for 350 ms");
        assert_eq!(f.counts.vision_only, 2);
        assert!(f.coast().is_none());
        let fused = f.on_pose(&pose(3, 45, true));
        assert_eq!(fused.method, PoseMethod::Fused as u8);
    }

    #[test]
    fn a_stalled_cameras_backlog_is_never_flown_as_current() {
        let mut f = Fuser::new(at_once(), 9.81);
        for t in 0..200u64 {
            f.on_imu(&imu(t));
            if t % 33 == 0 && t > 0 {
                f.on_pose(&pose(t, t, true));
            }
        }
        // the camera stalls for 0.5 s, then delivers its frames of then: each older than the
        // history, refused; the pose published is the prediction at the IMU's instant
        for t in 200..700u64 {
            f.on_imu(&imu(t));
        }
        let before = f.counts.filter.rejected_too_old;
        let p = f.on_pose(&pose(999, 210, true));
        assert_eq!(f.counts.filter.rejected_too_old, before + 1);
        assert_eq!(p.trace.capture_ns, imu(699).stamp_ns);
        assert_eq!(p.vision_age_ms.round(), (699.0f32 - 198.0).round());
    }
}
