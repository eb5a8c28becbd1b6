//! The estimator process: both cameras' blob lists in, `PoseEstimate`s out.
//!
//! **Pairing.** In simulation both cameras are triggered together, so their lists carry the
//! same seq and are paired by seq. With real cameras (`--pairing capture`) a ground list is
//! paired with the on-board list of nearest capture time within `--tolerance-ms`, or with
//! none. Ground lists wait for their partners in a queue (at most [`MAX_WAITING`]), each at
//! most `--pair-timeout-ms`, and leave it in seq order: one whose partner came is estimated
//! from both cameras; one the on-board stream has passed (its partner was lost), one that
//! timed out, one whose partner lacks the ground blob (the ground camera out of the on-board
//! camera's view: the two-camera methods need that blob), or any while the on-board stream
//! is *stale* (nothing for `--stale-ms`) is estimated from the ground camera alone (the linear method refined on the ground camera's
//! residuals) and flagged `fallback`; the heartbeat counts it. A ground branch running a few
//! frames ahead of the on-board one (after a stall of one camera) therefore still pairs.
//!
//! **Validity.** Missing blobs, a degenerate geometry or non-finite input give an estimate
//! with `valid = 0` and every number zero, never garbage (every pose passes
//! [`crate::accept`]: finite, and within [`crate::MAX_RMS_PX`] RMS of the ground camera's blobs).
//! `quality` is 1 − RMS reprojection / MAX_RMS_PX.
//!
//! **Velocity.** An α–β filter per position axis and per Euler angle (α = 0.5, β = 0.15, the
//! filter the controllers were tuned with in the simulator): the steady-state Kalman filter
//! of a constant-velocity model, cheap, with no matrix to tune, and it bridges a missed
//! frame by prediction. It restarts after a gap of half a second or an invalid estimate.

use std::collections::VecDeque;
use std::time::Duration;

use dualcam_ipc::{
    Actuation, BLOB_OCCLUDED, BlobList, CameraId, FusedState, Imu, PoseEstimate, PoseMethod,
    RoverState, names,
};
use dualcam_model::filter::AlphaBeta;
use dualcam_model::rig::RigArg;
use dualcam_rover::{InRover, Motion, Relative};
use dualcam_runtime::args::finite_in;
use dualcam_runtime::latency::{StageTimer, StageTimes};
use dualcam_runtime::{ActorSpec, Event, Exit, Flow, LoopCtx, Qos, Service, now_ns};
use nalgebra::Vector3;
use serde::Serialize;

use crate::fused::{Fuser, FuserConfig, FuserCounts};
use crate::joint::{self, Weights};
use crate::{MAX_RMS_PX, Method, Obs, Observations, Pose, Setup, accept, estimate};

/// How lists are paired.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Pairing {
    /// Same seq (simulation: one trigger).
    Seq,
    /// Nearest capture time within the tolerance (real cameras).
    Capture,
}

/// Arguments of `dualcam-estimator`.
#[derive(Debug, Clone, clap::Args)]
pub struct EstimatorArgs {
    #[command(flatten)]
    pub rig: RigArg,
    /// The method for paired lists.
    #[arg(long, value_enum, default_value = "two-camera")]
    pub method: Method,
    #[arg(long, value_enum, default_value = "seq")]
    pub pairing: Pairing,
    /// Capture-time tolerance for --pairing capture, ms (0.001 to 10000).
    #[arg(long, default_value_t = 8.0, value_parser = finite_in(0.001, 10_000.0))]
    pub tolerance_ms: f64,
    /// Longest wait of a ground list for its partner, ms (0.001 to 10000).
    #[arg(long, default_value_t = 15.0, value_parser = finite_in(0.001, 10_000.0))]
    pub pair_timeout_ms: f64,
    /// The on-board stream is stale after this long without a list, ms (0.001 to 10000).
    #[arg(long, default_value_t = 100.0, value_parser = finite_in(0.001, 10_000.0))]
    pub stale_ms: f64,
    /// Fuse the IMU (`imu`) with the cameras' poses (see `fused.rs`): the poses published are
    /// the filter's state predicted to the command's instant, and the vehicle coasts on the
    /// prediction through a vision gap. Time is then the IMU's stamps.
    #[arg(long)]
    pub fuse: bool,
    /// With --fuse: the longest flight on the prediction alone, s (0 to 10), counted from the
    /// newest camera pose applied: 1.5 s flies through a 1 s camera loss, whose first fresh
    /// frame comes a catch-up and a delivery after the camera is back.
    #[arg(long, default_value_t = 1.5, value_parser = finite_in(0.0, 10.0))]
    pub coast_s: f64,
    /// With --fuse: the largest position standard deviation flown on, m (0.001 to 10).
    #[arg(long, default_value_t = 0.15, value_parser = finite_in(0.001, 10.0))]
    pub max_std_m: f64,
    /// With --fuse: the cameras' frame rate, Hz (coasted poses come at it).
    #[arg(long, default_value_t = 30.0, value_parser = finite_in(1.0, 1000.0))]
    pub frame_rate: f64,
    /// With --fuse: the output's frame period, ms, added to the measured estimate →
    /// transmitted latency to give the lead (the plant takes rotor forces at its 240 Hz tick).
    #[arg(long, default_value_t = 4.2, value_parser = finite_in(0.0, 1000.0))]
    pub output_period_ms: f64,
}

/// What the estimator did, printed as one JSON line at the end.
#[derive(Debug, Default, Clone, Serialize)]
pub struct EstimatorSummary {
    pub published: u64,
    pub valid: u64,
    pub invalid: u64,
    pub paired: u64,
    pub fallback: u64,
    /// Blobs left out because their tracker flagged them as partly occluded.
    pub occluded_skipped: u64,
    /// Ground lists of a camera on a pan/tilt head whose angles were not known (the head
    /// lost, or not answering yet): no pose is made from them.
    pub head_unknown: u64,
    /// The robot's states taken (its odometry), and those refused (a field not finite).
    #[serde(skip_serializing_if = "is_zero")]
    pub rover_states: u64,
    #[serde(skip_serializing_if = "is_zero")]
    pub rover_refused: u64,
    pub estimate_us_max: f64,
    /// The fusing estimator's counts (with --fuse).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fusion: Option<FuserCounts>,
    /// The fusing step's own time per camera pose (compute; wake is unused), with --fuse.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fusion_times: Option<StageTimes>,
    /// The lead the fused poses were predicted by at the end, ms.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lead_ms: Option<f64>,
    /// Wake: from the ground list's tracked stamp (the pairing wait included) to the start
    /// of the estimate; compute: to the pose's publish.
    pub times: StageTimes,
}

fn is_zero(v: &u64) -> bool {
    *v == 0
}

/// Blob list → observations of one camera. Blobs the tracker flagged as partly occluded
/// ([`BLOB_OCCLUDED`]) are left out: their centroids are not the discs' centres.
pub fn observations_of(list: &BlobList) -> Vec<Obs> {
    list.blobs()
        .iter()
        .filter(|b| b.class < 6 && b.flags & BLOB_OCCLUDED == 0)
        .map(|b| Obs {
            number: b.class + 1,
            u: f64::from(b.u),
            v: f64::from(b.v),
            area: f64::from(b.area),
        })
        .collect()
}

/// Ground lists that may wait for their partners at once (at 400 Hz, 20 ms of a stalled
/// on-board branch).
pub const MAX_WAITING: usize = 8;

/// The pure part of the estimator: pairing, the estimate, the filters.
pub struct Estimator {
    setup: Setup,
    method: Method,
    pairing: Pairing,
    tolerance_ns: u64,
    pair_timeout_ns: u64,
    stale_ns: u64,
    onboard: VecDeque<(BlobList, u64)>,
    /// Ground lists waiting for their partners, oldest first, with when they came.
    waiting: VecDeque<(BlobList, u64)>,
    last_onboard_ns: Option<u64>,
    /// When the first ground list came (an on-board stream never seen is stale only once
    /// `stale_ns` has passed since).
    first_ground_ns: Option<u64>,
    /// The newest on-board list's trace (to tell when a ground list's partner was lost).
    newest_onboard: Option<dualcam_ipc::Trace>,
    filters: Option<([AlphaBeta; 3], [AlphaBeta; 3], u64)>,
    /// The ground camera at home (the rig's pose; a head turns it per list).
    ground_home: dualcam_model::camera::Rigid,
    /// Counters.
    pub summary: EstimatorSummary,
}

impl Estimator {
    /// An estimator.
    pub fn new(
        setup: Setup,
        method: Method,
        pairing: Pairing,
        tolerance: Duration,
        pair_timeout: Duration,
        stale: Duration,
    ) -> Self {
        Self {
            ground_home: setup.rig.ground_in_world,
            setup,
            method,
            pairing,
            tolerance_ns: tolerance.as_nanos() as u64,
            pair_timeout_ns: pair_timeout.as_nanos() as u64,
            stale_ns: stale.as_nanos() as u64,
            onboard: VecDeque::with_capacity(16),
            waiting: VecDeque::with_capacity(MAX_WAITING),
            last_onboard_ns: None,
            first_ground_ns: None,
            newest_onboard: None,
            filters: None,
            summary: EstimatorSummary::default(),
        }
    }

    fn partner(&mut self, g: &BlobList) -> Option<BlobList> {
        let idx = match self.pairing {
            Pairing::Seq => self
                .onboard
                .iter()
                .position(|(o, _)| o.trace.seq == g.trace.seq),
            Pairing::Capture => self
                .onboard
                .iter()
                .enumerate()
                .filter(|(_, (o, _))| {
                    o.trace.capture_ns.abs_diff(g.trace.capture_ns) <= self.tolerance_ns
                })
                .min_by_key(|(_, (o, _))| o.trace.capture_ns.abs_diff(g.trace.capture_ns))
                .map(|(i, _)| i),
        }?;
        self.onboard.remove(idx).map(|(o, _)| o)
    }

    /// Nothing from the on-board stream for `stale_ns`: since its last list, or, when none
    /// came yet, since the first ground list (at start-up the first pair is waited for, so
    /// that which camera's first list comes first does not decide the first pose).
    fn onboard_stale(&self, now: u64) -> bool {
        match self.last_onboard_ns.or(self.first_ground_ns) {
            Some(t) => now.saturating_sub(t) > self.stale_ns,
            None => true,
        }
    }

    /// Whether the on-board stream has passed `g`: its partner can no longer come (both
    /// streams arrive in order).
    fn passed(&self, g: &BlobList) -> bool {
        self.newest_onboard.is_some_and(|o| match self.pairing {
            Pairing::Seq => o.seq > g.trace.seq,
            Pairing::Capture => o.capture_ns > g.trace.capture_ns + self.tolerance_ns,
        })
    }

    /// Estimates the waiting ground lists that are due, in order, into `out`: paired when
    /// the partner is here; alone when the on-board stream passed it, it waited longer than
    /// the pair timeout, or the on-board stream is stale. Stops at the first still waiting.
    fn resolve(&mut self, now: u64, out: &mut Vec<PoseEstimate>) {
        while let Some(&(g, since)) = self.waiting.front() {
            if let Some(o) = self.partner(&g) {
                self.waiting.pop_front();
                out.push(self.make(&g, Some(&o)));
            } else if self.passed(&g)
                || now.saturating_sub(since) >= self.pair_timeout_ns
                || self.onboard_stale(now)
            {
                self.waiting.pop_front();
                out.push(self.make(&g, None));
            } else {
                break;
            }
        }
    }

    /// Takes an on-board list; returns the estimates it completes or makes due.
    pub fn on_onboard(&mut self, list: &BlobList, now: u64) -> Vec<PoseEstimate> {
        let mut out = Vec::new();
        if list.camera != CameraId::Onboard as u8 {
            return out;
        }
        self.last_onboard_ns = Some(now);
        self.newest_onboard = Some(list.trace);
        self.onboard.push_back((*list, now));
        while self.onboard.len() > 8 {
            self.onboard.pop_front();
        }
        self.resolve(now, &mut out);
        out
    }

    /// Takes a ground list; returns the estimates now due (this one when its partner is
    /// here or the on-board stream is stale, and any older ones it makes due).
    pub fn on_ground(&mut self, list: &BlobList, now: u64) -> Vec<PoseEstimate> {
        let mut out = Vec::new();
        if list.camera != CameraId::Ground as u8 {
            return out;
        }
        if self.waiting.len() == MAX_WAITING
            && let Some((old, _)) = self.waiting.pop_front()
        {
            out.push(self.make(&old, None));
        }
        self.first_ground_ns.get_or_insert(now);
        self.waiting.push_back((*list, now));
        self.resolve(now, &mut out);
        out
    }

    /// Expires the ground lists that waited too long.
    pub fn on_tick(&mut self, now: u64) -> Vec<PoseEstimate> {
        let mut out = Vec::new();
        self.resolve(now, &mut out);
        out
    }

    fn make(&mut self, ground: &BlobList, onboard: Option<&BlobList>) -> PoseEstimate {
        let t0 = now_ns();
        let flagged = |l: &BlobList| {
            l.blobs()
                .iter()
                .filter(|b| b.flags & BLOB_OCCLUDED != 0)
                .count() as u64
        };
        self.summary.occluded_skipped += flagged(ground) + onboard.map_or(0, flagged);
        let obs = Observations {
            ground: observations_of(ground),
            onboard: onboard.map(observations_of).unwrap_or_default(),
            stereo: Vec::new(),
        };
        let trace = onboard
            .and_then(|o| ground.trace.merge(&o.trace))
            .unwrap_or(ground.trace);
        // a partner without the ground blob (the ground camera out of the on-board camera's
        // view) says nothing the two-camera methods can use: the ground camera alone
        let onboard = onboard.filter(|o| {
            !matches!(self.method, Method::TwoCamera | Method::Joint)
                || o.blobs()
                    .iter()
                    .any(|b| b.class == 1 && b.flags & BLOB_OCCLUDED == 0)
        });
        // a ground camera on a head: pointed where the head measured it at this capture
        let head_known = self.setup.rig.head.is_none() || ground.head.known();
        if self.setup.rig.head.is_some() && head_known {
            self.setup.rig.ground_in_world = dualcam_model::head::turned(
                &self.ground_home,
                ground.head.pan_deg,
                ground.head.tilt_deg,
            );
        }
        let rig = &self.setup.rig;
        // a camera pointed nowhere known gives no pose: nothing is estimated
        let unknown = || Err(crate::EstimateError::HeadUnknown);
        let (method, result) = match onboard {
            Some(_) => {
                self.summary.paired += 1;
                let r = if !head_known {
                    unknown()
                } else if self.method == Method::Joint {
                    joint::estimate_with(&obs, rig, &Weights::TRACKER)
                } else {
                    estimate(self.method, &obs, &self.setup)
                };
                (self.method.wire(), r)
            }
            None => {
                self.summary.fallback += 1;
                let r = if head_known {
                    joint::ground_only(&obs, rig, &Weights::TRACKER)
                } else {
                    unknown()
                };
                (PoseMethod::Linear, r)
            }
        };
        if !head_known {
            self.summary.head_unknown += 1;
        }
        // every path passes the same check, which also gives the quality's residual
        let result = result
            .and_then(|p| accept(&obs, rig, p))
            .map_err(|e| e.named(&rig.layout));
        let mut est = PoseEstimate {
            trace,
            sim_time_ns: ground.sim_time_ns,
            method: method as u8,
            fallback: u8::from(onboard.is_none()),
            ..PoseEstimate::default()
        };
        match result {
            Ok((pose, rms)) => {
                self.summary.valid += 1;
                est.valid = 1;
                est.quality = (1.0 - rms / MAX_RMS_PX).clamp(0.0, 1.0) as f32;
                self.fill(&mut est, &pose, ground.trace.capture_ns);
            }
            Err(e) => {
                self.summary.invalid += 1;
                self.filters = None;
                tracing::debug!(seq = ground.trace.seq, "invalid estimate: {e}");
            }
        }
        est.trace.estimated_ns = now_ns();
        self.summary.published += 1;
        self.summary.estimate_us_max = self
            .summary
            .estimate_us_max
            .max((now_ns() - t0) as f64 / 1e3);
        est
    }

    fn fill(&mut self, est: &mut PoseEstimate, pose: &Pose, capture_ns: u64) {
        let r = pose.rotation;
        for i in 0..3 {
            for j in 0..3 {
                est.rotation[3 * i + j] = r[(i, j)];
            }
        }
        let (yaw, pitch, roll) = dualcam_model::frames::yaw_pitch_roll(&r);
        est.yaw_pitch_roll = [yaw, pitch, roll];
        est.position = [pose.position.x, pose.position.y, pose.position.z];
        let fresh = || {
            (
                [
                    AlphaBeta::new(0.5, 0.15),
                    AlphaBeta::new(0.5, 0.15),
                    AlphaBeta::new(0.5, 0.15),
                ],
                [
                    AlphaBeta::new(0.5, 0.15).angular(),
                    AlphaBeta::new(0.5, 0.15).angular(),
                    AlphaBeta::new(0.5, 0.15).angular(),
                ],
                capture_ns,
            )
        };
        let filters = self.filters.get_or_insert_with(fresh);
        let dt = capture_ns.saturating_sub(filters.2) as f64 * 1e-9;
        if dt > 0.5 {
            *filters = fresh();
        }
        let dt = capture_ns.saturating_sub(filters.2) as f64 * 1e-9;
        filters.2 = capture_ns;
        for k in 0..3 {
            let (_, v) = filters.0[k].update(est.position[k], dt);
            est.velocity[k] = v;
        }
        // Euler rates in (roll, pitch, yaw) order
        for (k, a) in [roll, pitch, yaw].into_iter().enumerate() {
            let (_, w) = filters.1[k].update(a, dt);
            est.angular_velocity[k] = w;
        }
    }
}

dualcam_runtime::ports! {
    /// The estimator's ports.
    pub struct EstimatorPorts(a: EstimatorArgs) {
        inputs EstimatorInput {
            /// The ground camera's blobs; a gap of 100 ms is a miss.
            Ground => ground: BlobList = names::BLOBS_GROUND, Qos::STREAM,
                deadline Duration::from_millis(100);
            /// The on-board camera's blobs.
            Onboard => onboard: BlobList = names::BLOBS_ONBOARD, Qos::STREAM;
            /// The IMU (with --fuse).
            Imu => imu: Imu = names::IMU, Qos::IMU, when a.fuse;
            /// What the transmitter sent (with --fuse): the applied thrust and the lead.
            Transmitted => transmitted: Actuation = names::TRANSMITTED, Qos::STREAM, when a.fuse;
            /// The robot that carries the ground camera (a rig with a `[rover]`): its odometry.
            Rover => rover: RoverState = names::ROVER, Qos::STREAM, when a.rig.has_rover();
        }
        outputs {
            /// One pose per ground list (with --fuse also one per frame period while coasting).
            poses: PoseEstimate = names::POSE, Qos::STREAM;
            /// The fused state at each IMU delivery (with --fuse).
            fused: FusedState = names::FUSED, Qos::STREAM, when a.fuse;
        }
    }
}

/// The estimator process: the pure [`Estimator`] and its timer.
pub struct EstimatorService {
    est: Estimator,
    tick: Duration,
    timer: StageTimer,
    /// The fusing policy (with --fuse).
    fuser: Option<Fuser>,
    fusion_timer: StageTimer,
    /// When an IMU sample last came (wall clock).
    imu_seen_wall: Option<u64>,
    /// The newest pose made, sent or not (a standby's are suppressed until its promotion,
    /// when it is sent at once).
    last_pose: Option<PoseEstimate>,
    /// The robot carrying the ground camera (a rig with a `[rover]`).
    robot: Option<RobotView>,
}

/// The robot as the estimator knows it: its odometry, and its part of the flight in R.
/// Its poses are in R already (the cameras ride the robot); what the robot's motion adds
/// to the vehicle's acceleration in R goes into each pose's disturbance (a controller feeds
/// it forward), and the IMU's samples reach the filter with R's motion taken out.
struct RobotView {
    relative: Relative,
    /// The newest odometry (R at rest at W's origin before the first).
    odometry: Motion,
    /// The previous IMU sample's stamp, ns.
    last_imu_ns: Option<u64>,
    /// The vehicle of the newest valid pose published (what the IMU's transform takes, as
    /// the lock-step's flown estimate).
    vehicle: Option<InRover>,
}

impl RobotView {
    /// A pose's vehicle as the robot's terms take it.
    fn vehicle(p: &PoseEstimate) -> InRover {
        let [yaw, pitch, roll] = p.yaw_pitch_roll;
        InRover {
            position: Vector3::from(p.position),
            velocity: Vector3::from(p.velocity),
            attitude: dualcam_model::frames::rotation(yaw, pitch, roll),
        }
    }

    /// `p` with the robot's motion fed forward in its disturbance; a valid pose's vehicle
    /// becomes the one the IMU's transform takes.
    fn fed_forward(&mut self, mut p: PoseEstimate) -> PoseEstimate {
        if p.valid == 1 {
            let v = Self::vehicle(&p);
            let ff = self.relative.feedforward(&self.odometry, &v);
            let d = Vector3::from(p.disturbance) + ff;
            if d.iter().all(|x| x.is_finite()) {
                p.disturbance = d.into();
            }
            let finite = v.position.iter().chain(&v.velocity).all(|x| x.is_finite())
                && v.attitude.iter().all(|x| x.is_finite())
                && p.angular_velocity.iter().all(|x| x.is_finite());
            if finite {
                self.vehicle = Some(v);
            }
        }
        p
    }

    /// An IMU sample as the filter in R takes it, for the vehicle of the newest valid pose
    /// (level at R's origin before the first).
    fn imu(&mut self, s: &Imu) -> Imu {
        let dt = self
            .last_imu_ns
            .map_or(0.0, |t| s.stamp_ns.saturating_sub(t) as f64 * 1e-9);
        self.last_imu_ns = Some(s.stamp_ns);
        let vehicle = self.vehicle.unwrap_or(InRover {
            position: Vector3::zeros(),
            velocity: Vector3::zeros(),
            attitude: nalgebra::Matrix3::identity(),
        });
        let (gyro, accel) = self.relative.imu(
            &self.odometry,
            &vehicle,
            Vector3::from(s.gyro),
            Vector3::from(s.accel),
            dt,
        );
        Imu {
            gyro: gyro.into(),
            accel: accel.into(),
            ..*s
        }
    }
}

impl Service for EstimatorService {
    const BINARY: &'static str = "dualcam-estimator";
    const ABOUT: &'static str = "Estimates the quadrotor's pose from both cameras' blobs";
    type Ports = EstimatorPorts;
    type Summary = EstimatorSummary;

    fn spec(_: &EstimatorArgs) -> ActorSpec {
        ActorSpec::new("estimator", "estimator")
    }

    fn start(a: &EstimatorArgs) -> anyhow::Result<Self> {
        if matches!(a.method, Method::Stereo) {
            anyhow::bail!(
                "--method stereo needs a second ground camera, which the live set does not have; use two-camera or joint"
            );
        }
        let rig = a.rig.get();
        a.method
            .check_rig(&rig.rig)
            .map_err(|e| anyhow::anyhow!("rig {}: {e}", rig.source))?;
        let robot = rig.rover.map(|_| RobotView {
            relative: Relative::new(
                rig.vehicle,
                a.fuse
                    .then(|| FuserConfig::default().filter.disturbance_tau_s),
            ),
            odometry: Motion::default(),
            last_imu_ns: None,
            vehicle: None,
        });
        let fuser = a.fuse.then(|| {
            Fuser::new(
                FuserConfig {
                    coast_ns: (a.coast_s * 1e9) as u64,
                    max_std: a.max_std_m,
                    period_ns: (1e9 / a.frame_rate) as u64,
                    output_period_ns: (a.output_period_ms * 1e6) as u64,
                    ..FuserConfig::default()
                },
                rig.vehicle.g,
            )
        });
        Ok(Self {
            fuser,
            fusion_timer: StageTimer::default(),
            last_pose: None,
            robot,
            imu_seen_wall: None,
            est: Estimator::new(
                Setup::of_rig(rig.rig),
                a.method,
                a.pairing,
                Duration::from_secs_f64(a.tolerance_ms / 1e3),
                Duration::from_secs_f64(a.pair_timeout_ms / 1e3),
                Duration::from_secs_f64(a.stale_ms / 1e3),
            ),
            tick: Duration::from_secs_f64((a.pair_timeout_ms / 3.0).clamp(1.0, 50.0) / 1e3),
            timer: StageTimer::default(),
        })
    }

    fn tick(&self) -> Option<Duration> {
        Some(self.tick)
    }

    /// A standby promoted: the newest pose it made goes out now (the controller answers it
    /// unless the dead active had published it already), not with the next pair.
    fn promoted(&mut self, ports: &EstimatorPorts, _: &mut LoopCtx) -> anyhow::Result<()> {
        if let Some(p) = self.last_pose {
            ports.poses.send_copy(p)?;
            tracing::info!(seq = p.trace.seq, "promoted: the newest pose sent");
        }
        Ok(())
    }

    fn handle(
        &mut self,
        event: Event<EstimatorInput>,
        ports: &EstimatorPorts,
        ctx: &mut LoopCtx,
    ) -> anyhow::Result<Flow> {
        // its own timing is the wall clock's; the pairing's, fused, the IMU's stamps (so
        // that a replay gives the same poses)
        let wall = now_ns();
        if event == Event::Input(EstimatorInput::Rover) {
            if let (Some(robot), Some(port)) = (self.robot.as_mut(), ports.rover.as_ref()) {
                port.drain(|m| match Motion::from_wire(&m.odometry) {
                    Some(odo) => {
                        robot.odometry = odo;
                        self.est.summary.rover_states += 1;
                    }
                    None => self.est.summary.rover_refused += 1,
                });
            }
            return Ok(Flow::Continue);
        }
        // an IMU silent for 200 ms is not a clock (a set with --fuse and no IMU source must
        // still time its pairings out)
        let imu_live = self
            .imu_seen_wall
            .is_some_and(|t| wall.saturating_sub(t) < 200_000_000);
        let now = self
            .fuser
            .as_ref()
            .filter(|_| imu_live)
            .and_then(|f| f.filter().newest_imu().map(|s| s.t_ns))
            .unwrap_or(wall);
        if let Some(f) = self.fuser.as_mut() {
            match event {
                Event::Input(EstimatorInput::Imu) => {
                    let robot = &mut self.robot;
                    if let Some(imu) = ports.imu.as_ref()
                        && imu.drain(|s| match robot.as_mut() {
                            Some(r) => f.on_imu(&r.imu(s)),
                            None => f.on_imu(s),
                        }) > 0
                    {
                        self.imu_seen_wall = Some(wall);
                    }
                    if let (Some(out), Some(state)) = (ports.fused.as_ref(), f.state()) {
                        out.send_copy(state)?;
                    }
                    if let Some(mut p) = f.coast() {
                        if let Some(r) = self.robot.as_mut() {
                            p = r.fed_forward(p);
                        }
                        p.trace.estimated_ns = now_ns();
                        ctx.produced += 1;
                        self.last_pose = Some(p);
                        ports.poses.send_copy(p)?;
                    }
                    return Ok(Flow::Continue);
                }
                Event::Input(EstimatorInput::Transmitted) => {
                    if let Some(tx) = ports.transmitted.as_ref() {
                        tx.drain(|a| f.on_transmitted(a));
                    }
                    return Ok(Flow::Continue);
                }
                _ => {}
            }
        }
        let (est, timer) = (&mut self.est, &mut self.timer);
        let mut fuser = self.fuser.as_mut();
        let fusion_timer = &mut self.fusion_timer;
        let last_pose = &mut self.last_pose;
        let mut robot = self.robot.as_mut();
        // each pose is published the moment it is made (a pair released by an on-board list
        // does not wait for the ground lists queued behind it)
        let mut sent: Result<(), dualcam_runtime::RuntimeError> = Ok(());
        let mut publish = |poses: Vec<PoseEstimate>, ctx: &mut LoopCtx| {
            for e in poses {
                if sent.is_err() {
                    return;
                }
                // fused: the filter's pose for it, predicted to the command's instant
                let e = match fuser.as_mut() {
                    Some(f) => {
                        let t0 = now_ns();
                        let mut p = f.on_pose(&e);
                        p.trace.estimated_ns = now_ns();
                        fusion_timer.record(0, t0, p.trace.estimated_ns);
                        p
                    }
                    None => e,
                };
                let e = match robot.as_mut() {
                    Some(r) => r.fed_forward(e),
                    None => e,
                };
                if e.fallback == 1 {
                    ctx.dropped += 1;
                }
                ctx.produced += 1;
                *last_pose = Some(e);
                sent = ports.poses.send_copy(e);
                timer.record(e.trace.tracked_ns, wall, now_ns());
            }
        };
        match event {
            Event::Input(input) => {
                // on-board lists first, so a pair that arrived together is paired
                ports
                    .onboard
                    .drain(|l| publish(est.on_onboard(l, now), ctx));
                if input == EstimatorInput::Ground {
                    ports.ground.drain(|l| publish(est.on_ground(l, now), ctx));
                }
            }
            Event::Tick => publish(est.on_tick(now), ctx),
            Event::Missed(_) => {}
        }
        sent?;
        Ok(Flow::Continue)
    }

    fn finish(self, _: Exit, _: &EstimatorPorts, _: &LoopCtx) -> anyhow::Result<EstimatorSummary> {
        Ok(EstimatorSummary {
            times: self.timer.times(),
            fusion: self.fuser.as_ref().map(|f| f.counts),
            fusion_times: self.fuser.as_ref().map(|_| self.fusion_timer.times()),
            lead_ms: self.fuser.as_ref().map(|f| f.lead_ns() as f64 / 1e6),
            ..self.est.summary.clone()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::compare::{Noise, observe, path_pose};
    use dualcam_ipc::{Blob, HeadAngles, MAX_BLOBS, Trace};
    use rand::SeedableRng;

    fn lists(seq: u64, capture_ns: u64, jitter_ns: u64) -> (BlobList, BlobList) {
        let setup = Setup::default();
        let mut rng = rand::rngs::StdRng::seed_from_u64(seq);
        let mut truth = path_pose(0, 10);
        truth.position = nalgebra::Vector3::new(0.2, 0.1, 1.2);
        let obs = observe(&setup, &truth, Noise::NONE, &mut rng);
        let none = HeadAngles::default();
        (
            pack(
                CameraId::Ground,
                &obs.ground,
                Trace::new(seq, capture_ns),
                none,
            ),
            pack(
                CameraId::Onboard,
                &obs.onboard,
                Trace::new(seq, capture_ns + jitter_ns),
                none,
            ),
        )
    }

    /// A camera's blob list of what it saw.
    fn pack(camera: CameraId, seen: &[Obs], trace: Trace, head: HeadAngles) -> BlobList {
        let mut blobs = [Blob::default(); MAX_BLOBS];
        for (b, o) in blobs.iter_mut().zip(seen) {
            *b = Blob {
                class: o.number - 1,
                u: o.u as f32,
                v: o.v as f32,
                area: o.area.round() as u32,
                bbox: [0; 4],
                flags: 0,
            };
        }
        BlobList {
            camera: camera as u8,
            count: seen.len() as u8,
            trace,
            sim_time_ns: 0,
            head,
            blobs,
        }
    }

    #[test]
    fn on_a_robot_the_imu_is_taken_for_the_newest_valid_pose_and_poses_carry_the_feed_forward() {
        let mut r = RobotView {
            relative: Relative::new(dualcam_model::vehicle::QuadParams::PAPER, None),
            // the robot turning at 0.5 rad/s and braking
            odometry: Motion {
                velocity: Vector3::new(0.4, 0.0, 0.0),
                acceleration: Vector3::new(-0.3, 0.0, 0.0),
                yaw_rate: 0.5,
                ..Motion::default()
            },
            last_imu_ns: None,
            vehicle: None,
        };
        let mut valid = PoseEstimate {
            valid: 1,
            position: [0.5, 0.0, 1.0],
            ..PoseEstimate::default()
        };
        valid.yaw_pitch_roll = [0.0; 3];
        let out = r.fed_forward(valid);
        // braking pushes it forward in R, and so does the turn's centrifugal term
        assert!(out.disturbance[0] != 0.0 && out.disturbance.iter().all(|v| v.is_finite()));
        let imu = |r: &mut RobotView, t| {
            r.imu(&Imu {
                stamp_ns: t,
                gyro: [0.0, 0.0, 0.5],
                accel: [0.0, 0.0, 9.81],
                ..Imu::default()
            })
        };
        let a = imu(&mut r, 1_000_000);
        // an invalid pose (all zeros) changes neither the vehicle nor the IMU's transform
        let invalid = r.fed_forward(PoseEstimate::default());
        assert_eq!(invalid.disturbance, [0.0; 3]);
        let b = imu(&mut r, 2_000_000);
        assert_eq!((a.gyro, a.accel), (b.gyro, b.accel));
        // the gyro loses the robot's turn; the frame's acceleration at 0.5 m ahead is the
        // braking's 0.3 and the centrifugal ω²·0.5 m
        assert!(a.gyro[2].abs() < 1e-12, "{a:?}");
        assert!((a.accel[0] - (0.3 + 0.25 * 0.5)).abs() < 1e-9, "{a:?}");
    }

    #[test]
    fn a_partner_without_the_ground_blob_gives_the_ground_camera_alone() {
        let mut e = estimator(Pairing::Seq);
        let (g, mut o) = lists(1, 1_000_000_000, 0);
        let kept: Vec<Blob> = o.blobs().iter().copied().filter(|b| b.class != 1).collect();
        assert_eq!(
            kept.len() + 1,
            o.count as usize,
            "the on-board list had blob 2"
        );
        o.blobs[..kept.len()].copy_from_slice(&kept);
        o.count = kept.len() as u8;
        assert!(e.on_onboard(&o, 1_000_000_000).is_empty());
        let out = e.on_ground(&g, 1_000_100_000);
        assert_eq!(out.len(), 1);
        assert_eq!(
            (out[0].valid, out[0].fallback, out[0].method),
            (1, 1, PoseMethod::Linear as u8)
        );
    }

    #[test]
    fn blobs_flagged_as_occluded_are_left_out_and_counted() {
        // blob 2 flagged in the on-board list: as if it were not seen, the ground camera alone
        let mut e = estimator(Pairing::Seq);
        let (g, mut o) = lists(1, 1_000_000_000, 0);
        let two = o.blobs().iter().position(|b| b.class == 1).unwrap();
        o.blobs[two].flags = BLOB_OCCLUDED;
        assert!(observations_of(&o).iter().all(|ob| ob.number != 2));
        assert!(e.on_onboard(&o, 1_000_000_000).is_empty());
        let out = e.on_ground(&g, 1_000_100_000);
        assert_eq!((out[0].valid, out[0].fallback), (1, 1));
        // a flagged ground blob (3, under an arm): the pose is made from the others, and
        // each skip is counted
        let (mut g, o) = lists(2, 2_000_000_000, 0);
        let three = g.blobs().iter().position(|b| b.class == 2).unwrap();
        g.blobs[three].flags = BLOB_OCCLUDED;
        let number = 3;
        assert!(observations_of(&g).iter().all(|ob| ob.number != number));
        assert_eq!(observations_of(&g).len() + 1, g.count as usize);
        e.on_onboard(&o, 2_000_000_000);
        let out = e.on_ground(&g, 2_000_100_000);
        assert_eq!((out.len(), out[0].valid, out[0].fallback), (1, 1, 0));
        assert_eq!(e.summary.occluded_skipped, 2);
    }

    #[test]
    fn a_ground_camera_on_a_head_is_pointed_by_each_lists_angles() {
        use dualcam_model::head::{HeadMount, pointing_at, turned};
        let mut rig = dualcam_model::camera::Rig {
            head: Some(HeadMount::EVI_D30),
            ..Default::default()
        };
        let home = rig.ground_in_world;
        // the vehicle far outside the home field of view, the camera turned onto it
        let mut truth = path_pose(0, 10);
        truth.position = nalgebra::Vector3::new(1.0, -0.9, 1.5);
        let (pan, tilt) = pointing_at(&home, &truth.position).unwrap();
        assert!(pan > 30.0 && tilt > 20.0, "well off home: {pan} {tilt}");
        let mut seen = Setup::of_rig(rig.clone());
        seen.rig.ground_in_world = turned(&home, pan, tilt);
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let obs = observe(&seen, &truth, Noise::NONE, &mut rng);
        assert_eq!(obs.ground.len(), 5, "the turned camera sees every arm blob");
        let list = |head: HeadAngles, seq: u64| {
            let trace = Trace::new(seq, 1_000_000_000 + seq * 33_000_000);
            pack(CameraId::Ground, &obs.ground, trace, head)
        };
        rig.ground_in_world = home;
        let mut e = Estimator::new(
            Setup::of_rig(rig),
            Method::TwoCamera,
            Pairing::Seq,
            Duration::from_millis(8),
            Duration::from_millis(15),
            Duration::from_millis(100),
        );
        let at = |pan_deg, tilt_deg, status| HeadAngles {
            pan_deg,
            tilt_deg,
            status,
        };
        let error =
            |p: &PoseEstimate| (nalgebra::Vector3::from(p.position) - truth.position).norm();
        // the on-board camera cannot see the ground camera from there: ground alone
        let cases = [
            (at(pan, tilt, HeadAngles::MEASURED), true),
            (at(pan, tilt, HeadAngles::EXTRAPOLATED), true),
            (at(pan - 2.0, tilt, HeadAngles::MEASURED), false),
        ];
        // each list waits for its on-board partner, then the pair timeout gives it alone
        let mut alone = |l: BlobList, t: u64| {
            let mut out = e.on_ground(&l, t);
            out.extend(e.on_tick(t + 20_000_000));
            out
        };
        for (seq, (head, right)) in cases.into_iter().enumerate() {
            let out = alone(list(head, seq as u64), (10 + seq as u64) * 1_000_000_000);
            assert_eq!(out.len(), 1);
            assert_eq!(out[0].valid, 1, "{head:?}");
            let err = error(&out[0]);
            if right {
                assert!(err < 1e-3, "{head:?}: {err} m off");
            } else {
                // 2° of pan at 2.3 m: some 8 cm off, the angles are what points the camera
                assert!(err > 0.04, "a wrong pan must move the pose: {err} m");
            }
        }
        for (i, status) in [HeadAngles::UNKNOWN, HeadAngles::NONE]
            .into_iter()
            .enumerate()
        {
            let out = alone(
                list(at(pan, tilt, status), 10 + i as u64),
                (20 + i as u64) * 1_000_000_000,
            );
            assert_eq!((out.len(), out[0].valid), (1, 0), "status {status}");
        }
        assert_eq!(e.summary.head_unknown, 2);
    }

    fn estimator(pairing: Pairing) -> Estimator {
        Estimator::new(
            Setup::default(),
            Method::TwoCamera,
            pairing,
            Duration::from_millis(8),
            Duration::from_millis(15),
            Duration::from_millis(100),
        )
    }

    #[test]
    fn lists_pair_by_seq_in_either_order() {
        let mut e = estimator(Pairing::Seq);
        let (g, o) = lists(1, 1_000_000_000, 0);
        assert!(e.on_onboard(&o, 1_000_000_000).is_empty());
        let out = e.on_ground(&g, 1_000_100_000);
        assert_eq!(out.len(), 1);
        assert_eq!(
            (out[0].valid, out[0].fallback, out[0].method),
            (1, 0, PoseMethod::TwoCamera as u8)
        );
        // ground first: it waits, and the on-board list completes it
        let (g, o) = lists(2, 1_033_000_000, 0);
        assert!(e.on_ground(&g, 1_033_000_000).is_empty());
        let est = e.on_onboard(&o, 1_033_200_000);
        assert_eq!(est.len(), 1, "the pair completes");
        assert_eq!((est[0].trace.seq, est[0].fallback), (2, 0));
    }

    #[test]
    fn a_ground_branch_ahead_still_pairs_and_a_lost_partner_falls_back_in_order() {
        let mut e = estimator(Pairing::Seq);
        let t0 = 1_000_000_000u64;
        let period = 2_500_000u64; // 400 Hz
        let pairs: Vec<(BlobList, BlobList)> =
            (10..16).map(|s| lists(s, t0 + s * period, 0)).collect();
        // a pair in step first: the on-board stream is live
        let (g9, o9) = lists(9, t0 + 9 * period, 0);
        e.on_onboard(&o9, t0 + 9 * period);
        assert_eq!(e.on_ground(&g9, t0 + 9 * period).len(), 1);
        // the ground lists of 10..13 come first (the on-board branch stalled), then the
        // on-board ones: every pose is paired, in seq order
        let mut out = Vec::new();
        for (g, _) in &pairs[..4] {
            out.extend(e.on_ground(g, t0 + g.trace.seq * period));
        }
        assert!(out.is_empty(), "they wait");
        let late = t0 + 14 * period;
        for (_, o) in &pairs[..4] {
            out.extend(e.on_onboard(o, late));
        }
        let got: Vec<(u64, u8)> = out.iter().map(|p| (p.trace.seq, p.fallback)).collect();
        assert_eq!(got, vec![(10, 0), (11, 0), (12, 0), (13, 0)]);
        // on-board 14 is lost: ground 14 falls back as soon as on-board 15 shows it passed,
        // before 15 is paired, without waiting for the timeout
        let (g14, _) = &pairs[4];
        let (g15, o15) = &pairs[5];
        assert!(e.on_ground(g14, late + period).is_empty());
        assert!(e.on_ground(g15, late + 2 * period).is_empty());
        let out = e.on_onboard(o15, late + 2 * period + 100_000);
        let got: Vec<(u64, u8)> = out.iter().map(|p| (p.trace.seq, p.fallback)).collect();
        assert_eq!(got, vec![(14, 1), (15, 0)]);
        assert_eq!((e.summary.paired, e.summary.fallback), (6, 1));
        // a ground list alone expires by the timeout, and the queue never outgrows its bound
        let mut e = estimator(Pairing::Seq);
        let (_, o) = lists(1, t0, 0);
        e.on_onboard(&o, t0);
        let mut out = Vec::new();
        for s in 2..2 + MAX_WAITING as u64 + 1 {
            let (g, _) = lists(s, t0 + s * 1_000_000, 0);
            out.extend(e.on_ground(&g, t0 + s * 1_000_000));
        }
        assert_eq!(out.len(), 1, "the oldest leaves when the queue is full");
        assert_eq!((out[0].trace.seq, out[0].fallback), (2, 1));
        assert!(e.on_tick(t0 + 11_000_000).is_empty(), "within the timeout");
        let out = e.on_tick(t0 + 40_000_000);
        let seqs: Vec<u64> = out.iter().map(|p| p.trace.seq).collect();
        assert_eq!(seqs, (3..2 + MAX_WAITING as u64 + 1).collect::<Vec<_>>());
    }

    #[test]
    fn capture_pairing_respects_the_tolerance() {
        let mut e = estimator(Pairing::Capture);
        // on-board frame 3 ms later, different seq numbering: paired
        let (g, mut o) = lists(5, 2_000_000_000, 3_000_000);
        o.trace.seq = 900;
        e.on_onboard(&o, 2_003_000_000);
        let out = e.on_ground(&g, 2_004_000_000);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].fallback, 0);
        // an on-board frame 20 ms later: not a pair, and the on-board stream has passed the
        // ground list's instant (its partner was lost), so it falls back at once
        let (g, mut o) = lists(6, 3_000_000_000, 20_000_000);
        o.trace.seq = 901;
        e.on_onboard(&o, 3_020_000_000);
        let out = e.on_ground(&g, 3_021_000_000);
        assert_eq!(out.len(), 1);
        assert_eq!((out[0].trace.seq, out[0].fallback), (6, 1));
        // 20 ms earlier: not a pair either, but a partner may still come; the ground list
        // waits, then times out to the fallback
        let (g, mut o) = lists(7, 3_100_000_000, 0);
        o.trace.capture_ns -= 20_000_000;
        o.trace.seq = 902;
        e.on_onboard(&o, 3_100_000_000);
        assert!(e.on_ground(&g, 3_101_000_000).is_empty());
        assert!(
            e.on_tick(3_105_000_000).is_empty(),
            "within the pair timeout"
        );
        let est = e.on_tick(3_140_000_000);
        assert_eq!(est.len(), 1, "expired");
        assert_eq!((est[0].fallback, est[0].valid), (1, 1));
    }

    #[test]
    fn at_start_up_the_first_pair_is_waited_for_and_a_missing_camera_falls_back_later() {
        // the ground camera's first list comes before any on-board one: it waits for it
        let mut e = estimator(Pairing::Seq);
        let t0 = 5_000_000_000u64;
        let (g, o) = lists(0, t0, 0);
        assert!(
            e.on_ground(&g, t0).is_empty(),
            "the first pair is waited for"
        );
        let out = e.on_onboard(&o, t0 + 300_000);
        assert_eq!((out.len(), out[0].fallback), (1, 0));
        // no on-board camera at all: ground-only poses once the pair timeout passes, and at
        // once after the stale time
        let mut e = estimator(Pairing::Seq);
        let (g, _) = lists(0, t0, 0);
        assert!(e.on_ground(&g, t0).is_empty());
        let out = e.on_tick(t0 + 20_000_000);
        assert_eq!((out.len(), out[0].fallback), (1, 1));
        let (g, _) = lists(9, t0 + 300_000_000, 0);
        let out = e.on_ground(&g, t0 + 300_000_000);
        assert_eq!((out.len(), out[0].fallback), (1, 1), "stale: at once");
    }

    #[test]
    fn a_stale_onboard_stream_falls_back_at_once_and_bad_input_is_zeroed() {
        let mut e = estimator(Pairing::Seq);
        let (g, o) = lists(1, 1_000_000_000, 0);
        e.on_onboard(&o, 1_000_000_000);
        e.on_ground(&g, 1_000_000_000);
        // 200 ms later, no on-board list since: stale
        let (g, _) = lists(7, 1_200_000_000, 0);
        let out = e.on_ground(&g, 1_200_000_000);
        assert_eq!(out.len(), 1);
        assert_eq!(
            (out[0].fallback, out[0].valid, out[0].method),
            (1, 1, PoseMethod::Linear as u8)
        );
        // NaN centroids: invalid, and every number zero
        let (mut g, _) = lists(8, 1_233_000_000, 0);
        g.blobs[0].u = f32::NAN;
        g.blobs[1].u = f32::NAN;
        let out = e.on_ground(&g, 1_233_000_000);
        assert_eq!(out[0].valid, 0);
        assert_eq!(
            (out[0].position, out[0].rotation, out[0].velocity),
            ([0.0; 3], [0.0; 9], [0.0; 3])
        );
        assert_eq!(e.summary.invalid, 1);
    }
}
