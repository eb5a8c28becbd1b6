//! The MCAP file of a recording: channels registered as their first message comes, exact
//! JSON messages beside Foxglove's well-known schemas, attachments, metadata, and the
//! recorder's counts in the summary metadata at the end.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use dualcam_ipc::{BlobList, CameraId};
use foxglove::Encode;
use foxglove::messages as fg;

use crate::fox;
use crate::policy::{Compress, Tally};
use crate::topics::{self, EVENTS_CHANNEL, FrameHeader, Msg};

/// Failures of the file, each naming it.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// The file cannot be created or written.
    #[error("recording {path}: {source}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The `mcap` crate's error.
        source: mcap::McapError,
    },
    /// A message does not encode (a NaN in JSON is written as null; this is anything worse).
    #[error("recording {path}: encoding a {what}: {detail}")]
    Encode {
        /// The file.
        path: PathBuf,
        /// The message.
        what: String,
        /// Why.
        detail: String,
    },
}

pub use dualcam_schemas::clock::{Clock, realtime_ns};

/// How the file is written.
#[derive(Debug, Clone)]
pub struct FileOptions {
    /// Chunk compression.
    pub compress: Compress,
    /// Metadata `dualcam.run`: what the run was (workdir, deployment, policies…).
    pub run: BTreeMap<String, String>,
}

/// An open recording.
pub struct McapFile {
    path: PathBuf,
    w: mcap::Writer<BufWriter<File>>,
    schemas: HashMap<String, u16>,
    channels: HashMap<String, u16>,
    clock: Clock,
    buf: Vec<u8>,
    /// Messages written per dualcam topic (exact channels).
    pub tally: Tally,
    /// Supervisor events written.
    pub events: u64,
    /// A robot carries the ground camera (its states came): the poses are in its frame.
    robot: bool,
}

impl McapFile {
    /// Creates `path` (it must not exist: a recording is never overwritten).
    pub fn create(path: &Path, opt: &FileOptions, clock: Clock) -> Result<Self, WriteError> {
        let err = |source| WriteError::Mcap {
            path: path.to_path_buf(),
            source,
        };
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(|e| err(mcap::McapError::Io(e)))?;
        let w = mcap::WriteOptions::new()
            .compression(opt.compress.mcap())
            .profile("dualcam")
            .library(format!("dualcam {}", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(err)?;
        let mut me = Self {
            path: path.to_path_buf(),
            w,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            clock,
            buf: Vec::with_capacity(1 << 16),
            tally: Tally::default(),
            events: 0,
            robot: false,
        };
        let mut run = opt.run.clone();
        run.insert(
            "realtime_minus_monotonic_ns".into(),
            clock.offset_ns.to_string(),
        );
        run.insert("compress".into(), opt.compress.as_str().into());
        me.metadata("dualcam.run", run)?;
        Ok(me)
    }

    fn mcap_err(&self, source: mcap::McapError) -> WriteError {
        WriteError::Mcap {
            path: self.path.clone(),
            source,
        }
    }

    /// Writes a metadata record.
    pub fn metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), WriteError> {
        self.w
            .write_metadata(&mcap::records::Metadata {
                name: name.into(),
                metadata,
            })
            .map_err(|e| self.mcap_err(e))
    }

    /// Attaches a file (the manifest, the rig, a colour table, a mission) under `name`.
    pub fn attach(&mut self, name: &str, media_type: &str, data: &[u8]) -> Result<(), WriteError> {
        let now = realtime_ns();
        self.w
            .attach(&mcap::Attachment {
                log_time: now,
                create_time: now,
                name: name.into(),
                media_type: media_type.into(),
                data: std::borrow::Cow::Borrowed(data),
            })
            .map_err(|e| self.mcap_err(e))
    }

    fn channel_id(
        &mut self,
        channel: &str,
        schema: &str,
        schema_encoding: &str,
        schema_data: &dyn Fn() -> Vec<u8>,
        message_encoding: &str,
    ) -> Result<u16, WriteError> {
        if let Some(&id) = self.channels.get(channel) {
            return Ok(id);
        }
        let sid = match self.schemas.get(schema) {
            Some(&id) => id,
            None => {
                let id = self
                    .w
                    .add_schema(schema, schema_encoding, &schema_data())
                    .map_err(|e| self.mcap_err(e))?;
                self.schemas.insert(schema.into(), id);
                id
            }
        };
        let id = self
            .w
            .add_channel(sid, channel, message_encoding, &BTreeMap::new())
            .map_err(|e| self.mcap_err(e))?;
        self.channels.insert(channel.into(), id);
        Ok(id)
    }

    fn put(&mut self, id: u16, seq: u64, log: u64, publish: u64) -> Result<(), WriteError> {
        let data = std::mem::take(&mut self.buf);
        let r = self.w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: id,
                sequence: seq as u32,
                log_time: log,
                publish_time: publish,
            },
            &data,
        );
        self.buf = data;
        self.buf.clear();
        r.map_err(|e| self.mcap_err(e))
    }

    fn json_channel(&mut self, channel: &str, schema: &str) -> Result<u16, WriteError> {
        self.channel_id(
            channel,
            schema,
            "jsonschema",
            &|| topics::json_schema(schema).unwrap_or_else(|| b"{}".to_vec()),
            "json",
        )
    }

    fn foxglove_channel<T: Encode>(&mut self, channel: &str) -> Result<u16, WriteError> {
        let schema = T::get_schema();
        let (name, enc, data) = match &schema {
            Some(s) => (s.name.clone(), s.encoding.clone(), s.data.to_vec()),
            None => (String::new(), String::new(), Vec::new()),
        };
        self.channel_id(
            channel,
            &name,
            &enc,
            &|| data.clone(),
            &T::get_message_encoding(),
        )
    }

    fn encode<T: Encode>(&mut self, m: &T, what: &str) -> Result<(), WriteError> {
        m.encode(&mut self.buf).map_err(|e| WriteError::Encode {
            path: self.path.clone(),
            what: what.into(),
            detail: e.to_string(),
        })
    }

    /// Writes one message of dualcam topic `topic`, received at `log_time` (realtime ns).
    pub fn write(&mut self, topic: &str, log_time: u64, msg: Msg) -> Result<(), WriteError> {
        let seq = msg.seq().unwrap_or(0);
        let publish = self.clock.unix(msg.stamp_ns(), log_time);
        let (json, schema) = msg.json().map_err(|e| WriteError::Encode {
            path: self.path.clone(),
            what: topic.into(),
            detail: e.to_string(),
        })?;
        let id = self.json_channel(&topics::channel(topic), schema)?;
        self.buf = json;
        self.put(id, seq, log_time, publish)?;
        self.tally.written(topic);
        match msg {
            Msg::Frame(h, Some(px)) => self.image(topic, &h, px, log_time, publish)?,
            Msg::Blobs(b) => self.annotations(topic, &b, log_time, publish)?,
            Msg::Pose(p) if p.valid == 1 => {
                let t = fox::pose_transform(&p, self.clock, fox::pose_frame(self.robot));
                self.transform(fox::POSE_TRANSFORM, &t, seq, log_time, publish)?;
            }
            Msg::Plant(s) => {
                let t = fox::truth_transform(&s, self.clock, log_time);
                self.transform(fox::PLANT_TRANSFORM, &t, 0, log_time, publish)?;
            }
            Msg::Rover(r) => {
                self.robot = true;
                for t in fox::rover_transforms(&r, self.clock, log_time) {
                    self.transform(fox::ROVER_TRANSFORM, &t, r.seq, log_time, publish)?;
                }
                if r.seq % fox::ROVER_SCENE_EVERY == 1 {
                    let scene = fox::rover_scene(&r, self.clock, log_time);
                    self.scene(&scene, r.seq, log_time, publish)?;
                }
            }
            Msg::Actuation(a) => {
                if let Some(l) = fox::LatencySample::of(&a.trace) {
                    let id = self.channel_id(
                        fox::LATENCY_CHANNEL,
                        fox::LATENCY_SCHEMA,
                        "jsonschema",
                        &fox::latency_schema,
                        "json",
                    )?;
                    self.buf = serde_json::to_vec(&l).map_err(|e| WriteError::Encode {
                        path: self.path.clone(),
                        what: fox::LATENCY_CHANNEL.into(),
                        detail: e.to_string(),
                    })?;
                    self.put(id, l.seq, log_time, publish)?;
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn image(
        &mut self,
        topic: &str,
        h: &FrameHeader,
        px: Vec<u8>,
        log: u64,
        publish: u64,
    ) -> Result<(), WriteError> {
        let camera = CameraId::from_u8(h.camera).map_or("unknown", |c| c.as_str());
        let img = fg::RawImage {
            timestamp: Some(fox::timestamp(self.clock.unix(h.trace.capture_ns, log))),
            frame_id: format!("camera_{camera}"),
            width: h.width,
            height: h.height,
            encoding: "yuyv".into(),
            step: h.stride,
            data: foxglove::bytes::Bytes::from(px),
        };
        let id = self.foxglove_channel::<fg::RawImage>(&topics::image_channel(topic))?;
        self.encode(&img, "RawImage")?;
        self.put(id, h.trace.seq, log, publish)
    }

    fn annotations(
        &mut self,
        topic: &str,
        b: &BlobList,
        log: u64,
        publish: u64,
    ) -> Result<(), WriteError> {
        let a = fox::annotations(b, self.clock.unix(b.trace.capture_ns, log), 1.0);
        let id = self.foxglove_channel::<fg::ImageAnnotations>(&fox::annotations_channel(topic))?;
        self.encode(&a, "ImageAnnotations")?;
        self.put(id, b.trace.seq, log, publish)
    }

    fn scene(
        &mut self,
        s: &fg::SceneUpdate,
        seq: u64,
        log: u64,
        publish: u64,
    ) -> Result<(), WriteError> {
        let id = self.foxglove_channel::<fg::SceneUpdate>(fox::ROVER_SCENE)?;
        self.encode(s, "SceneUpdate")?;
        self.put(id, seq, log, publish)
    }

    fn transform(
        &mut self,
        channel: &str,
        t: &fg::FrameTransform,
        seq: u64,
        log: u64,
        publish: u64,
    ) -> Result<(), WriteError> {
        let id = self.foxglove_channel::<fg::FrameTransform>(channel)?;
        self.encode(t, "FrameTransform")?;
        self.put(id, seq, log, publish)
    }

    /// Writes one line of the supervisor's `events.log` (a JSON object; a line that is not
    /// one is kept as `{"line": …}`).
    pub fn event(&mut self, line: &str, log_time: u64) -> Result<(), WriteError> {
        let obj = match serde_json::from_str::<serde_json::Value>(line) {
            Ok(serde_json::Value::Object(m)) => m,
            _ => {
                let mut m = serde_json::Map::new();
                m.insert("line".into(), line.into());
                m
            }
        };
        let publish = obj
            .get("unix")
            .and_then(|v| v.as_f64())
            .map_or(log_time, |s| (s * 1e9) as u64);
        let id = self.json_channel(EVENTS_CHANNEL, "dualcam.SupervisorEvent")?;
        self.buf = serde_json::to_vec(&obj).unwrap_or_default();
        self.put(id, self.events, log_time, publish)?;
        self.events += 1;
        Ok(())
    }

    /// Writes the summary metadata and the file's index and footer; the file's size.
    pub fn finish(mut self, summary: BTreeMap<String, String>) -> Result<u64, WriteError> {
        self.metadata("dualcam.recorder.summary", summary)?;
        self.w.finish().map_err(|e| self.mcap_err(e))?;
        drop(self.w);
        Ok(std::fs::metadata(&self.path).map_or(0, |m| m.len()))
    }
}
