//! Service names, in one place. Every name is `dualcam/<deployment>/<topic>`, so two
//! deployments on one host (or two tests) never share a service even with the same iceoryx2
//! prefix; tests additionally use their own prefix and root.

/// The simulation's common camera trigger: [`crate::Trigger`].
pub const TRIGGER: &str = "trigger";
/// Frames of the ground camera.
pub const FRAMES_GROUND: &str = "frames/ground";
/// Frames of the on-board camera.
pub const FRAMES_ONBOARD: &str = "frames/onboard";
/// Blob lists of the ground camera's tracker.
pub const BLOBS_GROUND: &str = "blobs/ground";
/// Blob lists of the on-board camera's tracker.
pub const BLOBS_ONBOARD: &str = "blobs/onboard";
/// Pose estimates.
pub const POSE: &str = "pose";
/// The IMU's samples: [`crate::Imu`] (the simulated plant's, or the flight controller's).
pub const IMU: &str = "imu";
/// The fusing estimator's state at the IMU rate: [`crate::FusedState`].
pub const FUSED: &str = "fused";
/// Controller commands (all generations; the transmitter arbitrates).
pub const COMMAND: &str = "command";
/// Controller internal state for hot swap.
pub const CONTROLLER_STATE: &str = "controller/state";
/// Rotor forces from the transmitter's sim link to the plant.
pub const ACTUATION: &str = "actuation";
/// Every command the transmitter forwarded, as it went out ([`crate::Actuation`], its trace
/// stamped `transmitted_ns`), whatever its outputs (sim link, serial, a firmware's RC
/// input): the source of the end-to-end latency.
pub const TRANSMITTED: &str = "transmitted";
/// The transmitter's control channel: [`crate::TransmitterControl`].
pub const TRANSMITTER_CONTROL: &str = "transmitter/control";
/// The transmitter's status: [`crate::TransmitterStatus`].
pub const TRANSMITTER_STATUS: &str = "transmitter/status";
/// Plant truth: [`crate::PlantState`].
pub const PLANT: &str = "plant";
/// The ground robot that carries the ground camera: [`crate::RoverState`].
pub const ROVER: &str = "rover";
/// The supervisor's control service (request-response).
pub const SUPERVISOR_CONTROL: &str = "supervisor/control";
/// A host's supervisor's table, for the other hosts of a split set: [`crate::HostStatus`].
pub const SUPERVISOR_STATUS: &str = "supervisor/status";
/// Requests to another host's supervisor: [`crate::HostRequest`].
pub const SUPERVISOR_REMOTE: &str = "supervisor/remote";
/// The supervisor's promotion of a warm standby: [`crate::Promote`] (the standby, started
/// with `--standby`, publishes nothing but heartbeats until it reads its own pid here).
pub const SUPERVISOR_PROMOTE: &str = "supervisor/promote";
/// Heartbeats of every service.
pub const HEARTBEAT: &str = "heartbeat";
/// The recorder's progress: [`crate::RecorderProgress`].
pub const RECORDER_PROGRESS: &str = "recorder/progress";
/// The ground camera's pan/tilt head: its measured angles, [`crate::HeadState`].
pub const HEAD_STATE: &str = "head/state";
/// Where the head is told to go: [`crate::HeadCommand`].
pub const HEAD_COMMAND: &str = "head/command";
/// The flight controller's firmware as read back: [`crate::FcStatus`].
pub const FC_STATUS: &str = "fc/status";
/// The two-process frame relay of the foundation demo.
pub const RELAY_FRAMES: &str = "relay/frames";

/// The full service name of `topic` in `deployment`.
pub fn service(deployment: &str, topic: &str) -> String {
    format!("dualcam/{deployment}/{topic}")
}

/// The frames topic of a camera.
pub fn frames(camera: crate::CameraId) -> &'static str {
    match camera {
        crate::CameraId::Ground => FRAMES_GROUND,
        crate::CameraId::Onboard => FRAMES_ONBOARD,
    }
}

/// The blobs topic of a camera.
pub fn blobs(camera: crate::CameraId) -> &'static str {
    match camera {
        crate::CameraId::Ground => BLOBS_GROUND,
        crate::CameraId::Onboard => BLOBS_ONBOARD,
    }
}
