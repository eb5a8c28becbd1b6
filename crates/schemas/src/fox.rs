//! Foxglove's well-known messages made from dualcam's: the blobs as image annotations, the
//! pose and the truth as transforms, and each actuation's latency per stage as a JSON
//! sample for plots. The recorder writes them into its files and the live view serves them,
//! so a layout made on a recording works on a live set and the reverse.

use dualcam_ipc::{BlobList, PlantState, PoseEstimate, RoverMotion, RoverState, Trace, stage};
use foxglove::messages as fg;
use serde::Serialize;

use crate::clock::Clock;

/// The channel of a camera's blob overlays (`/blobs/ground/annotations`).
pub fn annotations_channel(blobs_topic: &str) -> String {
    format!("/{blobs_topic}/annotations")
}

/// The channel of the estimated pose as a transform `world` → `body_estimate`.
pub const POSE_TRANSFORM: &str = "/pose/transform";

/// The channel of the plant's truth as a transform `world` → `body_truth`.
pub const PLANT_TRANSFORM: &str = "/plant/transform";

/// The channel of the robot's frames as transforms `world` → `rover` (its truth) and
/// `world` → `rover_odometry` (where its wheels put it).
pub const ROVER_TRANSFORM: &str = "/rover/transform";

/// The channel of the robot and its landing platform as a scene in the `rover` frame.
pub const ROVER_SCENE: &str = "/rover/scene";

/// The robot's scene is sent with every this-many-th of its states (10 Hz of 240).
pub const ROVER_SCENE_EVERY: u64 = 24;

/// The frame a pose is in: `rover` when a robot carries the ground camera, else `world`.
pub fn pose_frame(robot: bool) -> &'static str {
    if robot { "rover" } else { "world" }
}

/// The channel of the per-actuation latency samples.
pub const LATENCY_CHANNEL: &str = "/latency";

/// The schema name of [`LatencySample`].
pub const LATENCY_SCHEMA: &str = "dualcam.LatencySample";

/// One actuation's latency, µs: end to end and per stage (absent when a stamp is).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, schemars::JsonSchema)]
pub struct LatencySample {
    /// The frame's sequence number.
    pub seq: u64,
    /// Capture to the write to the vehicle link.
    pub end_to_end_us: f64,
    /// Capture to the camera's publish.
    pub camera_us: Option<f64>,
    /// Publish to the blob list.
    pub tracker_us: Option<f64>,
    /// Blobs to the pose.
    pub estimator_us: Option<f64>,
    /// Pose to the command.
    pub controller_us: Option<f64>,
    /// Command to the link.
    pub transmitter_us: Option<f64>,
}

impl LatencySample {
    /// The sample of `t`, when it has both ends (a failsafe tick has no capture).
    pub fn of(t: &Trace) -> Option<Self> {
        let us = |a, b| stage(a, b).map(|ns| ns as f64 / 1e3);
        Some(Self {
            seq: t.seq,
            end_to_end_us: us(t.capture_ns, t.transmitted_ns)?,
            camera_us: us(t.capture_ns, t.publish_ns),
            tracker_us: us(t.publish_ns, t.tracked_ns),
            estimator_us: us(t.tracked_ns, t.estimated_ns),
            controller_us: us(t.estimated_ns, t.controlled_ns),
            transmitter_us: us(t.controlled_ns, t.transmitted_ns),
        })
    }
}

/// The JSON Schema of [`LatencySample`].
pub fn latency_schema() -> Vec<u8> {
    serde_json::to_vec(&schemars::schema_for!(LatencySample)).unwrap_or_else(|_| b"{}".to_vec())
}

/// A Foxglove timestamp of a realtime instant.
pub fn timestamp(unix_ns: u64) -> fg::Timestamp {
    fg::Timestamp::new(
        (unix_ns / 1_000_000_000).min(u64::from(u32::MAX)) as u32,
        (unix_ns % 1_000_000_000) as u32,
    )
}

/// `world` → `child` at position `p` (m) and rotation `r` (body → world).
pub fn transform(
    unix_ns: u64,
    child: &str,
    p: [f64; 3],
    r: &nalgebra::Matrix3<f64>,
) -> fg::FrameTransform {
    transform_in(unix_ns, "world", child, p, r)
}

/// `parent` → `child` at position `p` (m) and rotation `r` (child → parent).
pub fn transform_in(
    unix_ns: u64,
    parent: &str,
    child: &str,
    p: [f64; 3],
    r: &nalgebra::Matrix3<f64>,
) -> fg::FrameTransform {
    let q = nalgebra::UnitQuaternion::from_matrix(r);
    fg::FrameTransform {
        timestamp: Some(timestamp(unix_ns)),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(fg::Vector3 {
            x: p[0],
            y: p[1],
            z: p[2],
        }),
        rotation: Some(fg::Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        }),
    }
}

/// The estimated pose as a transform from `parent` ([`pose_frame`]), stamped at its
/// capture.
pub fn pose_transform(p: &PoseEstimate, clock: Clock, parent: &str) -> fg::FrameTransform {
    let r = nalgebra::Matrix3::from_row_slice(&p.rotation);
    transform_in(
        clock.unix(p.trace.capture_ns, 0),
        parent,
        "body_estimate",
        p.position,
        &r,
    )
}

/// The robot's frames as transforms from `world`: `rover` (its truth, when known) and
/// `rover_odometry`, stamped at its publication (`fallback` when unstamped).
pub fn rover_transforms(r: &RoverState, clock: Clock, fallback: u64) -> Vec<fg::FrameTransform> {
    let t = clock.unix(r.stamp_ns, fallback);
    let of = |child: &str, m: &RoverMotion| {
        let rz = nalgebra::Rotation3::from_axis_angle(&nalgebra::Vector3::z_axis(), m.yaw);
        transform(t, child, m.origin, rz.matrix())
    };
    let mut out = Vec::with_capacity(2);
    if r.truth_known == 1 {
        out.push(of("rover", &r.truth));
    }
    out.push(of("rover_odometry", &r.odometry));
    out
}

/// The robot as a scene in its frame `rover`: the landing platform (a 2 cm slab under its
/// top) and the body under it down to the floor (the lens is R's origin, `truth`'s height
/// above the floor).
pub fn rover_scene(r: &RoverState, clock: Clock, fallback: u64) -> fg::SceneUpdate {
    let ts = timestamp(clock.unix(r.stamp_ns, fallback));
    let [sx, sy, top] = r.platform;
    let floor = -r.truth.origin[2].max(0.0);
    let cube = |z: f64, h: f64, shrink: f64, c: [f64; 4]| fg::CubePrimitive {
        pose: Some(fg::Pose {
            position: Some(fg::Vector3 { x: 0.0, y: 0.0, z }),
            orientation: Some(fg::Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            }),
        }),
        size: Some(fg::Vector3 {
            x: sx * shrink,
            y: sy * shrink,
            z: h,
        }),
        color: Some(fg::Color {
            r: c[0],
            g: c[1],
            b: c[2],
            a: c[3],
        }),
    };
    let body_h = (top - 0.02 - floor).max(0.0);
    fg::SceneUpdate {
        deletions: Vec::new(),
        entities: vec![fg::SceneEntity {
            timestamp: Some(ts),
            frame_id: "rover".into(),
            id: "robot".into(),
            frame_locked: true,
            cubes: vec![
                cube(top - 0.01, 0.02, 1.0, [0.2, 0.6, 0.9, 0.9]),
                cube(floor + body_h / 2.0, body_h, 0.7, [0.3, 0.3, 0.3, 0.6]),
            ],
            ..Default::default()
        }],
    }
}

/// The plant's truth as a transform, stamped at its step (`fallback` when unstamped).
pub fn truth_transform(s: &PlantState, clock: Clock, fallback: u64) -> fg::FrameTransform {
    let r = dualcam_model::frames::rotation(
        s.yaw_pitch_roll[0],
        s.yaw_pitch_roll[1],
        s.yaw_pitch_roll[2],
    );
    transform(
        clock.unix(s.stamp_ns, fallback),
        "body_truth",
        s.position,
        &r,
    )
}

/// A camera's blobs as circles and labels over its image, stamped at the capture.
/// `scale` maps the blob's pixel coordinates to the image's (0.5 for a half-size view).
pub fn annotations(b: &BlobList, unix_ns: u64, scale: f64) -> fg::ImageAnnotations {
    let ts = timestamp(unix_ns);
    let circles = b
        .blobs()
        .iter()
        .map(|blob| fg::CircleAnnotation {
            timestamp: Some(ts),
            position: Some(fg::Point2 {
                x: f64::from(blob.u) * scale,
                y: f64::from(blob.v) * scale,
            }),
            diameter: 2.0
                * (f64::from(blob.area) / std::f64::consts::PI)
                    .sqrt()
                    .max(2.0)
                * scale,
            thickness: 2.0,
            fill_color: None,
            outline_color: Some(class_colour(blob.class)),
            metadata: Vec::new(),
        })
        .collect();
    let texts = b
        .blobs()
        .iter()
        .map(|blob| fg::TextAnnotation {
            timestamp: Some(ts),
            position: Some(fg::Point2 {
                x: f64::from(blob.u) * scale + 6.0,
                y: f64::from(blob.v) * scale - 6.0,
            }),
            text: format!("blob {}", u32::from(blob.class) + 1),
            font_size: 12.0,
            text_color: Some(class_colour(blob.class)),
            background_color: None,
            metadata: Vec::new(),
        })
        .collect();
    fg::ImageAnnotations {
        timestamp: Some(ts),
        circles,
        points: Vec::new(),
        texts,
        metadata: Vec::new(),
    }
}

/// A colour per blob class, for the overlays.
pub fn class_colour(class: u8) -> fg::Color {
    const C: [(f64, f64, f64); 6] = [
        (1.0, 0.2, 0.2),
        (0.2, 0.9, 0.2),
        (0.3, 0.5, 1.0),
        (1.0, 0.9, 0.1),
        (0.9, 0.3, 0.9),
        (0.2, 0.9, 0.9),
    ];
    let (r, g, b) = C[usize::from(class) % C.len()];
    fg::Color { r, g, b, a: 1.0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualcam_ipc::Blob;

    #[test]
    fn a_sample_needs_both_ends_and_names_each_stage() {
        let mut t = Trace::new(7, 1_000_000);
        assert_eq!(LatencySample::of(&t), None);
        t.publish_ns = 1_100_000;
        t.tracked_ns = 1_300_000;
        t.estimated_ns = 1_350_000;
        t.controlled_ns = 1_360_000;
        t.transmitted_ns = 1_400_000;
        let s = LatencySample::of(&t).unwrap();
        assert_eq!(s.seq, 7);
        assert_eq!(s.end_to_end_us, 400.0);
        assert_eq!(s.camera_us, Some(100.0));
        assert_eq!(s.tracker_us, Some(200.0));
        assert_eq!(s.transmitter_us, Some(40.0));
        // a stamp out of order is no stage
        t.estimated_ns = 1_200_000;
        assert_eq!(LatencySample::of(&t).unwrap().estimator_us, None);
        let schema = String::from_utf8(latency_schema()).unwrap();
        assert!(schema.contains("end_to_end_us"), "{schema}");
    }

    #[test]
    fn annotations_follow_the_blobs_and_the_scale() {
        let mut b = BlobList::default();
        b.blobs[0] = Blob {
            u: 100.0,
            v: 50.0,
            area: 314,
            class: 1,
            ..Blob::default()
        };
        b.count = 1;
        let full = annotations(&b, 1_500_000_000, 1.0);
        let half = annotations(&b, 1_500_000_000, 0.5);
        assert_eq!(full.circles.len(), 1);
        let p = full.circles[0].position.unwrap();
        assert_eq!((p.x, p.y), (100.0, 50.0));
        let q = half.circles[0].position.unwrap();
        assert_eq!((q.x, q.y), (50.0, 25.0));
        assert!((full.circles[0].diameter - 20.0).abs() < 0.1);
        assert!((half.circles[0].diameter - 10.0).abs() < 0.1);
        assert_eq!(full.texts[0].text, "blob 2");
        assert_eq!(full.timestamp.unwrap(), fg::Timestamp::new(1, 500_000_000));
    }

    #[test]
    fn a_level_pose_is_the_identity_quaternion() {
        let t = transform(0, "body", [1.0, 2.0, 3.0], &nalgebra::Matrix3::identity());
        let q = t.rotation.unwrap();
        assert_eq!((q.x, q.y, q.z, q.w), (0.0, 0.0, 0.0, 1.0));
        assert_eq!(t.translation.unwrap().z, 3.0);
        assert_eq!(t.parent_frame_id, "world");
    }
}
