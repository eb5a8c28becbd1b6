//! The topics a recording holds, their MCAP channels and schemas, and the message forms.
//!
//! Every dualcam topic `T` is one MCAP channel `/T` of JSON messages whose schema is the
//! message type's JSON Schema (`dualcam.<Type>`, schema encoding `jsonschema`): the exact
//! message, every float round-tripping bit for bit, from which a replay publishes again.
//! A frame's channel `/frames/<camera>/header` holds its header and trace for every frame;
//! its image, when the frame policy keeps it, goes to `/frames/<camera>` as Foxglove's
//! `foxglove.RawImage` (protobuf, encoding `yuyv`, the bytes as captured). Beside those,
//! for viewers: the blobs as `foxglove.ImageAnnotations` (`/blobs/<camera>/annotations`),
//! the pose and the truth as `foxglove.FrameTransform` (`/pose/transform`,
//! `/plant/transform`: `world` to `body_estimate`, `body_truth`). The supervisor's events
//! are `/supervisor/events` (JSON, `dualcam.SupervisorEvent`).
//!
//! Each message's MCAP `sequence` is its seq where it has one (frames, blobs, poses,
//! commands, triggers, actuations, the plant's truth, the robot's states; heartbeats carry each process's own,
//! so theirs rises per process, not per channel), its log time the recorder's receipt (CLOCK_REALTIME, ns) and its
//! publish time the publisher's stamp on the same clock.

use dualcam_ipc::{
    Actuation, BlobList, ControlCommand, ControllerState, FRAME_MAX_BYTES, Frame, HeadAngles,
    Heartbeat, PlantState, PoseEstimate, RoverState, Trace, TransmitterControl, TransmitterStatus,
    Trigger, names,
};
use serde::{Deserialize, Serialize};

/// What a topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// [`Frame`]s (header channel and image channel).
    Frames,
    /// [`BlobList`]s.
    Blobs,
    /// [`PoseEstimate`]s.
    Pose,
    /// [`ControlCommand`]s.
    Command,
    /// [`ControllerState`]s.
    ControllerState,
    /// [`PlantState`]s.
    Plant,
    /// [`Trigger`]s.
    Trigger,
    /// [`RoverState`]s.
    Rover,
    /// [`Actuation`]s.
    Actuation,
    /// [`TransmitterStatus`].
    TxStatus,
    /// [`TransmitterControl`].
    TxControl,
    /// [`Heartbeat`]s.
    Heartbeat,
}

/// One recordable topic.
#[derive(Debug, Clone, Copy)]
pub struct TopicInfo {
    /// The dualcam topic (`frames/ground`).
    pub topic: &'static str,
    /// Its message.
    pub kind: Kind,
    /// Its seq counts up by one per message from one publisher, so a gap is a loss.
    pub seq_counted: bool,
}

/// Every topic a recorder can subscribe, in the order it opens them.
pub const TOPICS: &[TopicInfo] = &[
    t(names::TRIGGER, Kind::Trigger, true),
    t(names::FRAMES_GROUND, Kind::Frames, true),
    t(names::FRAMES_ONBOARD, Kind::Frames, true),
    t(names::BLOBS_GROUND, Kind::Blobs, true),
    t(names::BLOBS_ONBOARD, Kind::Blobs, true),
    t(names::POSE, Kind::Pose, false),
    t(names::COMMAND, Kind::Command, false),
    t(names::CONTROLLER_STATE, Kind::ControllerState, false),
    t(names::ACTUATION, Kind::Actuation, false),
    t(names::TRANSMITTER_STATUS, Kind::TxStatus, false),
    t(names::TRANSMITTER_CONTROL, Kind::TxControl, false),
    t(names::PLANT, Kind::Plant, true),
    t(names::ROVER, Kind::Rover, true),
    t(names::HEARTBEAT, Kind::Heartbeat, false),
];

const fn t(topic: &'static str, kind: Kind, seq_counted: bool) -> TopicInfo {
    TopicInfo {
        topic,
        kind,
        seq_counted,
    }
}

/// A heartbeat's counting process, `instance pid` (a restarted or promoted process counts
/// afresh under its own pid).
pub fn heartbeat_source(h: &Heartbeat) -> String {
    format!("{} {}", dualcam_ipc::name_str(&h.instance), h.pid)
}

/// The catalogue entry of `topic`.
pub fn info(topic: &str) -> Option<&'static TopicInfo> {
    TOPICS.iter().find(|i| i.topic == topic)
}

/// The MCAP channel of a dualcam topic's exact (JSON) messages.
pub fn channel(topic: &str) -> String {
    match info(topic).map(|i| i.kind) {
        Some(Kind::Frames) => format!("/{topic}/header"),
        _ => format!("/{topic}"),
    }
}

/// The dualcam topic of an exact-message channel, the inverse of [`channel`].
pub fn topic_of_channel(channel: &str) -> Option<&'static str> {
    TOPICS
        .iter()
        .map(|i| i.topic)
        .find(|t| self::channel(t) == channel)
}

/// The MCAP channel of a camera's images (`foxglove.RawImage`).
pub fn image_channel(frames_topic: &str) -> String {
    format!("/{frames_topic}")
}

/// The channel of the supervisor's events.
pub const EVENTS_CHANNEL: &str = "/supervisor/events";

/// A frame without its pixels: what `/frames/<camera>/header` holds for every frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct FrameHeader {
    /// Which camera ([`dualcam_ipc::CameraId`] as u8).
    pub camera: u8,
    /// FOURCC of the pixel format.
    pub pixel_format: u32,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Bytes per row.
    pub stride: u32,
    /// Bytes of pixel data.
    pub len: u32,
    /// Sequence number and stamps.
    pub trace: Trace,
    /// Simulated time of the capture, ns (0 for a real camera).
    pub sim_time_ns: u64,
    /// The pan/tilt head's angles at the capture (absent in recordings made before heads).
    #[serde(default)]
    pub head: HeadAngles,
    /// Whether the image was recorded (the frame policy kept it and a buffer was free).
    pub image: bool,
}

impl FrameHeader {
    /// The header of `f`.
    pub fn of(f: &Frame, image: bool) -> Self {
        Self {
            camera: f.camera,
            pixel_format: f.pixel_format,
            width: f.width,
            height: f.height,
            stride: f.stride,
            len: (f.len as usize).min(FRAME_MAX_BYTES) as u32,
            trace: f.trace,
            sim_time_ns: f.sim_time_ns,
            head: f.head,
            image,
        }
    }
}

/// One line of the supervisor's `events.log`, as recorded: the line's JSON object.
#[derive(Debug, Clone, Serialize, Deserialize, schemars::JsonSchema)]
#[schemars(title = "dualcam.SupervisorEvent")]
pub struct SupervisorEvent(pub serde_json::Map<String, serde_json::Value>);

/// A message on its way from the receiving thread to the writer.
#[derive(Debug, Clone)]
pub enum Msg {
    /// A frame's header and, when kept, its pixels.
    Frame(FrameHeader, Option<Vec<u8>>),
    /// A blob list.
    Blobs(BlobList),
    /// A pose.
    Pose(PoseEstimate),
    /// A command.
    Command(ControlCommand),
    /// A controller's state.
    ControllerState(Box<ControllerState>),
    /// Plant truth.
    Plant(PlantState),
    /// The robot carrying the ground camera.
    Rover(RoverState),
    /// A camera trigger.
    Trigger(Trigger),
    /// An actuation.
    Actuation(Actuation),
    /// The transmitter's status.
    TxStatus(TransmitterStatus),
    /// A transmitter control request.
    TxControl(TransmitterControl),
    /// A heartbeat.
    Heartbeat(Heartbeat),
}

impl Msg {
    /// The message's seq, where it has one.
    pub fn seq(&self) -> Option<u64> {
        match self {
            Msg::Frame(h, _) => Some(h.trace.seq),
            Msg::Blobs(b) => Some(b.trace.seq),
            Msg::Pose(p) => Some(p.trace.seq),
            Msg::Command(c) => Some(c.trace.seq),
            Msg::Trigger(t) => Some(t.seq),
            Msg::Actuation(a) => Some(a.trace.seq),
            // counted since PlantState@2; an older recording's 0 is no seq
            Msg::Plant(p) if p.seq > 0 => Some(p.seq),
            Msg::Rover(r) => Some(r.seq),
            // counted since Heartbeat@2, a process's own count (see `source`)
            Msg::Heartbeat(h) if h.seq > 0 => Some(h.seq),
            _ => None,
        }
    }

    /// Who counts the message's seq where many publishers share its topic (heartbeats: a
    /// process, `instance pid`); `None` where the topic's one publisher counts it.
    pub fn source(&self) -> Option<String> {
        match self {
            Msg::Heartbeat(h) if h.seq > 0 => Some(heartbeat_source(h)),
            _ => None,
        }
    }

    /// The publisher's stamp (CLOCK_MONOTONIC ns), 0 when the message has none.
    pub fn stamp_ns(&self) -> u64 {
        match self {
            Msg::Frame(h, _) => h.trace.publish_ns,
            Msg::Blobs(b) => b.trace.tracked_ns,
            Msg::Pose(p) => p.trace.estimated_ns,
            Msg::Command(c) => c.trace.controlled_ns,
            Msg::Plant(p) => p.stamp_ns,
            Msg::Rover(r) => r.stamp_ns,
            Msg::Trigger(t) => t.capture_ns,
            Msg::Actuation(a) => a.trace.transmitted_ns,
            Msg::TxStatus(s) => s.stamp_ns,
            Msg::Heartbeat(h) => h.stamp_ns,
            Msg::ControllerState(_) | Msg::TxControl(_) => 0,
        }
    }

    /// The name of the message's schema (`dualcam.PoseEstimate`).
    pub fn schema_name(&self) -> &'static str {
        match self {
            Msg::Frame(..) => "dualcam.FrameHeader",
            Msg::Blobs(_) => "dualcam.BlobList",
            Msg::Pose(_) => "dualcam.PoseEstimate",
            Msg::Command(_) => "dualcam.ControlCommand",
            Msg::ControllerState(_) => "dualcam.ControllerState",
            Msg::Plant(_) => "dualcam.PlantState",
            Msg::Rover(_) => "dualcam.RoverState",
            Msg::Trigger(_) => "dualcam.Trigger",
            Msg::Actuation(_) => "dualcam.Actuation",
            Msg::TxStatus(_) => "dualcam.TransmitterStatus",
            Msg::TxControl(_) => "dualcam.TransmitterControl",
            Msg::Heartbeat(_) => "dualcam.Heartbeat",
        }
    }

    /// The exact message as JSON, and the name of its schema.
    pub fn json(&self) -> Result<(Vec<u8>, &'static str), serde_json::Error> {
        let bytes = match self {
            Msg::Frame(h, _) => serde_json::to_vec(h)?,
            Msg::Blobs(m) => serde_json::to_vec(m)?,
            Msg::Pose(m) => serde_json::to_vec(m)?,
            Msg::Command(m) => serde_json::to_vec(m)?,
            Msg::ControllerState(m) => serde_json::to_vec(m)?,
            Msg::Plant(m) => serde_json::to_vec(m)?,
            Msg::Rover(m) => serde_json::to_vec(m)?,
            Msg::Trigger(m) => serde_json::to_vec(m)?,
            Msg::Actuation(m) => serde_json::to_vec(m)?,
            Msg::TxStatus(m) => serde_json::to_vec(m)?,
            Msg::TxControl(m) => serde_json::to_vec(m)?,
            Msg::Heartbeat(m) => serde_json::to_vec(m)?,
        };
        Ok((bytes, self.schema_name()))
    }
}

/// The JSON Schema of the exact messages of schema `name` (`dualcam.PoseEstimate`), as the
/// bytes of an MCAP schema record.
pub fn json_schema(name: &str) -> Option<Vec<u8>> {
    fn of<T: schemars::JsonSchema>(name: &str) -> Vec<u8> {
        let mut s = schemars::schema_for!(T);
        s.insert("title".into(), name.into());
        serde_json::to_vec(&s).unwrap_or_default()
    }
    Some(match name {
        "dualcam.FrameHeader" => of::<FrameHeader>(name),
        "dualcam.BlobList" => of::<BlobList>(name),
        "dualcam.PoseEstimate" => of::<PoseEstimate>(name),
        "dualcam.ControlCommand" => of::<ControlCommand>(name),
        "dualcam.ControllerState" => of::<ControllerState>(name),
        "dualcam.PlantState" => of::<PlantState>(name),
        "dualcam.RoverState" => of::<RoverState>(name),
        "dualcam.Trigger" => of::<Trigger>(name),
        "dualcam.Actuation" => of::<Actuation>(name),
        "dualcam.TransmitterStatus" => of::<TransmitterStatus>(name),
        "dualcam.TransmitterControl" => of::<TransmitterControl>(name),
        "dualcam.Heartbeat" => of::<Heartbeat>(name),
        "dualcam.SupervisorEvent" => of::<SupervisorEvent>(name),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channels_map_back_to_their_topics() {
        for i in TOPICS {
            assert_eq!(topic_of_channel(&channel(i.topic)), Some(i.topic));
        }
        assert_eq!(channel("frames/ground"), "/frames/ground/header");
        assert_eq!(image_channel("frames/ground"), "/frames/ground");
        assert_eq!(topic_of_channel("/frames/ground"), None);
    }

    #[test]
    fn every_exact_message_has_a_json_schema() {
        let msgs = [
            Msg::Blobs(BlobList::default()),
            Msg::Pose(PoseEstimate::default()),
            Msg::Command(ControlCommand::default()),
            Msg::ControllerState(Box::default()),
            Msg::Plant(PlantState::default()),
            Msg::Rover(RoverState::default()),
            Msg::Trigger(Trigger::default()),
            Msg::Actuation(Actuation::default()),
            Msg::TxStatus(TransmitterStatus::default()),
            Msg::TxControl(TransmitterControl::default()),
            Msg::Heartbeat(Heartbeat::default()),
        ];
        for m in msgs {
            let (_, name) = m.json().unwrap();
            let schema: serde_json::Value =
                serde_json::from_slice(&json_schema(name).unwrap()).unwrap();
            assert_eq!(schema["title"], name);
            assert_eq!(schema["type"], "object", "{name}");
        }
        let s: serde_json::Value =
            serde_json::from_slice(&json_schema("dualcam.PoseEstimate").unwrap()).unwrap();
        assert!(s["properties"]["rotation"].is_object());
        assert!(json_schema("dualcam.Nothing").is_none());
    }
}
