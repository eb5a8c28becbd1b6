//! The messages every dualcam process exchanges, as plain `#[repr(C)]` zero-copy types.
//!
//! Each type derives iceoryx2's [`ZeroCopySend`] with an explicit, versioned type name, has a
//! fixed capacity, and holds no pointers and no heap. Units are SI (m, rad, s, N, kg) and time
//! stamps are `u64` nanoseconds of `CLOCK_MONOTONIC`, the same clock in every process on a host.
//! Simulated time, where there is one, is a separate field.
//!
//! Service names live in [`names`], namespaced per deployment so that two deployments (or two
//! tests) never collide.
//!
//! ```
//! use dualcam_ipc::{names, Trace};
//! let t = Trace { seq: 7, capture_ns: 100, transmitted_ns: 2_100, ..Trace::default() };
//! assert_eq!(t.end_to_end_ns(), Some(2_000));
//! assert_eq!(names::service("test-1", names::FRAMES_GROUND), "dualcam/test-1/frames/ground");
//! ```

#![deny(missing_docs)]

use iceoryx2::prelude::*;

pub mod layout;
pub mod names;

/// Frame width every camera in the system delivers, in pixels.
pub const FRAME_WIDTH: u32 = 640;
/// Frame height every camera in the system delivers, in pixels.
pub const FRAME_HEIGHT: u32 = 480;
/// Bytes per pixel of YUYV (4:2:2): two pixels share one U and one V.
pub const YUYV_BYTES_PER_PIXEL: u32 = 2;
/// The largest payload a [`Frame`] holds: 640 × 480 × 2 = 614 400 bytes.
pub const FRAME_MAX_BYTES: usize = (FRAME_WIDTH * FRAME_HEIGHT * YUYV_BYTES_PER_PIXEL) as usize;
/// Capacity of a [`BlobList`].
pub const MAX_BLOBS: usize = 8;
/// Capacity of the controller's exported internal state, in f64 slots.
pub const CONTROLLER_STATE_SLOTS: usize = 32;
/// Bytes of a fixed-size name field (service, instance) in a [`Heartbeat`].
pub const NAME_BYTES: usize = 32;

/// FOURCC of the YUYV (YUY2) pixel format, as V4L2 spells it.
pub const PIXEL_FORMAT_YUYV: u32 = u32::from_le_bytes(*b"YUYV");

/// Which camera a message comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum CameraId {
    /// The camera on the ground, looking up at the quadrotor (the paper's camera 1, A1).
    #[default]
    Ground = 0,
    /// The camera on the quadrotor, looking down at the ground camera (camera 2, A2).
    Onboard = 1,
}

impl CameraId {
    /// Decodes the wire byte, `None` for a value no camera has.
    pub fn from_u8(v: u8) -> Option<Self> {
        match v {
            0 => Some(Self::Ground),
            1 => Some(Self::Onboard),
            _ => None,
        }
    }
    /// The short name used in service names and instance names.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Ground => "ground",
            Self::Onboard => "onboard",
        }
    }
}

/// The life of one frame through the loop: its sequence number and a CLOCK_MONOTONIC
/// nanosecond stamp at each stage. A stamp of 0 means "not reached yet".
///
/// End-to-end latency is `transmitted_ns − capture_ns`; every stage is the difference of two
/// consecutive stamps.
///
/// **Merging the two cameras' traces** (the estimator does this, see [`Trace::merge`]): both
/// cameras are triggered together, so the two traces carry the same `seq`. The merged trace
/// keeps that `seq`, the *earliest* capture stamp (so end-to-end latency is the age of the
/// oldest data that went into the pose, the conservative reading), and the *latest* publish and
/// tracked stamps (the pose cannot be computed before both inputs exist).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::Trace@1")]
#[repr(C)]
pub struct Trace {
    /// Frame sequence number from the common trigger; the same for both cameras' frames.
    pub seq: u64,
    /// Exposure (or trigger) instant of the frame.
    pub capture_ns: u64,
    /// Frame published by the camera service.
    pub publish_ns: u64,
    /// Blob list published by the tracker.
    pub tracked_ns: u64,
    /// Pose published by the estimator.
    pub estimated_ns: u64,
    /// Command published by the controller.
    pub controlled_ns: u64,
    /// Command written to the vehicle link (after the write returned).
    pub transmitted_ns: u64,
}

impl Trace {
    /// A trace for a new frame captured at `capture_ns`.
    pub fn new(seq: u64, capture_ns: u64) -> Self {
        Self {
            seq,
            capture_ns,
            ..Self::default()
        }
    }

    /// Merges the traces of the two cameras' observations of the same trigger, by the rule
    /// documented on [`Trace`]. Returns `None` when the sequence numbers differ.
    pub fn merge(&self, other: &Trace) -> Option<Trace> {
        if self.seq != other.seq {
            return None;
        }
        let earliest = |a: u64, b: u64| match (a, b) {
            (0, x) | (x, 0) => x,
            (a, b) => a.min(b),
        };
        Some(Trace {
            seq: self.seq,
            capture_ns: earliest(self.capture_ns, other.capture_ns),
            publish_ns: self.publish_ns.max(other.publish_ns),
            tracked_ns: self.tracked_ns.max(other.tracked_ns),
            estimated_ns: self.estimated_ns.max(other.estimated_ns),
            controlled_ns: self.controlled_ns.max(other.controlled_ns),
            transmitted_ns: self.transmitted_ns.max(other.transmitted_ns),
        })
    }

    /// The stamps in pipeline order, with their stage names.
    pub fn stamps(&self) -> [(&'static str, u64); 6] {
        [
            ("capture", self.capture_ns),
            ("publish", self.publish_ns),
            ("tracked", self.tracked_ns),
            ("estimated", self.estimated_ns),
            ("controlled", self.controlled_ns),
            ("transmitted", self.transmitted_ns),
        ]
    }

    /// transmitted − capture, when both stamps are set and ordered.
    pub fn end_to_end_ns(&self) -> Option<u64> {
        stage(self.capture_ns, self.transmitted_ns)
    }
}

/// `to − from` when both stamps are set and `to` is not earlier.
pub fn stage(from: u64, to: u64) -> Option<u64> {
    (from != 0 && to != 0 && to >= from).then(|| to - from)
}

/// The pan/tilt head's angles at a frame's capture ([`Frame::head`], copied into
/// [`BlobList::head`]): what the camera was pointing at when the frame was taken, from the
/// head's measured positions, never its commanded ones.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::HeadAngles@1")]
#[repr(C)]
pub struct HeadAngles {
    /// Pan, degrees (positive to the right, as the head counts).
    pub pan_deg: f64,
    /// Tilt, degrees (positive up).
    pub tilt_deg: f64,
    /// [`HeadAngles::NONE`], [`HeadAngles::MEASURED`], [`HeadAngles::EXTRAPOLATED`] or
    /// [`HeadAngles::UNKNOWN`].
    pub status: u8,
}

impl HeadAngles {
    /// A camera without a head (or a recording from before heads): the rig's fixed pose.
    pub const NONE: u8 = 0;
    /// Interpolated between the two measured positions either side of the capture.
    pub const MEASURED: u8 = 1;
    /// Carried on from the newest two measured positions at their rate (the capture is
    /// newer than the newest reply, by at most the camera's bound).
    pub const EXTRAPOLATED: u8 = 2;
    /// The camera has a head but no measurement covers the capture (the head is lost or has
    /// not answered yet): the frame's pointing is not known.
    pub const UNKNOWN: u8 = 3;

    /// Whether the angles can be used (measured or extrapolated).
    pub fn known(&self) -> bool {
        matches!(self.status, Self::MEASURED | Self::EXTRAPOLATED)
    }
}

/// One camera image: 640×480 YUYV, written in place into shared memory by the camera service.
///
/// This type is 614 KB: never build it on the stack; loan it from the publisher and fill it
/// in place.
#[derive(Debug, ZeroCopySend)]
#[type_name("dualcam::Frame@2")]
#[repr(C)]
pub struct Frame {
    /// Which camera took it ([`CameraId`] as u8; decode with [`CameraId::from_u8`]).
    pub camera: u8,
    /// FOURCC of the pixel format ([`PIXEL_FORMAT_YUYV`]).
    pub pixel_format: u32,
    /// Width in pixels (≤ [`FRAME_WIDTH`]).
    pub width: u32,
    /// Height in pixels (≤ [`FRAME_HEIGHT`]).
    pub height: u32,
    /// Bytes per row.
    pub stride: u32,
    /// Bytes of `data` in use (`stride × height`).
    pub len: u32,
    /// Sequence number and stamps; `trace.seq` is the frame's sequence number.
    pub trace: Trace,
    /// Simulated time of the capture in ns (0 for real cameras).
    pub sim_time_ns: u64,
    /// The pan/tilt head's angles at the capture (status `NONE` for a fixed camera).
    pub head: HeadAngles,
    /// Pixel bytes, row-major, `len` of them used.
    pub data: [u8; FRAME_MAX_BYTES],
}

impl Frame {
    /// An all-zero frame on the heap (a frame is megabytes: too big for a stack), for a
    /// consumer's tests and for code that holds a frame of its own outside shared memory.
    pub fn boxed() -> Box<Frame> {
        let f: Box<std::mem::MaybeUninit<Frame>> = Box::new_zeroed();
        // SAFETY: a frame is integers, floats and byte arrays (no references, no enums, no
        // padding that needs a value): all zeroes is a valid frame.
        unsafe { f.assume_init() }
    }

    /// The used part of the payload, bounded by the capacity whatever `len` says.
    pub fn pixels(&self) -> &[u8] {
        &self.data[..(self.len as usize).min(FRAME_MAX_BYTES)]
    }

    /// Every field but the pixels.
    pub fn header(&self) -> FrameHeader {
        FrameHeader {
            camera: self.camera,
            pixel_format: self.pixel_format,
            width: self.width,
            height: self.height,
            stride: self.stride,
            len: self.len,
            trace: self.trace,
            sim_time_ns: self.sim_time_ns,
            head: self.head,
        }
    }

    /// The pixel array of a loaned (maybe uninitialised) frame, as a raw pointer: getting it
    /// is safe, writing through it or borrowing it is the caller's `unsafe` (a loan's pixels
    /// hold the bytes of the chunk's last frame, or the kernel's zeroes of a fresh mapping).
    pub fn pixels_of(slot: &mut std::mem::MaybeUninit<Frame>) -> *mut [u8; FRAME_MAX_BYTES] {
        let p = slot.as_mut_ptr();
        // SAFETY: `p` comes from a live `&mut`; taking a field's address reads nothing.
        unsafe { &raw mut (*p).data }
    }
}

/// Every field of a [`Frame`] but its pixels. A producer writes a loaned frame's header with
/// [`FrameHeader::write`], the one place it is written field by field, so no producer can
/// leave a field of the header as the chunk's last frame had it (the relay's frames carried
/// the previous frame's head angles that way) or forget a field added later.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameHeader {
    /// [`Frame::camera`].
    pub camera: u8,
    /// [`Frame::pixel_format`].
    pub pixel_format: u32,
    /// [`Frame::width`].
    pub width: u32,
    /// [`Frame::height`].
    pub height: u32,
    /// [`Frame::stride`].
    pub stride: u32,
    /// [`Frame::len`].
    pub len: u32,
    /// [`Frame::trace`].
    pub trace: Trace,
    /// [`Frame::sim_time_ns`].
    pub sim_time_ns: u64,
    /// [`Frame::head`].
    pub head: HeadAngles,
}

impl FrameHeader {
    /// A YUYV frame of `camera` at `width`×`height` (stride 2·width, every row used), at no
    /// simulated time, from a fixed camera.
    pub fn yuyv(camera: CameraId, width: u32, height: u32, trace: Trace) -> Self {
        Self {
            camera: camera as u8,
            pixel_format: PIXEL_FORMAT_YUYV,
            width,
            height,
            stride: width * 2,
            len: width * 2 * height,
            trace,
            sim_time_ns: 0,
            head: HeadAngles::default(),
        }
    }

    /// Writes every header field into `slot` (a loaned, maybe uninitialised frame); the
    /// pixels are not touched.
    pub fn write(&self, slot: &mut std::mem::MaybeUninit<Frame>) {
        let p = slot.as_mut_ptr();
        // SAFETY: `p` comes from a live `&mut`; each write stores a plain value into its
        // field's place without reading the place or making a reference to it.
        unsafe {
            (&raw mut (*p).camera).write(self.camera);
            (&raw mut (*p).pixel_format).write(self.pixel_format);
            (&raw mut (*p).width).write(self.width);
            (&raw mut (*p).height).write(self.height);
            (&raw mut (*p).stride).write(self.stride);
            (&raw mut (*p).len).write(self.len);
            (&raw mut (*p).trace).write(self.trace);
            (&raw mut (*p).sim_time_ns).write(self.sim_time_ns);
            (&raw mut (*p).head).write(self.head);
        }
    }
}

/// [`Blob::flags`]: the region is a disc with a part cut away (partly occluded), so its
/// centroid is not the disc's centre. Pose methods skip it.
pub const BLOB_OCCLUDED: u8 = 1;

/// One colour blob found by a tracker.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::Blob@2")]
#[repr(C)]
pub struct Blob {
    /// Colour class index (0..32) of the colour table.
    pub class: u8,
    /// [`BLOB_OCCLUDED`] and future flags (0 in recordings older than `Blob@2`).
    #[serde(default)]
    pub flags: u8,
    /// Sub-pixel centroid column, pixels from the left edge of the image.
    pub u: f32,
    /// Sub-pixel centroid row, pixels from the top edge.
    pub v: f32,
    /// Area in pixels.
    pub area: u32,
    /// Bounding box: first column, first row, last column, last row (inclusive), pixels.
    pub bbox: [u16; 4],
}

/// The blobs one tracker found in one frame, at most [`MAX_BLOBS`], ordered by colour class.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::BlobList@3")]
#[repr(C)]
pub struct BlobList {
    /// Which camera's frame these come from ([`CameraId`] as u8).
    pub camera: u8,
    /// Number of valid entries in `blobs`.
    pub count: u8,
    /// The frame's trace, with `tracked_ns` set.
    pub trace: Trace,
    /// Simulated capture time in ns (0 for real cameras).
    pub sim_time_ns: u64,
    /// The frame's head angles (status `NONE` for a fixed camera).
    #[serde(default)]
    pub head: HeadAngles,
    /// The blobs; entries at and after `count` are unused.
    pub blobs: [Blob; MAX_BLOBS],
}

impl BlobList {
    /// The valid blobs.
    pub fn blobs(&self) -> &[Blob] {
        &self.blobs[..(self.count as usize).min(MAX_BLOBS)]
    }
}

/// Which pose-estimation method produced a [`PoseEstimate`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum PoseMethod {
    /// No method ran (invalid estimate).
    #[default]
    None = 0,
    /// The paper's two-camera method (§4.1).
    TwoCamera = 1,
    /// Depth from blob area and a rigid fit, ground camera only (§4.2).
    Direct = 2,
    /// Linear N-point method (Ansar & Daniilidis 2001).
    FourPoint = 3,
    /// Homography of the coplanar blobs (Sharp, Shakernia & Sastry 2001).
    Linear = 4,
    /// Two ground cameras and triangulation.
    Stereo = 5,
    /// Joint non-linear least squares over both cameras.
    JointRefine = 6,
    /// Plant truth passed through (simulation diagnostics only).
    Truth = 7,
    /// The fusing estimator's state: the IMU propagated, the cameras' poses applied at their
    /// capture instants, predicted to the instant the command takes effect.
    Fused = 8,
}

/// A 6-DOF pose of the quadrotor in the world frame W (z up, origin at the ground camera).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::PoseEstimate@2")]
#[repr(C)]
pub struct PoseEstimate {
    /// The merged trace of the observations, `estimated_ns` set.
    pub trace: Trace,
    /// Simulated capture time in ns (0 for real cameras).
    pub sim_time_ns: u64,
    /// The method that produced this estimate ([`PoseMethod`] as u8).
    pub method: u8,
    /// 1 when the estimate may be flown on, 0 when it must not (missing blobs, degenerate
    /// geometry, NaN). An invalid estimate's numbers are zero, never garbage.
    pub valid: u8,
    /// 1 when the estimator fell back to a ground-only method because the on-board stream
    /// was stale.
    pub fallback: u8,
    /// Quality in [0, 1]: 1 − normalised reprojection residual; 0 when invalid.
    pub quality: f32,
    /// Rotation body → world, row-major 3×3.
    pub rotation: [f64; 9],
    /// Position of the centre of gravity in W, metres.
    pub position: [f64; 3],
    /// Linear velocity in W, m/s.
    pub velocity: [f64; 3],
    /// Euler-angle rates (roll, pitch, yaw rates), rad/s.
    pub angular_velocity: [f64; 3],
    /// Yaw, pitch, roll of eq. (1), rad.
    pub yaw_pitch_roll: [f64; 3],
    /// The fusing estimator's disturbance estimate: the acceleration in W that the thrust
    /// does not explain (a tether's pull, a steady wind), m/s²; zero when not estimated.
    #[serde(default)]
    pub disturbance: [f64; 3],
    /// Standard deviation of the position, m, per axis (the fusing estimator's covariance);
    /// zero when not estimated.
    #[serde(default)]
    pub position_std: [f32; 3],
    /// Time from the newest camera measurement the pose holds to the instant it is
    /// predicted to, ms: how long a fused pose has coasted on the IMU (0 for vision-only).
    #[serde(default)]
    pub vision_age_ms: f32,
}

/// One sample of an inertial measurement unit, in the body frame B (z up), as the sensor
/// gave it (biases, scale errors and noise included): what the fusing estimator propagates.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::Imu@1")]
#[repr(C)]
pub struct Imu {
    /// CLOCK_MONOTONIC instant of sampling (not of publication).
    pub stamp_ns: u64,
    /// Simulated time of the sample, ns (0 for a real sensor).
    pub sim_time_ns: u64,
    /// Sample counter of the source, from 0.
    pub seq: u64,
    /// Angular rate ω^b, rad/s.
    pub gyro: [f64; 3],
    /// Specific force (acceleration minus gravity) in B, m/s²: about (0, 0, +9.81) at rest.
    pub accel: [f64; 3],
    /// Which source: 0 the simulated plant, 1 Betaflight over MSP, 2 MAVLink.
    pub source: u8,
}

/// The fusing estimator's state, published at each IMU delivery: the newest IMU instant,
/// with the biases, the disturbance and the standard deviations of the error state.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::FusedState@1")]
#[repr(C)]
pub struct FusedState {
    /// The instant the state is at (the newest IMU sample), CLOCK_MONOTONIC ns.
    pub stamp_ns: u64,
    /// Simulated time of that IMU sample, ns (0 for real sensors).
    pub sim_time_ns: u64,
    /// Position in W, m.
    pub position: [f64; 3],
    /// Velocity in W, m/s.
    pub velocity: [f64; 3],
    /// Yaw, pitch, roll of eq. (1), rad.
    pub yaw_pitch_roll: [f64; 3],
    /// Body rates with the gyro bias removed, rad/s.
    pub body_rates: [f64; 3],
    /// Gyro bias, rad/s.
    pub gyro_bias: [f64; 3],
    /// Accelerometer bias, m/s².
    pub accel_bias: [f64; 3],
    /// Disturbance acceleration in W, m/s².
    pub disturbance: [f64; 3],
    /// Standard deviations of the error state: position (m), velocity (m/s), attitude (rad),
    /// gyro bias (rad/s), accelerometer bias (m/s²).
    pub std: [f32; 15],
    /// Time since the newest camera measurement applied, ms.
    pub vision_age_ms: f32,
    /// 1 once the filter is initialised from a camera pose.
    pub initialised: u8,
}

/// Flight mode of the mode-based scheme of §3.1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum FlightMode {
    /// On the ground, motors at idle.
    #[default]
    Idle = 0,
    /// Climbing to the take-off altitude.
    TakeOff = 1,
    /// Holding position and heading.
    Hover = 2,
    /// Changing altitude.
    ClimbDescend = 3,
    /// Moving along y.
    LeftRight = 4,
    /// Moving along x.
    ForwardReverse = 5,
    /// Descending to the ground.
    Land = 6,
    /// Transmitter failsafe (not produced by a controller).
    Failsafe = 7,
    /// Holding a set-point in the ground robot's frame while it drives.
    Follow = 8,
    /// Landing on the ground robot's platform (align, descend, abort and climb, touch down).
    LandOn = 9,
}

/// A command from a controller: the inputs u1..u4 of eq. (18) and the rotor forces they mean.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::ControlCommand@2")]
#[repr(C)]
pub struct ControlCommand {
    /// The pose's trace, `controlled_ns` set.
    pub trace: Trace,
    /// Controller process generation; the transmitter forwards only the active one.
    pub generation: u32,
    /// Flight mode that produced this command ([`FlightMode`] as u8).
    pub mode: u8,
    /// 1 when the command came from a valid pose.
    pub valid: u8,
    /// u1 = T/m (m/s²), u2 = Tx/J1, u3 = Ty/J2, u4 = Tz/J3 of eq. (18), limited by eq. (32).
    pub u: [f64; 4],
    /// Rotor forces F1..F4 (N), eq. (18) inverted through the mixing matrix of eq. (13).
    pub forces: [f64; 4],
    /// The same command as a flight controller's set-point (its own attitude loop closes
    /// the rest): what the law's outer loop asks of the attitude.
    #[serde(default)]
    pub attitude: AttitudeSetpoint,
}

/// A command as a flight controller takes it, in angle mode (thrust, roll and pitch, a yaw
/// rate) or acro (thrust and body rates).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::AttitudeSetpoint@1")]
#[repr(C)]
pub struct AttitudeSetpoint {
    /// 1 when the law gave one (the feedback-linearising law gives none).
    pub valid: u8,
    /// Collective thrust as u1 = T/m, m/s².
    pub thrust: f64,
    /// Roll wanted, rad (eq. 1's roll ψ).
    pub roll: f64,
    /// Pitch wanted, rad (eq. 1's pitch θ).
    pub pitch: f64,
    /// Yaw rate wanted, rad/s.
    pub yaw_rate: f64,
    /// Body rates p, q, r wanted, rad/s (acro).
    pub body_rates: [f64; 3],
}

/// Kind of controller, for [`ControllerState`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum ControllerKind {
    /// PD of §3.3.
    #[default]
    Pd = 0,
    /// Backstepping of §3.4.
    Backstepping = 1,
    /// Feedback linearisation of §3.2.
    FeedbackLinearising = 2,
}

/// Everything a new controller process needs to take over from a running one without a bump:
/// mission progress, mode and its timer, the setpoint being tracked, the last command, and
/// the controller's own filter and integrator states.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
// @2: slots 1..4 became the mission executor's (the land-on's phase, held time and aborts);
// a controller's own slots start at 4
#[type_name("dualcam::ControllerState@2")]
#[repr(C)]
pub struct ControllerState {
    /// Generation of the process that published this.
    pub generation: u32,
    /// Which controller produced `slots` ([`ControllerKind`] as u8).
    pub kind: u8,
    /// Current flight mode ([`FlightMode`] as u8).
    pub mode: u8,
    /// Sequence number of the last pose processed.
    pub last_seq: u64,
    /// Index of the mission step being flown.
    pub mission_step: u32,
    /// Seconds spent in the current mission step.
    pub step_elapsed_s: f64,
    /// Setpoint: x, y, z (m), yaw (rad).
    pub setpoint: [f64; 4],
    /// The last command's u1..u4.
    pub last_u: [f64; 4],
    /// Number of valid entries of `slots`.
    pub slot_count: u32,
    /// Slot 0: the mission has started (1) or not (0); 1..4: the land-on step's phase, held
    /// time (s) and aborts; from 4: the controller's own internal state (filters, previous
    /// errors), documented per controller.
    pub slots: [f64; CONTROLLER_STATE_SLOTS],
}

/// Implements a checked `from_u8` for a `#[repr(u8)]` wire enum: bytes from a peer are
/// decoded, never transmuted.
macro_rules! wire_enum {
    ($ty:ident { $($variant:ident),+ $(,)? }) => {
        impl $ty {
            /// Decodes the wire byte, `None` for a value the enum does not have.
            pub fn from_u8(v: u8) -> Option<Self> {
                $(if v == Self::$variant as u8 { return Some(Self::$variant); })+
                None
            }
        }
    };
}
wire_enum!(PoseMethod {
    None,
    TwoCamera,
    Direct,
    FourPoint,
    Linear,
    Stereo,
    JointRefine,
    Truth,
    Fused
});
wire_enum!(FlightMode {
    Idle,
    TakeOff,
    Hover,
    ClimbDescend,
    LeftRight,
    ForwardReverse,
    Land,
    Failsafe,
    Follow,
    LandOn
});
wire_enum!(TransmitterPhase {
    Waiting,
    Forwarding,
    FailsafeHold,
    FailsafeDescend,
    FailsafeCut
});
wire_enum!(SupervisorOp {
    None,
    Status,
    Restart,
    Stop,
    Swap
});
wire_enum!(ControlOp {
    None,
    Arm,
    Disarm,
    SwitchAt
});
wire_enum!(ControllerKind {
    Pd,
    Backstepping,
    FeedbackLinearising
});

/// Simulated truth published by the plant process.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::PlantState@2")]
#[repr(C)]
pub struct PlantState {
    /// Simulated time in ns since the start of the simulation.
    pub sim_time_ns: u64,
    /// CLOCK_MONOTONIC stamp at publication.
    pub stamp_ns: u64,
    /// Position of the centre of gravity in W, metres.
    pub position: [f64; 3],
    /// Velocity in W, m/s.
    pub velocity: [f64; 3],
    /// Yaw, pitch, roll of eq. (1), rad.
    pub yaw_pitch_roll: [f64; 3],
    /// Body rates p, q, r, rad/s.
    pub body_rates: [f64; 3],
    /// Rotor forces being applied, N.
    pub forces: [f64; 4],
    /// The publisher's count, 1 for its first state: a gap is a state lost (0 when not
    /// counted: recordings made before `PlantState@2`).
    #[serde(default)]
    pub seq: u64,
}

/// How the robot's frame R moves in W (see `dualcam_rover::Motion`): what
/// [`RoverState`] carries twice, as the truth and as the wheel odometry.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::RoverMotion@1")]
#[repr(C)]
pub struct RoverMotion {
    /// R's origin (the ground camera's lens) in W, m.
    pub origin: [f64; 3],
    /// R's heading about W's z, rad.
    pub yaw: f64,
    /// The origin's velocity in W, m/s.
    pub velocity: [f64; 3],
    /// The heading's rate, rad/s.
    pub yaw_rate: f64,
    /// The origin's acceleration in W, m/s².
    pub acceleration: [f64; 3],
    /// The heading's acceleration, rad/s².
    pub yaw_accel: f64,
}

/// The ground robot that carries the ground camera and the landing platform (the paper's
/// §6): one per step of the robot, stepped by the plant's simulated time.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::RoverState@1")]
#[repr(C)]
pub struct RoverState {
    /// The publisher's count, 1 for its first state.
    pub seq: u64,
    /// Simulated time of the state, ns (the plant's clock).
    pub sim_time_ns: u64,
    /// CLOCK_MONOTONIC stamp at publication.
    pub stamp_ns: u64,
    /// Where R truly is (simulation only; zeros with `truth_known` 0).
    pub truth: RoverMotion,
    /// Where the robot's wheel odometry puts R: what the vehicle's estimator may use.
    pub odometry: RoverMotion,
    /// Metres driven (the truth).
    pub distance_m: f64,
    /// The landing platform: its size along R's x and y, and its top's height in R, m.
    pub platform: [f64; 3],
    /// 1 when `truth` is the truth (a simulated robot).
    pub truth_known: u8,
}

/// The common camera trigger of the simulation: the plant publishes one per frame period,
/// with the truth at that instant, and both simulated cameras render from it, so both
/// frames of a seq show the same instant.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::Trigger@2")]
#[repr(C)]
pub struct Trigger {
    /// Frame sequence number (the seq of both frames).
    pub seq: u64,
    /// CLOCK_MONOTONIC instant of the trigger: the frames' capture stamp.
    pub capture_ns: u64,
    /// Simulated time of the trigger, ns.
    pub sim_time_ns: u64,
    /// Position of the centre of gravity in W, m.
    pub position: [f64; 3],
    /// Yaw, pitch, roll of eq. (1), rad.
    pub yaw_pitch_roll: [f64; 3],
    /// Velocity of the centre of gravity in W, m/s (a camera's exposure moves with it).
    #[serde(default)]
    pub velocity: [f64; 3],
    /// Body rates ω^b, rad/s.
    #[serde(default)]
    pub body_rates: [f64; 3],
}

/// The recorder's progress on the streams a replay compares: the last seq it has taken of
/// each (`recorder/progress`, published when its `--progress` is on). A lock-step replay
/// waits for it, so that a replay never outruns its own recording.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::RecorderProgress@1")]
#[repr(C)]
pub struct RecorderProgress {
    /// CLOCK_MONOTONIC stamp.
    pub stamp_ns: u64,
    /// Messages taken so far, over every topic.
    pub messages: u64,
    /// Seq of the last command, pose, ground and on-board blob list taken (0: none yet).
    pub last_command_seq: u64,
    /// Of the last pose.
    pub last_pose_seq: u64,
    /// Of the last ground and on-board blob lists.
    pub last_blobs_seq: [u64; 2],
    /// How many of each were taken (command, pose, ground blobs, on-board blobs).
    pub taken: [u64; 4],
}

/// The pan/tilt head's measured angles (`head/state`), one per position reply.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::HeadState@1")]
#[repr(C)]
pub struct HeadState {
    /// CLOCK_MONOTONIC instant the angles were read at (the reply's arrival less the
    /// unit's reply lag).
    pub measured_ns: u64,
    /// Pan, degrees (positive to the right, as the head counts).
    pub pan_deg: f64,
    /// Tilt, degrees (positive up).
    pub tilt_deg: f64,
    /// 1 when the head answers; 0 when it is lost (the angles are then the last measured).
    pub link_up: u8,
    /// Position replies so far.
    pub replies: u64,
    /// Requests that went unanswered so far.
    pub unanswered: u64,
}

/// What the flight controller's firmware reports (`fc/status`), read back over its MSP
/// port by `dualcam-fc`.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::FcStatus@2")]
#[repr(C)]
pub struct FcStatus {
    /// CLOCK_MONOTONIC instant of the reading.
    pub stamp_ns: u64,
    /// 1 when the firmware answers its MSP requests.
    pub link_up: u8,
    /// 1 when the firmware is armed.
    pub armed: u8,
    /// 1 while the firmware is in its receiver failsafe (no RC frames reach it).
    pub failsafe: u8,
    /// The firmware's arming-disable flags (Betaflight's bits: 1 FAILSAFE, 2 RXLOSS,
    /// 7 THROTTLE, 12 CALIBRATING, 13 CLI, …).
    pub arming_disable_flags: u32,
    /// The RC channels the firmware reads, µs, in its order (roll, pitch, yaw, throttle,
    /// AUX1 …).
    pub rc: [u16; 16],
    /// How many of `rc` are valid.
    pub rc_count: u8,
    /// The attitude the firmware holds: roll, pitch, yaw, rad.
    pub attitude: [f64; 3],
    /// Its motor outputs, 0..1, in its own motor order.
    pub motors: [f64; 4],
    /// Status replies so far (MSP), or messages read (MAVLink).
    pub replies: u64,
    /// Who read it back: 1 `dualcam-fc` over MSP, 2 the transmitter over MAVLink.
    pub source: u8,
    /// MAVLink: the autopilot's `MAV_STATE`, from its heartbeat; 0 over MSP.
    pub system_status: u8,
    /// MAVLink: its `MAV_AUTOPILOT` (3 ArduPilot, 12 PX4).
    pub autopilot: u8,
    /// MAVLink: its `MAV_TYPE` (2 a quadrotor).
    pub vehicle_type: u8,
    /// MAVLink: its custom mode (the autopilot's flight mode number).
    pub custom_mode: u32,
    /// MAVLink: battery volts (NaN: not sent).
    pub battery_v: f64,
    /// MAVLink: battery remaining, percent (−1: not sent).
    pub battery_remaining: i8,
}

/// Where the head is told to go (`head/command`).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::HeadCommand@1")]
#[repr(C)]
pub struct HeadCommand {
    /// CLOCK_MONOTONIC stamp of the command.
    pub stamp_ns: u64,
    /// 0: go to the angles; 1: move at the rates (°/s, signed) until the next command.
    pub mode: u8,
    /// Pan: degrees (mode 0) or °/s (mode 1).
    pub pan: f64,
    /// Tilt: degrees (mode 0) or °/s (mode 1).
    pub tilt: f64,
}

/// Most services a supervisor status lists.
pub const MAX_SERVICES: usize = 24;

/// Bytes of a path in a [`SupervisorRequest`].
pub const PATH_BYTES: usize = 256;

/// A request to the supervisor's control service (`supervisor/control`, request-response).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("dualcam::SupervisorRequest@3")]
#[repr(C)]
pub struct SupervisorRequest {
    /// [`SupervisorOp`] as u8.
    pub op: u8,
    /// The service, for `Restart` and `Swap` (NUL-padded UTF-8).
    pub name: [u8; NAME_BYTES],
    /// For `Swap`: the new controller ([`ControllerKind`] + 1; 0 keeps the running kind).
    pub controller: u8,
    /// For `Swap`: the new binary (absolute path; empty keeps the running one).
    pub binary: [u8; PATH_BYTES],
    /// For `Swap`: the new mission file (absolute path; empty keeps the running one).
    pub mission: [u8; PATH_BYTES],
    /// For `Swap`: the new controller config, gains (absolute path; empty keeps the running one).
    pub config: [u8; PATH_BYTES],
    /// For `Swap`: a controller written in Python, the script (absolute path) the new
    /// generation runs; `binary` then names the interpreter (empty: the supervisor's).
    pub script: [u8; PATH_BYTES],
    /// For `Swap`: healthy shadow frames before the switch (0: the supervisor's default).
    pub shadow_frames: u32,
    /// For `Swap`: the bound on |u_new − u_old| between the shadow's and the active
    /// commands on the same pose, per channel u1..u4 (their units, see `ControlCommand`);
    /// 0 for a channel: the supervisor's default.
    pub max_divergence: [f64; 4],
}

impl Default for SupervisorRequest {
    fn default() -> Self {
        Self {
            op: 0,
            name: [0; NAME_BYTES],
            controller: 0,
            binary: [0; PATH_BYTES],
            mission: [0; PATH_BYTES],
            config: [0; PATH_BYTES],
            script: [0; PATH_BYTES],
            shadow_frames: 0,
            max_divergence: [0.0; 4],
        }
    }
}

/// Operations of the supervisor's control service.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum SupervisorOp {
    /// No operation (a zeroed request).
    #[default]
    None = 0,
    /// Report every service.
    Status = 1,
    /// Restart the named service.
    Restart = 2,
    /// Shut the whole set down.
    Stop = 3,
    /// Hot-swap the named controller: a new generation in shadow, then a switch at a frame.
    /// Answered once the swap is done or aborted.
    Swap = 4,
}

/// One service in a [`SupervisorResponse`] or a [`HostStatus`].
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[type_name("dualcam::ServiceStatus@4")]
#[repr(C)]
pub struct ServiceStatus {
    /// The manifest's service name, NUL-padded UTF-8.
    pub name: [u8; NAME_BYTES],
    /// The host it runs on, NUL-padded UTF-8 (empty for a set on one host).
    pub host: [u8; NAME_BYTES],
    /// 1 for another host's service, as its supervisor reports it (its pid is that host's).
    pub remote: u8,
    /// Its process, 0 when none runs.
    pub pid: u32,
    /// The process's generation (controllers; 0 for the others).
    pub generation: u32,
    /// 0 down, 1 starting, 2 up, 3 waiting to restart, 4 unreachable (another host's
    /// service whose supervisor has not been heard from lately).
    pub state: u8,
    /// Restarts so far.
    pub restarts: u32,
    /// The core it is pinned to, −1 when unpinned.
    pub core_applied: i32,
    /// Its SCHED_FIFO priority, 0 under normal scheduling.
    pub priority_applied: i32,
    /// Loop iterations per second over the last second.
    pub loop_hz: f32,
    /// Deadline misses, as its heartbeat counts them.
    pub deadline_misses: u64,
    /// Items it dropped (its own loss counter).
    pub dropped: u64,
    /// Its warm standby's process, 0 when it has none.
    pub standby_pid: u32,
    /// The standby: 0 none, 1 starting (no heartbeat yet), 2 ready (promotable).
    pub standby_state: u8,
    /// The standby's generation (a controller's; 0 for the others).
    pub standby_generation: u32,
    /// Frames the standby's newest output is behind the active's (controllers: commands;
    /// −1 when not measured: a muted standby publishes nothing to compare).
    pub standby_lag_frames: i32,
    /// Age of the standby's latest heartbeat, ms (−1 without one).
    pub standby_beat_age_ms: i32,
    /// Standbys promoted so far (failovers).
    pub promotions: u32,
}

/// [`ServiceStatus::state`] of another host's service whose supervisor is not heard from.
pub const STATE_UNREACHABLE: u8 = 4;

impl ServiceStatus {
    /// Its warm standby in a few words: `-` without one, else its state, pid, a
    /// controller's generation and lag behind the active (frames), its heartbeat's age.
    pub fn standby_words(&self) -> String {
        let state = match self.standby_state {
            2 => "ready",
            1 => "starting",
            _ => return "-".into(),
        };
        let mut out = format!("{state} {}", self.standby_pid);
        if self.standby_generation > 0 {
            out += &format!(" g{}", self.standby_generation);
        }
        if self.standby_lag_frames >= 0 {
            out += &format!(" lag {}f", self.standby_lag_frames);
        }
        if self.standby_beat_age_ms >= 0 {
            out += &format!(" beat {}ms", self.standby_beat_age_ms);
        }
        out
    }

    /// Its state in a word: up, starting, backoff, unreachable or down.
    pub fn state_word(&self) -> &'static str {
        match self.state {
            2 => "up",
            1 => "starting",
            3 => "backoff",
            STATE_UNREACHABLE => "unreachable",
            _ => "down",
        }
    }
}

/// One host's supervisor's table (`supervisor/status`, a few times a second), for the
/// other host of a split set: the bridge carries it across.
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[type_name("dualcam::HostStatus@2")]
#[repr(C)]
pub struct HostStatus {
    /// The host, NUL-padded UTF-8.
    pub host: [u8; NAME_BYTES],
    /// Its supervisor's pid (a new one is a restarted set).
    pub pid: u32,
    /// Numbered from 0 by its supervisor.
    pub seq: u64,
    /// CLOCK_MONOTONIC stamp at publication.
    pub stamp_ns: u64,
    /// Valid entries of `services`.
    pub count: u8,
    /// Its services (the first `count`).
    pub services: [ServiceStatus; MAX_SERVICES],
}

/// A request to another host's supervisor (`supervisor/remote`), carried by the bridge: the
/// ground's `dualcam restart camera-onboard` goes to the vehicle's supervisor this way.
#[derive(
    Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[type_name("dualcam::HostRequest@1")]
#[repr(C)]
pub struct HostRequest {
    /// The host whose supervisor is asked, NUL-padded UTF-8.
    pub host: [u8; NAME_BYTES],
    /// The asking host, NUL-padded UTF-8.
    pub from: [u8; NAME_BYTES],
    /// [`SupervisorOp`] as u8 (only `Restart` is carried out).
    pub op: u8,
    /// The service, NUL-padded UTF-8.
    pub name: [u8; NAME_BYTES],
    /// The asker's number for it.
    pub id: u64,
    /// CLOCK_MONOTONIC stamp when asked.
    pub stamp_ns: u64,
}

/// The supervisor's promotion of a warm standby (`supervisor/promote`): the process `pid`,
/// started with `--standby` and publishing nothing but heartbeats, publishes from its next
/// input on. Every standby reads every promotion and acts only on its own pid.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::Promote@1")]
#[repr(C)]
pub struct Promote {
    /// The standby's process id.
    pub pid: u32,
    /// The supervisor's number for this promotion (from 1).
    pub id: u32,
    /// CLOCK_MONOTONIC stamp when the supervisor decided.
    pub stamp_ns: u64,
}

/// What a swap did, in a [`SupervisorResponse`].
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("dualcam::SwapReport@1")]
#[repr(C)]
pub struct SwapReport {
    /// The generation that was active before, and the new one.
    pub old_generation: u32,
    /// The new generation.
    pub new_generation: u32,
    /// The new process's pid.
    pub pid: u32,
    /// Poses both answered in shadow, and the healthy ones among them.
    pub shadow_compared: u32,
    /// The healthy ones among them.
    pub shadow_healthy: u32,
    /// The largest |u_new − u_old| on the same pose during the shadow, per channel.
    pub divergence: [f64; 4],
    /// The first seq the new generation flies (0 when no switch happened).
    pub switch_seq: u64,
    /// |u_new − u_old| on the switch frame itself: the bump the switch would add.
    pub switch_jump: [f64; 4],
    /// ms from the request to the new process's first heartbeat, and to the end.
    pub ready_ms: f32,
    /// ms from the request to the end of the swap.
    pub total_ms: f32,
}

/// The supervisor's answer.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("dualcam::SupervisorResponse@3")]
#[repr(C)]
pub struct SupervisorResponse {
    /// 1 when the request was carried out.
    pub ok: u8,
    /// 1 for a progress report of a long request (`Swap`): more responses follow.
    pub more: u8,
    /// What happened, NUL-padded UTF-8.
    pub message: [u8; 256],
    /// Valid entries of `services`.
    pub count: u8,
    /// Every service of the set (the first `count`).
    pub services: [ServiceStatus; MAX_SERVICES],
    /// End-to-end latency of the last second, µs.
    pub e2e_p50_us: f32,
    /// Its 99th percentile, µs.
    pub e2e_p99_us: f32,
    /// For `Swap`.
    pub swap: SwapReport,
}

impl Default for SupervisorResponse {
    fn default() -> Self {
        Self {
            ok: 0,
            more: 0,
            message: [0; 256],
            count: 0,
            services: [ServiceStatus::default(); MAX_SERVICES],
            e2e_p50_us: 0.0,
            e2e_p99_us: 0.0,
            swap: SwapReport::default(),
        }
    }
}

/// What the transmitter applies to the vehicle: published on the sim link for the plant
/// process (and for observers), once per emitted command or failsafe tick.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::Actuation@1")]
#[repr(C)]
pub struct Actuation {
    /// The command's trace with `transmitted_ns` set (for a failsafe tick: seq of the last
    /// forwarded command, capture 0).
    pub trace: Trace,
    /// Generation whose command this is (the active one).
    pub generation: u32,
    /// 1 when armed; disarmed, `forces` are zero.
    pub armed: u8,
    /// [`TransmitterPhase`] as u8.
    pub phase: u8,
    /// u1..u4 after eq. (32) and the rate limit.
    pub u: [f64; 4],
    /// Rotor forces F1..F4, N (eq. 18 inverted, saturated to the rotor range).
    pub forces: [f64; 4],
}

/// The transmitter's state machine, as it travels on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum TransmitterPhase {
    /// No command received yet.
    #[default]
    Waiting = 0,
    /// Forwarding the active generation.
    Forwarding = 1,
    /// Failsafe: holding hover thrust.
    FailsafeHold = 2,
    /// Failsafe: descending.
    FailsafeDescend = 3,
    /// Failsafe: motors cut.
    FailsafeCut = 4,
}

/// A request on the transmitter's control channel (`transmitter/control`). The supervisor (or
/// `dualcam`) sends it; the transmitter acknowledges by echoing `request_id` in its
/// [`TransmitterStatus`].
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::TransmitterControl@1")]
#[repr(C)]
pub struct TransmitterControl {
    /// Chosen by the sender, echoed in the status once applied (0 is never acknowledged).
    pub request_id: u64,
    /// [`ControlOp`] as u8.
    pub op: u8,
    /// For [`ControlOp::SwitchAt`]: the generation to make active.
    pub generation: u32,
    /// For [`ControlOp::SwitchAt`]: the first frame seq whose command comes from `generation`.
    pub from_seq: u64,
}

/// Operations of the transmitter's control channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum ControlOp {
    /// Nothing (a zeroed message).
    #[default]
    None = 0,
    /// Arm the vehicle.
    Arm = 1,
    /// Disarm: only the disarmed channel values are emitted.
    Disarm = 2,
    /// Forward `generation` from frame `from_seq` on.
    SwitchAt = 3,
}

/// The transmitter's state, published on every change and a few times per second
/// (`transmitter/status`, history 1 so a late reader gets the latest).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::TransmitterStatus@1")]
#[repr(C)]
pub struct TransmitterStatus {
    /// CLOCK_MONOTONIC stamp.
    pub stamp_ns: u64,
    /// The `request_id` of the last control request applied.
    pub last_request_id: u64,
    /// 1 when the last request was refused (a bad op or generation).
    pub last_request_refused: u8,
    /// 1 when armed.
    pub armed: u8,
    /// [`TransmitterPhase`] as u8.
    pub phase: u8,
    /// Active generation.
    pub active_generation: u32,
    /// Pending switch: generation (0 when none) and its first seq.
    pub pending_generation: u32,
    /// The pending switch's first seq.
    pub pending_from_seq: u64,
    /// Seq of the last forwarded command.
    pub last_seq: u64,
    /// Commands forwarded, of other generations (shadow), dropped (NaN/invalid), older than
    /// the last forwarded (stale), and failsafe entries.
    pub forwarded: u64,
    /// Commands of other generations (in shadow).
    pub shadow: u64,
    /// Commands dropped as invalid (NaN, `valid = 0`).
    pub dropped_invalid: u64,
    /// Commands older than the last forwarded.
    pub stale: u64,
    /// Failsafe entries.
    pub failsafe_entries: u64,
    /// Serial frames written and serial faults, summed over the outputs.
    pub serial_written: u64,
    /// Serial faults, summed over the outputs.
    pub serial_faults: u64,
    /// Outputs whose serial link is down now.
    pub serial_down: u32,
}

/// A service's sign of life, published a few times per second.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    ZeroCopySend,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[type_name("dualcam::Heartbeat@2")]
#[repr(C)]
pub struct Heartbeat {
    /// Service kind, NUL-padded UTF-8 (e.g. "camera").
    #[serde(with = "name_text")]
    #[schemars(with = "String")]
    pub service: [u8; NAME_BYTES],
    /// Instance name, NUL-padded UTF-8 (e.g. "camera@ground").
    #[serde(with = "name_text")]
    #[schemars(with = "String")]
    pub instance: [u8; NAME_BYTES],
    /// Process id.
    pub pid: u32,
    /// Generation (controllers; 0 for other services).
    pub generation: u32,
    /// Loop iterations that processed input or a tick.
    pub cycles: u64,
    /// Deadlines missed since start.
    pub deadline_misses: u64,
    /// Core asked for, −1 when none.
    pub core_requested: i32,
    /// Core actually pinned to, −1 when not pinned (refused or not asked).
    pub core_applied: i32,
    /// SCHED_FIFO priority asked for, 0 when none.
    pub priority_requested: i32,
    /// SCHED_FIFO priority actually applied, 0 when normal scheduling.
    pub priority_applied: i32,
    /// CLOCK_MONOTONIC stamp at publication.
    pub stamp_ns: u64,
    /// Service-specific counter (frames published, commands transmitted…).
    pub produced: u64,
    /// Service-specific loss counter (frames dropped, invalid inputs…).
    pub dropped: u64,
    /// The process's count of its heartbeats, 1 for its first: a gap is a heartbeat lost
    /// (0 when not counted: recordings made before `Heartbeat@2`). Many processes share
    /// the topic, so a gap is one of a (instance, pid)'s.
    #[serde(default)]
    pub seq: u64,
}

impl Default for Heartbeat {
    fn default() -> Self {
        Self {
            service: [0; NAME_BYTES],
            instance: [0; NAME_BYTES],
            pid: 0,
            generation: 0,
            cycles: 0,
            deadline_misses: 0,
            core_requested: -1,
            core_applied: -1,
            priority_requested: 0,
            priority_applied: 0,
            stamp_ns: 0,
            produced: 0,
            dropped: 0,
            seq: 0,
        }
    }
}

/// A name field as text in serialised forms (JSON), the fixed bytes on the wire.
mod name_text {
    use super::{NAME_BYTES, fixed_name, name_str};
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &[u8; NAME_BYTES], s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&name_str(v))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[u8; NAME_BYTES], D::Error> {
        let text = String::deserialize(d)?;
        if text.len() > NAME_BYTES {
            return Err(serde::de::Error::custom(format!(
                "a name of {} bytes; at most {NAME_BYTES}",
                text.len()
            )));
        }
        Ok(fixed_name(&text))
    }
}

/// Copies `s` into a NUL-padded fixed field, truncated at a character boundary.
pub fn fixed_text<const N: usize>(s: &str) -> [u8; N] {
    let mut out = [0u8; N];
    let mut end = s.len().min(N);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&s.as_bytes()[..end]);
    out
}

/// Reads a NUL-padded fixed field; invalid UTF-8 is replaced, never trusted.
pub fn text_str<const N: usize>(field: &[u8; N]) -> String {
    let end = field.iter().position(|&b| b == 0).unwrap_or(N);
    String::from_utf8_lossy(&field[..end]).into_owned()
}

/// [`fixed_text`] for the name fields.
pub fn fixed_name(s: &str) -> [u8; NAME_BYTES] {
    fixed_text(s)
}

/// [`text_str`] for the name fields.
pub fn name_str(field: &[u8; NAME_BYTES]) -> String {
    text_str(field)
}

impl Heartbeat {
    /// The instance name.
    pub fn instance_name(&self) -> String {
        name_str(&self.instance)
    }
    /// The service kind.
    pub fn service_name(&self) -> String {
        name_str(&self.service)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_holds_a_full_vga_yuyv_image() {
        assert_eq!(FRAME_MAX_BYTES, 614_400);
        assert!(core::mem::size_of::<Frame>() >= FRAME_MAX_BYTES);
        assert!(core::mem::size_of::<Frame>() < FRAME_MAX_BYTES + 256);
    }

    #[test]
    fn merge_takes_earliest_capture_and_latest_tracked() {
        let a = Trace {
            seq: 3,
            capture_ns: 100,
            publish_ns: 150,
            tracked_ns: 400,
            ..Trace::default()
        };
        let b = Trace {
            seq: 3,
            capture_ns: 90,
            publish_ns: 200,
            tracked_ns: 300,
            ..Trace::default()
        };
        let m = a.merge(&b).unwrap();
        assert_eq!(m.capture_ns, 90);
        assert_eq!(m.publish_ns, 200);
        assert_eq!(m.tracked_ns, 400);
        assert!(a.merge(&Trace { seq: 4, ..b }).is_none());
        // an unset capture stamp does not win the minimum
        let c = Trace { capture_ns: 0, ..b };
        assert_eq!(a.merge(&c).unwrap().capture_ns, 100);
    }

    #[test]
    fn stages_need_both_stamps_in_order() {
        assert_eq!(stage(10, 25), Some(15));
        assert_eq!(stage(0, 25), None);
        assert_eq!(stage(30, 25), None);
    }

    #[test]
    fn names_round_trip_and_truncate_on_char_boundary() {
        assert_eq!(name_str(&fixed_name("camera@ground")), "camera@ground");
        let long = "é".repeat(40);
        let s = name_str(&fixed_name(&long));
        assert_eq!(s.chars().count(), 16);
    }

    #[test]
    fn the_json_form_round_trips_bit_for_bit() {
        let tricky = [
            0.1 + 0.2,
            1.0 / 3.0,
            -0.0,
            f64::MIN_POSITIVE,
            5e-324,
            f64::MAX,
            -1.3827120013451055,
            9.80665,
        ];
        for (i, &x) in tricky.iter().enumerate() {
            let p = PoseEstimate {
                trace: Trace::new(i as u64, 17),
                position: [x, -x, x * 1e-7],
                rotation: [x; 9],
                // f64::MAX is no f32: JSON has no infinity (nor NaN: they are written null)
                quality: if (x as f32).is_finite() {
                    x as f32
                } else {
                    0.5
                },
                ..PoseEstimate::default()
            };
            let back: PoseEstimate =
                serde_json::from_str(&serde_json::to_string(&p).unwrap()).unwrap();
            for (a, b) in p.position.iter().zip(&back.position) {
                assert_eq!(a.to_bits(), b.to_bits(), "{x:e}");
            }
            assert_eq!(p.quality.to_bits(), back.quality.to_bits());
        }
        let h = Heartbeat {
            instance: fixed_name("camera@ground"),
            ..Heartbeat::default()
        };
        let j = serde_json::to_value(h).unwrap();
        assert_eq!(j["instance"], "camera@ground", "names are text");
        let back: Heartbeat = serde_json::from_value(j).unwrap();
        assert_eq!(back, h);
        let long = serde_json::json!({"instance": "x".repeat(40)});
        let mut v = serde_json::to_value(Heartbeat::default()).unwrap();
        v["instance"] = long["instance"].clone();
        assert!(
            serde_json::from_value::<Heartbeat>(v).is_err(),
            "too long a name is refused"
        );
    }

    #[test]
    fn camera_ids_decode() {
        assert_eq!(CameraId::from_u8(1), Some(CameraId::Onboard));
        assert_eq!(CameraId::from_u8(9), None);
        assert_eq!(FlightMode::from_u8(6), Some(FlightMode::Land));
        assert_eq!(FlightMode::from_u8(200), None);
        assert_eq!(
            ControllerKind::from_u8(1),
            Some(ControllerKind::Backstepping)
        );
    }
}

#[cfg(test)]
mod frame_header_tests {
    use super::*;

    #[test]
    fn a_written_header_reads_back_whole_and_leaves_the_pixels() {
        let mut slot = Box::new(std::mem::MaybeUninit::<Frame>::zeroed());
        // SAFETY: the slot is zeroed, every byte initialised.
        unsafe { (*Frame::pixels_of(&mut slot))[7] = 9 };
        let mut h = FrameHeader::yuyv(CameraId::Onboard, 320, 240, Trace::new(5, 77));
        h.head.pan_deg = 12.5;
        h.sim_time_ns = 3;
        h.write(&mut slot);
        // SAFETY: every field is written (the header above, the pixels zeroed).
        let f = unsafe { slot.assume_init_ref() };
        assert_eq!(f.header(), h);
        assert_eq!((f.stride, f.len), (640, 640 * 240));
        assert_eq!(f.data[7], 9, "the pixels are not the header's");
    }
}
