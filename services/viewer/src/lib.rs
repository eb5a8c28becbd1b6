//! The live view: `dualcam-viewer` serves a running set over the Foxglove WebSocket protocol
//! (the `foxglove` crate's server), on localhost by default, with the recorder's channels and
//! schemas (see `dualcam_schemas::topics` and `dualcam_schemas::fox`):
//!
//! - `/frames/<camera>`: `foxglove.RawImage`, decimated to `--image-hz` and converted to
//!   half-size `rgb8` here, in the viewer (the loop never converts anything for it);
//! - `/blobs/<camera>/annotations`: `foxglove.ImageAnnotations` over those images;
//! - `/pose/transform`, `/plant/transform`: `foxglove.FrameTransform` (`world` →
//!   `body_estimate`, `body_truth`);
//! - `/pose`, `/command`, `/actuation`, `/plant`, `/controller/state`, `/transmitter/status`,
//!   `/blobs/<camera>`: the exact messages as JSON with their JSON Schema (plot topics);
//! - `/latency`: each actuation's per-stage and end-to-end latency, µs ([`LatencySample`]).
//!
//! Like the recorder it is never woken by the set: every `--poll-ms` it drains its polled
//! subscribers, at nice 10 (the server's threads inherit it). A message is encoded only
//! while a client is subscribed to its channel, and a frame's pixels are touched only when
//! its image is due and wanted.
//!
//! Where it serves is written to `viewer.json` in the run directory (`--port 0` picks a free
//! port; the file says which). The port takes both the SDK's subprotocol and the older
//! `foxglove.websocket.v1` ([`gate`]).

pub mod gate;
pub mod policy;

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context as _;
use dualcam_ipc::{
    Actuation, BlobList, CameraId, ControlCommand, ControllerState, Frame, PlantState,
    PoseEstimate, RoverState, TransmitterStatus, names,
};
use dualcam_runtime::quiet;
use dualcam_runtime::{ActorSpec, Event, EventSubscriber, Exit, Flow, LoopCtx, Qos, Service};
use dualcam_schemas::clock::{Clock, realtime_ns};
use dualcam_schemas::fox::{self, LatencySample};
use dualcam_schemas::topics::{self, FrameHeader, Msg};
use foxglove::messages as fg;
use foxglove::{ChannelBuilder, Context, Encode, PartialMetadata, RawChannel, Schema};
use serde::Serialize;

use crate::policy::Decimator;

/// Arguments of `dualcam-viewer`.
#[derive(Debug, Clone, clap::Args)]
pub struct ViewerArgs {
    /// The host to serve on: localhost by default; `0.0.0.0` opens it to the network.
    #[arg(long, default_value = "127.0.0.1")]
    pub host: String,
    /// The TCP port; 0 picks a free one (`viewer.json` in the run directory says which).
    #[arg(long, default_value_t = 8765)]
    pub port: u16,
    /// Images per second and camera served (the frames between are skipped).
    #[arg(long, default_value_t = 10.0, value_parser = dualcam_runtime::args::finite_in(0.1, 60.0))]
    pub image_hz: f64,
    /// Serve the images at full size (default: half size, a quarter of the bytes).
    #[arg(long)]
    pub full_size: bool,
    /// How often the subscribers are drained, ms.
    #[arg(long, default_value_t = 10.0, value_parser = dualcam_runtime::args::finite_in(1.0, 50.0))]
    pub poll_ms: f64,
    /// Where to write the address served (default `$DUALCAM_RUN_DIR/viewer.json`).
    #[arg(long)]
    pub address_file: Option<PathBuf>,
    /// Only these topics (comma-separated; default every one it shows): `dualcam up --view`
    /// passes those the set publishes.
    #[arg(long, value_delimiter = ',', value_parser = parse_topic)]
    pub topics: Vec<String>,
}

impl ViewerArgs {
    /// Whether `topic` is served.
    pub fn wants(&self, topic: &str) -> bool {
        self.topics.is_empty() || self.topics.iter().any(|t| t == topic)
    }
}

fn parse_topic(s: &str) -> Result<String, String> {
    TOPICS
        .iter()
        .find(|t| **t == s)
        .map(|t| t.to_string())
        .ok_or_else(|| {
            format!(
                "no topic {s:?} the viewer shows; it shows {}",
                TOPICS.join(", ")
            )
        })
}

/// The topics the viewer can show.
pub const TOPICS: [&str; 11] = [
    names::FRAMES_GROUND,
    names::FRAMES_ONBOARD,
    names::BLOBS_GROUND,
    names::BLOBS_ONBOARD,
    names::POSE,
    names::COMMAND,
    names::CONTROLLER_STATE,
    names::ACTUATION,
    names::TRANSMITTER_STATUS,
    names::PLANT,
    names::ROVER,
];

dualcam_runtime::ports! {
    /// The viewer's ports: every topic it shows, polled.
    pub struct ViewerPorts(a: ViewerArgs) {
        inputs ViewerInput {}
        polled {
            /// The ground camera's frames.
            frames_ground: Frame = names::FRAMES_GROUND, Qos::FRAMES, when a.wants(names::FRAMES_GROUND);
            /// The on-board camera's frames.
            frames_onboard: Frame = names::FRAMES_ONBOARD, Qos::FRAMES, when a.wants(names::FRAMES_ONBOARD);
            /// The ground tracker's blobs.
            blobs_ground: BlobList = names::BLOBS_GROUND, Qos::STREAM, when a.wants(names::BLOBS_GROUND);
            /// The on-board tracker's blobs.
            blobs_onboard: BlobList = names::BLOBS_ONBOARD, Qos::STREAM, when a.wants(names::BLOBS_ONBOARD);
            /// The estimator's poses.
            pose: PoseEstimate = names::POSE, Qos::STREAM, when a.wants(names::POSE);
            /// The controllers' commands.
            command: ControlCommand = names::COMMAND, Qos::MULTI, when a.wants(names::COMMAND);
            /// The controller's state (mission step, set-point).
            controller_state: ControllerState = names::CONTROLLER_STATE, Qos::LATEST, when a.wants(names::CONTROLLER_STATE);
            /// What the transmitter applied.
            actuation: Actuation = names::ACTUATION, Qos::STREAM, when a.wants(names::ACTUATION);
            /// The transmitter's status.
            tx_status: TransmitterStatus = names::TRANSMITTER_STATUS, Qos::LATEST, when a.wants(names::TRANSMITTER_STATUS);
            /// The simulated plant's truth.
            plant: PlantState = names::PLANT, Qos::STREAM, when a.wants(names::PLANT);
            /// The robot carrying the ground camera.
            rover: RoverState = names::ROVER, Qos::STREAM, when a.wants(names::ROVER);
        }
        outputs {}
    }
}

/// What the viewer served, in its summary.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ViewerSummary {
    /// The address it served on.
    pub address: String,
    /// Messages sent per channel (to at least one client).
    pub sent: std::collections::BTreeMap<String, u64>,
    /// Images converted.
    pub images: u64,
    /// Its scheduling, or why it could not be set.
    pub scheduling: String,
    /// Clients that connected with the SDK's subprotocol, with the older
    /// `foxglove.websocket.v1`, and connections that failed before their handshake ended.
    pub clients_sdk: u64,
    pub clients_legacy: u64,
    pub clients_failed: u64,
}

/// The viewer process.
pub struct ViewerService {
    ctx: Arc<Context>,
    server: Option<foxglove::WebSocketServerHandle>,
    gate: Option<gate::Gate>,
    address: String,
    clock: Clock,
    channels: HashMap<String, Arc<RawChannel>>,
    images: [Decimator; 2],
    full_size: bool,
    rgb: Vec<u8>,
    buf: Vec<u8>,
    summary: ViewerSummary,
    poll: Duration,
    /// A robot carries the ground camera (its states came): the poses are in its frame.
    robot: bool,
}

impl Service for ViewerService {
    const BINARY: &'static str = "dualcam-viewer";
    const ABOUT: &'static str = "Serves the running set to Foxglove over its WebSocket protocol";
    type Ports = ViewerPorts;
    type Summary = ViewerSummary;

    fn spec(_: &ViewerArgs) -> ActorSpec {
        ActorSpec {
            // in the background, its ticks come when the CPU is free: late is not missed
            tick_deadline: false,
            ..ActorSpec::new("viewer", "viewer")
        }
    }

    fn start(a: &ViewerArgs) -> anyhow::Result<Self> {
        // before the server's threads exist, so that they inherit it
        let scheduling = dualcam_runtime::realtime::nice_thread(10)
            .unwrap_or_else(|e| format!("normal (nice refused: {e})"));
        let ctx = Context::new();
        // the SDK's server on a loopback port of its own, behind the gate that clients reach
        let server = foxglove::WebSocketServer::new()
            .name("dualcam")
            .bind("127.0.0.1", 0)
            .context(&ctx)
            .start_blocking()
            .context("starting the Foxglove server on a loopback port")?;
        let backend = std::net::SocketAddr::from(([127, 0, 0, 1], server.port()));
        let gate = gate::Gate::start(&a.host, a.port, backend).with_context(|| {
            format!(
                "--host {} --port {}: cannot serve there (is the port taken? --port 0 picks a free one)",
                a.host, a.port
            )
        })?;
        let address = format!("{}:{}", a.host, gate.addr().port());
        let file = a.address_file.clone().or_else(|| {
            std::env::var_os(dualcam_runtime::RUN_DIR_ENV)
                .map(|d| PathBuf::from(d).join("viewer.json"))
        });
        if let Some(f) = file {
            let json = serde_json::json!({
                "address": address,
                "url": format!("ws://{address}"),
                "pid": std::process::id(),
            });
            std::fs::write(&f, json.to_string())
                .with_context(|| format!("writing the viewer's address to {}", f.display()))?;
        }
        tracing::info!("serving the set to Foxglove at ws://{address}");
        let period = Duration::from_secs_f64(1.0 / a.image_hz);
        Ok(Self {
            ctx,
            server: Some(server),
            gate: Some(gate),
            address: address.clone(),
            clock: Clock::now(),
            channels: HashMap::new(),
            images: [Decimator::new(period), Decimator::new(period)],
            full_size: a.full_size,
            rgb: Vec::new(),
            buf: Vec::new(),
            summary: ViewerSummary {
                address,
                scheduling,
                ..ViewerSummary::default()
            },
            poll: Duration::from_secs_f64(a.poll_ms / 1e3),
            robot: false,
        })
    }

    fn tick(&self) -> Option<Duration> {
        Some(self.poll)
    }

    fn handle(
        &mut self,
        event: Event<ViewerInput>,
        p: &ViewerPorts,
        ctx: &mut LoopCtx,
    ) -> anyhow::Result<Flow> {
        if event != Event::Tick {
            return Ok(Flow::Continue);
        }
        self.frames(&p.frames_ground, names::FRAMES_GROUND, 0, ctx);
        self.frames(&p.frames_onboard, names::FRAMES_ONBOARD, 1, ctx);
        self.take(&p.blobs_ground, names::BLOBS_GROUND, ctx, |m| {
            Msg::Blobs(*m)
        });
        self.take(&p.blobs_onboard, names::BLOBS_ONBOARD, ctx, |m| {
            Msg::Blobs(*m)
        });
        self.take(&p.pose, names::POSE, ctx, |m| Msg::Pose(*m));
        self.take(&p.command, names::COMMAND, ctx, |m| Msg::Command(*m));
        self.take(&p.controller_state, names::CONTROLLER_STATE, ctx, |m| {
            Msg::ControllerState(Box::new(*m))
        });
        self.take(&p.actuation, names::ACTUATION, ctx, |m| Msg::Actuation(*m));
        self.take(&p.tx_status, names::TRANSMITTER_STATUS, ctx, |m| {
            Msg::TxStatus(*m)
        });
        self.take(&p.plant, names::PLANT, ctx, |m| Msg::Plant(*m));
        self.take(&p.rover, names::ROVER, ctx, |m| Msg::Rover(*m));
        Ok(Flow::Continue)
    }

    fn finish(mut self, _: Exit, _: &ViewerPorts, _: &LoopCtx) -> anyhow::Result<ViewerSummary> {
        if let Some(g) = self.gate.take() {
            let c = g.counts();
            let n = |a: &std::sync::atomic::AtomicU64| a.load(std::sync::atomic::Ordering::Relaxed);
            self.summary.clients_sdk = n(&c.sdk);
            self.summary.clients_legacy = n(&c.legacy);
            self.summary.clients_failed = n(&c.failed);
        }
        if let Some(s) = self.server.take() {
            // closes the clients' connections; the runtime's threads end with the process
            drop(s.stop());
        }
        Ok(self.summary)
    }
}

impl ViewerService {
    /// The channel `name`, created on first use with its schema.
    fn channel(
        &mut self,
        name: &str,
        schema: impl FnOnce() -> Option<Schema>,
        encoding: &str,
    ) -> Option<Arc<RawChannel>> {
        if let Some(c) = self.channels.get(name) {
            return Some(Arc::clone(c));
        }
        let c = ChannelBuilder::new(name)
            .message_encoding(encoding)
            .schema(schema())
            .context(&self.ctx)
            .build_raw();
        match c {
            Ok(c) => {
                self.channels.insert(name.to_string(), Arc::clone(&c));
                Some(c)
            }
            Err(e) => {
                tracing::warn!("cannot serve {name}: {e}");
                None
            }
        }
    }

    fn json_channel(&mut self, name: &str, schema: &'static str) -> Option<Arc<RawChannel>> {
        self.channel(
            name,
            || {
                Some(Schema::new(
                    schema,
                    "jsonschema",
                    topics::json_schema(schema).unwrap_or_else(|| b"{}".to_vec()),
                ))
            },
            "json",
        )
    }

    fn fox_channel<T: Encode>(&mut self, name: &str) -> Option<Arc<RawChannel>> {
        self.channel(name, T::get_schema, &T::get_message_encoding())
    }

    /// Sends `data` on `c` stamped `log_time`, counted.
    fn log(&mut self, c: &RawChannel, data: &[u8], log_time: u64) {
        c.log_with_meta(
            data,
            PartialMetadata {
                log_time: Some(log_time),
            },
        );
        *self.summary.sent.entry(c.topic().to_string()).or_default() += 1;
    }

    fn encode<T: Encode>(&mut self, name: &str, m: &T, log_time: u64) {
        let Some(c) = self.fox_channel::<T>(name) else {
            return;
        };
        if !c.has_sinks() {
            return;
        }
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        if m.encode(&mut buf).is_ok() {
            self.log(&c, &buf, log_time);
        }
        self.buf = buf;
    }

    /// One message of `topic`: its exact JSON channel, and the Foxglove messages made from it.
    fn serve(&mut self, topic: &str, msg: &Msg) {
        let now = realtime_ns();
        // serialised only while a client subscribes to the channel
        if let Some(c) = self.json_channel(&topics::channel(topic), msg.schema_name())
            && c.has_sinks()
            && let Ok((json, _)) = msg.json()
        {
            self.log(&c, &json, now);
        }
        match msg {
            Msg::Blobs(b) => {
                let scale = if self.full_size { 1.0 } else { 0.5 };
                let a = fox::annotations(b, self.clock.unix(b.trace.capture_ns, now), scale);
                self.encode(&fox::annotations_channel(topic), &a, now);
            }
            Msg::Pose(p) if p.valid == 1 => {
                let t = fox::pose_transform(p, self.clock, fox::pose_frame(self.robot));
                self.encode(fox::POSE_TRANSFORM, &t, now);
            }
            Msg::Plant(s) => {
                let t = fox::truth_transform(s, self.clock, now);
                self.encode(fox::PLANT_TRANSFORM, &t, now);
            }
            Msg::Rover(r) => {
                self.robot = true;
                for t in fox::rover_transforms(r, self.clock, now) {
                    self.encode(fox::ROVER_TRANSFORM, &t, now);
                }
                if r.seq % fox::ROVER_SCENE_EVERY == 1 {
                    let scene = fox::rover_scene(r, self.clock, now);
                    self.encode(fox::ROVER_SCENE, &scene, now);
                }
            }
            Msg::Actuation(a) => {
                if let Some(l) = LatencySample::of(&a.trace)
                    && let Some(c) = self.channel(
                        fox::LATENCY_CHANNEL,
                        || {
                            Some(Schema::new(
                                fox::LATENCY_SCHEMA,
                                "jsonschema",
                                fox::latency_schema(),
                            ))
                        },
                        "json",
                    )
                    && c.has_sinks()
                    && let Ok(j) = serde_json::to_vec(&l)
                {
                    self.log(&c, &j, now);
                }
            }
            _ => {}
        }
    }

    fn take<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static>(
        &mut self,
        port: &Option<EventSubscriber<T>>,
        topic: &'static str,
        ctx: &mut LoopCtx,
        f: impl Fn(&T) -> Msg,
    ) {
        let Some(port) = port else { return };
        quiet(port);
        let mut got = Vec::new();
        port.drain(|m| got.push(f(m)));
        for m in got {
            ctx.produced += 1;
            self.serve(topic, &m);
        }
    }

    fn frames(
        &mut self,
        port: &Option<EventSubscriber<Frame>>,
        topic: &'static str,
        cam: usize,
        ctx: &mut LoopCtx,
    ) {
        let Some(port) = port else { return };
        quiet(port);
        let image_channel = topics::image_channel(topic);
        let images = self.fox_channel::<fg::RawImage>(&image_channel);
        let wanted = images.as_ref().is_some_and(|c| c.has_sinks());
        let now_mono = dualcam_runtime::now_ns();
        let mut got = Vec::new();
        let mut image: Option<(FrameHeader, Vec<u8>, u32, u32)> = None;
        let full = self.full_size;
        let due = &mut self.images[cam];
        let rgb = &mut self.rgb;
        port.drain(|f| {
            got.push(Msg::Frame(FrameHeader::of(f, false), None));
            if wanted && due.due(now_mono) {
                let (w, h) = (f.width as usize, f.height as usize);
                let (ow, oh) = if full {
                    // whole rows only: a padded stride is not converted as pixels
                    if f.stride as usize == w.saturating_mul(2) {
                        dualcam_model::yuv::yuyv_to_rgb(f.pixels(), rgb);
                    } else {
                        rgb.clear();
                    }
                    (w, h)
                } else {
                    dualcam_model::yuv::yuyv_to_rgb_half(f.pixels(), w, h, f.stride as usize, rgb);
                    (w / 2, h / 2)
                };
                // served only when the pixels are the image the header claims (a peer's
                // header is checked, never trusted)
                let whole = ow
                    .checked_mul(oh)
                    .and_then(|n| n.checked_mul(3))
                    .is_some_and(|n| n == rgb.len() && n > 0);
                if whole && let (Ok(ow), Ok(oh)) = (u32::try_from(ow), u32::try_from(oh)) {
                    image = Some((FrameHeader::of(f, true), std::mem::take(rgb), ow, oh));
                }
            }
        });
        for m in got {
            ctx.produced += 1;
            self.serve(topic, &m);
        }
        if let (Some((h, px, w, hgt)), Some(c)) = (image, images) {
            let now = realtime_ns();
            let camera = CameraId::from_u8(h.camera).map_or("unknown", |c| c.as_str());
            let img = fg::RawImage {
                timestamp: Some(fox::timestamp(self.clock.unix(h.trace.capture_ns, now))),
                frame_id: format!("camera_{camera}"),
                width: w,
                height: hgt,
                encoding: "rgb8".into(),
                step: w.saturating_mul(3),
                data: foxglove::bytes::Bytes::from(px),
            };
            let mut buf = std::mem::take(&mut self.buf);
            buf.clear();
            if img.encode(&mut buf).is_ok() {
                self.log(&c, &buf, now);
                self.summary.images += 1;
            }
            self.buf = buf;
        }
    }
}

impl std::fmt::Debug for ViewerService {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ViewerService")
            .field("address", &self.address)
            .finish_non_exhaustive()
    }
}
