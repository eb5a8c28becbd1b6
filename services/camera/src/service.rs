//! The camera process: one camera, one source, frames published zero-copy with their
//! capture stamp.
//!
//! - `--source sim --trigger plant` (the live set): woken by each `trigger` the plant
//!   publishes, renders the truth of that instant straight into a loaned sample; both cameras
//!   take the seq and capture stamp of the trigger, so their frames pair exactly.
//! - `--source sim --trigger internal`: its own clock at `--rate`, a fixed `--pose` (for
//!   trying a camera and a tracker without a plant).
//! - `--source v4l2:/dev/videoN` and `--source file:PATH`: read at the source's rate.

use std::collections::{BTreeMap, HashMap};
use std::time::Duration;

use anyhow::{Context, bail};
use dualcam_ipc::{
    FRAME_MAX_BYTES, Frame, FrameHeader, HeadAngles, HeadState, Trace, Trigger, names,
};
use dualcam_model::head::HeadTrack;
use dualcam_runtime::args::finite_in;
use dualcam_runtime::latency::{StageTimer, StageTimes};
use dualcam_runtime::stats::Spread;
use dualcam_runtime::{
    ActorSpec, CameraArg, Event, EventPublisher, Exit, Flow, LoopCtx, Qos, Service, now_ns,
};
use dualcam_visca::pty::SimPort;
use serde::Serialize;

use crate::model::{CameraId, Rigid, body_pose};
use crate::render::{Canvas, Exposure, Motion, RenderConfig, Renderer};
use crate::sensor::{FrameTiming, Sensor};
use crate::source::{Capture, FrameSource, SourceSpec};
use dualcam_model::rig::RigArg;

/// What drives a simulated camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TriggerArg {
    /// The plant's `trigger` topic.
    Plant,
    /// Its own clock at --rate, with a fixed --pose.
    Internal,
}

/// Arguments of `dualcam-camera`.
#[derive(Debug, Clone, clap::Args)]
pub struct CameraArgs {
    /// Which camera this is.
    #[arg(long, value_enum)]
    pub camera: CameraArg,
    #[command(flatten)]
    pub rig: RigArg,
    /// sim, v4l2:/dev/videoN or file:PATH.
    #[arg(long, default_value = "sim")]
    pub source: SourceSpec,
    /// For sim: the plant's trigger, or an internal clock.
    #[arg(long, value_enum, default_value = "plant")]
    pub trigger: TriggerArg,
    /// Frames per second, 1 to 1000 (internal trigger, V4L2; a file's own rate unless given).
    #[arg(long, value_parser = finite_in(1.0, 1000.0))]
    pub rate: Option<f64>,
    /// Fixed pose for the internal trigger: x,y,z (m), yaw,pitch,roll (degrees).
    #[arg(long, default_value = "0.25,0.2,1.2,20,3,-2", value_parser = parse_pose)]
    pub pose: Rigid,
    /// Sensor noise, code values (0 to 50).
    #[arg(long, default_value_t = 2.0, value_parser = finite_in(0.0, 50.0))]
    pub noise: f64,
    /// Edge blur, px (0 to 20).
    #[arg(long, default_value_t = 0.0, value_parser = finite_in(0.0, 20.0))]
    pub blur: f64,
    /// Lighting gain (0.05 to 4).
    #[arg(long, default_value_t = 1.0, value_parser = finite_in(0.05, 4.0))]
    pub lighting: f64,
    /// A slow lighting change: AMPLITUDE:PERIOD_S adds amplitude·sin(2πt/period) to the gain.
    #[arg(long, value_parser = parse_wave)]
    pub lighting_wave: Option<Wave>,
    /// Seed of the texture and noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Loop a file source.
    #[arg(long = "loop")]
    pub looping: bool,
    /// V4L2: the exposure (100 µs units): lock (the automatic value once settled), auto, or a
    /// value held from the start.
    #[arg(long, default_value = "lock")]
    pub exposure: crate::v4l2::Setting,
    /// V4L2: the gain: lock, auto or a value.
    #[arg(long, default_value = "lock")]
    pub gain: crate::v4l2::Setting,
    /// V4L2: the white balance (K): lock, auto or a value.
    #[arg(long, default_value = "lock")]
    pub white_balance: crate::v4l2::Setting,
    /// V4L2: frames the automatic controls run before the `lock` settings are locked.
    #[arg(long, default_value_t = 60)]
    pub lock_after: u64,
    /// Stop after this many frames (0: until SIGTERM or the end of a file).
    #[arg(long, default_value_t = 0)]
    pub frames: u64,
    /// Simulate the ground camera's pan/tilt head too (a sim ground camera whose rig has
    /// `[ground-camera.head]`): an EVI-D30 answering VISCA on a pty, linked at this path for
    /// `dualcam-head --port`; the frames are rendered where the head truly points.
    #[arg(long, value_name = "LINK")]
    pub head_sim: Option<std::path::PathBuf>,
    /// Longest a frame's head angles are carried on past the head's newest measured
    /// position, ms (1 to 1000); a capture later than that has unknown angles.
    #[arg(long, default_value_t = 150.0, value_parser = finite_in(1.0, 1000.0))]
    pub head_extrapolate_ms: f64,
}

impl CameraArgs {
    fn camera(&self) -> CameraId {
        self.camera.into()
    }
    /// Rendered at each of the plant's triggers (the live set).
    fn plant_driven(&self) -> bool {
        self.source == SourceSpec::Sim && self.trigger == TriggerArg::Plant
    }
    /// The ground camera of a rig with a pan/tilt head: its frames carry the head's angles.
    fn on_head(&self) -> bool {
        self.camera() == CameraId::Ground
            && self.rig.rig.as_ref().is_some_and(|r| r.rig.head.is_some())
    }
}

/// What the camera did, printed as one JSON line at the end.
#[derive(Debug, Default, Serialize)]
pub struct CameraSummary {
    pub camera: String,
    pub published: u64,
    pub last_seq: Option<u64>,
    /// Triggers rendered after a later one had already arrived (a stalled camera catching
    /// up on its queue).
    pub caught_up: u64,
    /// Triggers never seen: overwritten in the trigger queue while the camera was stalled
    /// for more than its length.
    pub triggers_overwritten: u64,
    pub render_us_max: f64,
    /// Head positions refused (non-finite, or not newer than the one before).
    pub head_refused: u64,
    /// Frames by the status of their head angles (a camera on a head).
    pub head_angles: HeadCounts,
    /// With `--head-sim`: the frames' head angles against where the head truly pointed,
    /// degrees, with the head still and moving (faster than 1 °/s).
    pub head_pointing_error_deg: Option<BTreeMap<&'static str, Spread>>,
    /// Wake: from the capture instant (the trigger) to the start of the frame; compute: the
    /// render and copy into the sample, to its publish.
    pub times: StageTimes,
    /// The rig's `[sim.camera]` at work (a simulated camera with one): `published` counts
    /// the frames rendered, `lost` of them never reached the topic, the rest arrived after
    /// their delivery delay.
    pub realism: Option<RealismSummary>,
    /// A V4L2 camera: what was negotiated and held, and what its driver dropped.
    pub v4l2: Option<V4l2Summary>,
}

/// What a V4L2 camera did.
#[derive(Debug, Default, Serialize)]
pub struct V4l2Summary {
    /// YUYV or MJPG, and the size.
    pub format: String,
    /// The frame rate the driver took, Hz.
    pub rate: f64,
    /// Frames the driver's sequence numbers skipped (dropped before we read them).
    pub driver_dropped: u64,
    /// Frames stamped with the driver's capture time (the rest with the read's).
    pub driver_stamped: u64,
    /// Controls written: name and value.
    pub locked: Vec<(String, i64)>,
    /// Settings the camera could not hold, and why.
    pub notes: Vec<String>,
}

/// What the realism of a simulated camera did.
#[derive(Debug, Default, Serialize)]
pub struct RealismSummary {
    /// Frames lost on the way (the drop rate).
    pub lost: u64,
    /// Frames delivered late, and the delay from capture to their publish, ms.
    pub delivered: u64,
    pub delivery_ms: Spread,
    /// The exposure loop's gain and the white balance at the end.
    pub exposure_gain: f64,
    pub white_balance: [f64; 2],
}

/// A frame on its way: rendered, waiting for its delivery time.
struct Held {
    due_ns: u64,
    trace: Trace,
    sim_ns: u64,
    bytes: Vec<u8>,
}

/// The realism of a simulated camera (`[sim.camera]` of its rig).
struct Real {
    sensor: Option<Sensor>,
    timing: FrameTiming,
    exposure: Exposure,
    held: std::collections::VecDeque<Held>,
    spare: Vec<Vec<u8>>,
    /// Capture-to-publish delays of the delivered frames, ms (the first 100000).
    delays: Vec<f64>,
    s: RealismSummary,
}

/// The pointing errors of the frames, still and moving (at most [`Pointing::KEEP`] each).
#[derive(Debug, Default)]
struct Pointing {
    still: Vec<f64>,
    moving: Vec<f64>,
}

impl Pointing {
    const KEEP: usize = 200_000;
    fn push(&mut self, moving: bool, e: f64) {
        let v = if moving {
            &mut self.moving
        } else {
            &mut self.still
        };
        if v.len() < Self::KEEP {
            v.push(e);
        }
    }
    fn figures(self) -> BTreeMap<&'static str, Spread> {
        BTreeMap::from([
            ("still", Spread::of(self.still)),
            ("moving", Spread::of(self.moving)),
        ])
    }
}

/// Frames by [`HeadAngles`] status: none, measured, extrapolated, unknown.
#[derive(Debug, Default)]
pub struct HeadCounts(pub [u64; 4]);

impl Serialize for HeadCounts {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut m = s.serialize_map(Some(3))?;
        m.serialize_entry("measured", &self.0[1])?;
        m.serialize_entry("extrapolated", &self.0[2])?;
        m.serialize_entry("unknown", &self.0[3])?;
        m.end()
    }
}

/// A slow lighting change: amplitude (a fraction of the gain) and period, s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wave {
    pub amplitude: f64,
    pub period_s: f64,
}

fn parse_wave(s: &str) -> Result<Wave, String> {
    let bad = || {
        format!(
            "{s:?}: write AMPLITUDE:PERIOD_S with the amplitude in [0, 1) and a positive period, e.g. 0.3:10"
        )
    };
    let (a, p) = s.split_once(':').ok_or_else(bad)?;
    let (Ok(a), Ok(p)) = (a.trim().parse::<f64>(), p.trim().parse::<f64>()) else {
        return Err(bad());
    };
    if !(a.is_finite() && (0.0..1.0).contains(&a) && p.is_finite() && p > 0.0 && p <= 1e6) {
        return Err(bad());
    }
    Ok(Wave {
        amplitude: a,
        period_s: p,
    })
}

fn parse_pose(s: &str) -> Result<Rigid, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("{s:?}: give six numbers x,y,z (m),yaw,pitch,roll (degrees)"))?;
    match v[..] {
        [x, y, z, yaw, pitch, roll] if v.iter().all(|v| v.is_finite() && v.abs() <= 1e4) => {
            Ok(body_pose(
                [x, y, z],
                [yaw.to_radians(), pitch.to_radians(), roll.to_radians()],
            ))
        }
        _ => Err(format!(
            "{s:?}: give six numbers x,y,z (m),yaw,pitch,roll (degrees), finite, within 10000"
        )),
    }
}

/// Publishes one frame: `fill` gets the loaned sample's pixel bytes (zeroed first when
/// `zero`, else as the sample holds them from its last use) and the sample's address (a
/// key for what it holds), writes the YUYV bytes and returns (width, height) and the
/// capture stamp, or `None` to send nothing.
fn publish(
    out: &EventPublisher<Frame>,
    camera: CameraId,
    trace: Trace,
    sim_time_ns: u64,
    zero: bool,
    head: Option<(&HeadTrack, &mut [u64; 4])>,
    fill: impl FnOnce(&mut [u8], usize) -> Option<(u32, u32, u64)>,
) -> anyhow::Result<bool> {
    // SAFETY: when `fill` accepts, every field is written below. The pixel bytes lie in the
    // publisher's shared-memory segment, which the kernel zero-fills when it is mapped and
    // only this publisher ever writes, so every byte is initialised (zero, or a frame this
    // process wrote) before it is borrowed as a byte slice.
    let sent = unsafe {
        out.send_in_place_if(|slot| {
            let data_ptr = Frame::pixels_of(slot).cast::<u8>();
            if zero {
                std::ptr::write_bytes(data_ptr, 0, FRAME_MAX_BYTES);
            }
            let data: &mut [u8; FRAME_MAX_BYTES] = &mut *data_ptr.cast::<[u8; FRAME_MAX_BYTES]>();
            let Some((w, h, capture_ns)) = fill(&mut data[..], data_ptr as usize) else {
                return false;
            };
            let angles = head.map_or(HeadAngles::default(), |(h, counts)| {
                let a = h.at(capture_ns);
                counts[usize::from(a.status.min(3))] += 1;
                a
            });
            let mut t = trace;
            t.capture_ns = capture_ns;
            t.publish_ns = now_ns();
            FrameHeader {
                sim_time_ns,
                head: angles,
                ..FrameHeader::yuyv(camera, w, h, t)
            }
            .write(slot);
            true
        })?
    };
    Ok(sent)
}

dualcam_runtime::ports! {
    /// The camera's ports.
    pub struct CameraPorts(a: CameraArgs) {
        inputs CameraInput {
            /// The plant's trigger (a simulated camera of the live set only).
            Trigger => trigger: Trigger = names::TRIGGER, Qos::TRIGGER,
                deadline Duration::from_millis(100), when a.plant_driven();
        }
        polled {
            /// The head's measured positions (a ground camera on a head), read at each frame.
            head_state: HeadState = names::HEAD_STATE, Qos::STREAM, when a.on_head();
        }
        outputs {
            /// The camera's frames.
            frames: Frame = names::frames(a.camera()), Qos::FRAMES;
        }
    }
}

/// The camera's state between frames.
pub struct CameraService {
    camera: CameraId,
    /// The rig's resolution of this camera: what every frame must have.
    size: (u32, u32),
    rig_source: String,
    /// The simulated camera, or
    renderer: Option<Renderer>,
    /// a real source.
    capture: Option<Box<dyn FrameSource>>,
    tick: Option<Duration>,
    pose: Rigid,
    lighting: f64,
    wave: Option<Wave>,
    limit: u64,
    source: SourceSpec,
    start_ns: u64,
    seq: u64,
    last_trigger: Option<u64>,
    /// The triggers of one wake (reused: nothing allocates per frame).
    pending: Vec<Trigger>,
    timer: StageTimer,
    /// What each sample of the publisher's pool holds (by its address).
    canvases: HashMap<usize, Canvas>,
    /// The head's measured positions, for a camera on a head.
    head: Option<HeadTrack>,
    /// The simulated head (`--head-sim`) and the camera's pose at home.
    head_sim: Option<(SimPort, Rigid)>,
    /// The frames' head angles against the simulated head's truth.
    pointing: Pointing,
    /// The rig's `[sim.camera]`, when it turns anything on.
    real: Option<Real>,
    s: CameraSummary,
}

/// How a source other than the simulator is opened; set by [`register_capture`] in the
/// `dualcam-camera-cv` binary, unset in `dualcam-camera`.
type OpenCapture = fn(&CameraArgs, (u32, u32)) -> anyhow::Result<Box<dyn FrameSource>>;
static OPEN_CAPTURE: std::sync::OnceLock<OpenCapture> = std::sync::OnceLock::new();

/// The binary, beside `dualcam-camera`, that holds the V4L2 and file sources (and OpenCV).
pub const CAPTURE_BINARY: &str = "dualcam-camera-cv";

/// Makes this process able to open V4L2 devices and files (`dualcam-camera-cv`'s `main`).
/// `dualcam-camera` never calls it, so that OpenCV's video and image libraries are not
/// linked into (nor loaded by) the camera every simulated set runs.
pub fn register_capture() {
    let _ = OPEN_CAPTURE.set(open_capture);
}

fn open_capture(a: &CameraArgs, size: (u32, u32)) -> anyhow::Result<Box<dyn FrameSource>> {
    Ok(match &a.source {
        SourceSpec::V4l2(dev) => {
            let locks = crate::v4l2::Locks {
                exposure: a.exposure,
                gain: a.gain,
                white_balance: a.white_balance,
            };
            Box::new(Capture::v4l2(
                dev,
                size,
                a.rate.unwrap_or(30.0),
                locks,
                a.lock_after,
            )?)
        }
        SourceSpec::File(path) => Box::new(Capture::file(path, a.rate, a.looping)?),
        SourceSpec::Sim => bail!("the simulated camera has no capture source"),
    })
}

/// Replaces this process (same pid, arguments and environment: the supervisor sees no
/// change) by [`CAPTURE_BINARY`], which can open the source asked for. Runs before any port
/// is open. Returns only on failure.
fn exec_capture_binary() -> anyhow::Result<Box<dyn FrameSource>> {
    use std::os::unix::process::CommandExt;
    let exe = std::env::current_exe().context("finding this binary")?;
    let cv = exe.with_file_name(CAPTURE_BINARY);
    let e = std::process::Command::new(&cv)
        .args(std::env::args_os().skip(1))
        .exec();
    Err(anyhow::anyhow!(
        "a V4L2 or file source needs {} beside {} ({e}): build it with `cargo build --release -p dualcam-camera --bins`",
        cv.display(),
        exe.display()
    ))
}

impl Service for CameraService {
    const BINARY: &'static str = "dualcam-camera";
    const ABOUT: &'static str = "One camera: simulated, V4L2 or file; publishes YUYV frames";
    type Ports = CameraPorts;
    type Summary = CameraSummary;

    fn spec(a: &CameraArgs) -> ActorSpec {
        // a camera on its own clock fires on time to the microsecond (its only input is the
        // tick)
        let mut spec = ActorSpec::new("camera", &format!("camera@{}", a.camera().as_str()));
        spec.precise_tick = !a.plant_driven();
        // a plant-driven camera's tick only delivers held frames: a late one is no miss
        spec.tick_deadline = !a.plant_driven();
        spec
    }

    fn start(a: &CameraArgs) -> anyhow::Result<Self> {
        let camera = a.camera();
        let rig = a.rig.get();
        let k = *rig.rig.intrinsics(camera);
        let size = (k.width, k.height);
        let capture = match &a.source {
            SourceSpec::Sim => None,
            _ => Some(match OPEN_CAPTURE.get() {
                Some(open) => open(a, size)?,
                None => exec_capture_binary()?,
            }),
        };
        let realism = &rig.sim.camera;
        let real = (a.source == SourceSpec::Sim && !realism.is_off()).then(|| {
            let stream = camera as u64;
            Real {
                sensor: realism
                    .photometric()
                    .then(|| Sensor::new(realism, k.width as usize, k.height as usize, stream)),
                timing: FrameTiming::new(realism, stream),
                exposure: Exposure {
                    start_s: 0.0,
                    exposure_s: realism.exposure_ms * 1e-3,
                    readout_s: realism.readout_ms * 1e-3,
                },
                held: Default::default(),
                spare: Vec::new(),
                delays: Vec::new(),
                s: RealismSummary::default(),
            }
        });
        if real.is_some() && realism.full_well_e > 0.0 && a.noise != 2.0 && a.noise != 0.0 {
            bail!(
                "--noise {}: the rig {} models the sensor's noise in electrons ([sim.camera] full-well-e); drop --noise",
                a.noise,
                rig.source
            );
        }
        // the cameras as they are: the rig file is a calibration of them, off by its errors
        let true_rig = realism
            .calibration_error
            .filter(|_| a.source == SourceSpec::Sim)
            .map_or_else(|| rig.rig.clone(), |e| e.true_rig(&rig.rig, realism.seed));
        let renderer = (a.source == SourceSpec::Sim).then(|| {
            Renderer::new(
                camera,
                true_rig.clone(),
                RenderConfig {
                    // the light path makes its own noise, in electrons
                    noise_std: if realism.full_well_e > 0.0 {
                        0.0
                    } else {
                        a.noise
                    },
                    blur_px: a.blur,
                    lighting: a.lighting,
                    seed: a.seed.wrapping_add(camera as u64 * 7919),
                    ..RenderConfig::default()
                },
            )
        });
        let rate = capture
            .as_ref()
            .map_or(a.rate.unwrap_or(30.0), |c| c.rate());
        let head_sim = match &a.head_sim {
            None => None,
            Some(link) => {
                if !(a.source == SourceSpec::Sim && camera == CameraId::Ground) {
                    bail!(
                        "--head-sim is for the simulated ground camera (--camera ground --source sim)"
                    );
                }
                if rig.rig.head.is_none() {
                    bail!(
                        "--head-sim: the rig {} has no pan/tilt head; add [ground-camera.head] (model = \"evi-d30\") to it",
                        rig.source
                    );
                }
                let mut port = SimPort::start()
                    .map_err(|e| anyhow::anyhow!("--head-sim: starting the simulated head: {e}"))?;
                port.link_at(link)
                    .map_err(|e| anyhow::anyhow!("--head-sim: {e}"))?;
                tracing::info!(
                    "simulated EVI-D30 on {} (linked at {})",
                    port.path(),
                    link.display()
                );
                Some((port, rig.rig.ground_in_world))
            }
        };
        let head = a
            .on_head()
            .then(|| HeadTrack::new((a.head_extrapolate_ms * 1e6) as u64));
        Ok(Self {
            camera,
            size,
            rig_source: rig.source.clone(),
            renderer,
            capture,
            // a plant-driven camera with a delivery delay wakes each millisecond to deliver
            tick: if a.plant_driven() {
                real.as_ref()
                    .filter(|_| realism.delivery_ms > 0.0 || realism.delivery_jitter_ms > 0.0)
                    .map(|_| Duration::from_millis(1))
            } else {
                Some(Duration::from_secs_f64(1.0 / rate))
            },
            pose: a.pose,
            lighting: a.lighting,
            wave: a.lighting_wave,
            limit: a.frames,
            source: a.source.clone(),
            start_ns: now_ns(),
            seq: 0,
            last_trigger: None,
            pending: Vec::with_capacity(Qos::TRIGGER.buffer),
            timer: StageTimer::default(),
            canvases: HashMap::new(),
            head,
            head_sim,
            pointing: Pointing::default(),
            real,
            s: CameraSummary {
                camera: camera.as_str().into(),
                ..CameraSummary::default()
            },
        })
    }

    fn tick(&self) -> Option<Duration> {
        self.tick
    }

    fn handle(
        &mut self,
        event: Event<CameraInput>,
        ports: &CameraPorts,
        ctx: &mut LoopCtx,
    ) -> anyhow::Result<Flow> {
        let published = match event {
            Event::Input(CameraInput::Trigger) => {
                self.deliver(ports)?;
                self.on_triggers(ports, ctx)?
            }
            Event::Tick if ports.trigger.is_some() => {
                self.deliver(ports)?;
                return Ok(Flow::Continue);
            }
            Event::Tick => self.publish_one(
                ports,
                Trace::new(self.seq, ctx.tick_due_ns),
                0,
                None,
                Motion::default(),
            )?,
            Event::Missed(_) => return Ok(Flow::Continue),
        };
        if published {
            ctx.produced += 1;
            self.s.published += 1;
            self.s.last_seq = Some(self.seq);
            self.seq += 1;
            if self.limit > 0 && self.s.published >= self.limit {
                return Ok(Flow::Stop);
            }
            Ok(Flow::Continue)
        } else if self.capture.is_some() {
            // a file at its end
            Ok(Flow::Stop)
        } else {
            Ok(Flow::Continue)
        }
    }

    fn finish(self, exit: Exit, _: &CameraPorts, ctx: &LoopCtx) -> anyhow::Result<CameraSummary> {
        // a source that ended without one frame (a file that is no video, an empty
        // directory) is a failure, not a silent success
        if exit == Exit::Stopped && ctx.produced == 0 {
            bail!(
                "camera {}: the source {:?} ended without delivering a frame (is it a video or an image OpenCV can read?)",
                self.camera.as_str(),
                self.source
            );
        }
        let realism = self.real.map(|r| RealismSummary {
            delivery_ms: Spread::of(r.delays),
            ..r.s
        });
        let v4l2 = self
            .capture
            .as_ref()
            .and_then(|c| c.device())
            .map(|d| V4l2Summary {
                format: format!(
                    "{} {}x{}",
                    String::from_utf8_lossy(&d.wire().fourcc()),
                    d.width,
                    d.height
                ),
                rate: d.rate,
                driver_dropped: d.sequence.dropped,
                driver_stamped: d.driver_stamped,
                locked: d.locked.clone(),
                notes: d.notes.clone(),
            });
        Ok(CameraSummary {
            times: self.timer.times(),
            head_pointing_error_deg: self.head_sim.is_some().then(|| self.pointing.figures()),
            realism,
            v4l2,
            ..self.s
        })
    }
}

impl CameraService {
    /// Renders every trigger queued, oldest first: a triggered sensor exposes at each
    /// trigger and its frames wait in the driver's queue while the host is stalled (here at
    /// most the trigger queue's length; older ones are overwritten, and counted lost by the
    /// supervisor). True when the last one was published (the caller counts it).
    fn on_triggers(&mut self, ports: &CameraPorts, ctx: &mut LoopCtx) -> anyhow::Result<bool> {
        let mut pending = std::mem::take(&mut self.pending);
        pending.clear();
        if let Some(t) = ports.trigger.as_ref() {
            t.drain(|tr| pending.push(*tr));
        }
        if pending.len() > 1 {
            self.s.caught_up += pending.len() as u64 - 1;
        }
        let mut result = Ok(false);
        let mut published = 0u64;
        for tr in pending.drain(..) {
            // a gap in the trigger seqs: triggers overwritten in the queue
            if let Some(prev) = self.last_trigger {
                let gap = tr.seq.saturating_sub(prev + 1);
                ctx.dropped += gap;
                self.s.triggers_overwritten += gap;
            }
            self.last_trigger = Some(tr.seq);
            self.seq = tr.seq;
            result = self.publish_one(
                ports,
                Trace::new(tr.seq, tr.capture_ns),
                tr.sim_time_ns,
                Some(body_pose(tr.position, tr.yaw_pitch_roll)),
                Motion {
                    velocity: tr.velocity.into(),
                    body_rates: tr.body_rates.into(),
                },
            );
            match result {
                Ok(true) => published += 1,
                _ => break,
            }
            if self.limit > 0 && self.s.published + published >= self.limit {
                break;
            }
        }
        self.pending = pending;
        // the caller counts the last frame when it was published
        let extra = if matches!(result, Ok(true)) {
            published.saturating_sub(1)
        } else {
            published
        };
        ctx.produced += extra;
        self.s.published += extra;
        result
    }

    /// Publishes the held frames whose delivery time has come, oldest first.
    fn deliver(&mut self, ports: &CameraPorts) -> anyhow::Result<()> {
        let Some(real) = self.real.as_mut() else {
            return Ok(());
        };
        let now = now_ns();
        while real.held.front().is_some_and(|h| h.due_ns <= now) {
            let Some(h) = real.held.pop_front() else {
                break;
            };
            let size = self.size;
            let head = self.head.as_ref().map(|t| (t, &mut self.s.head_angles.0));
            publish(
                &ports.frames,
                self.camera,
                h.trace,
                h.sim_ns,
                false,
                head,
                |data, key| {
                    data[..h.bytes.len()].copy_from_slice(&h.bytes);
                    // the sample now holds a whole frame of its own, not a canvas
                    self.canvases.remove(&key);
                    Some((size.0, size.1, h.trace.capture_ns))
                },
            )?;
            real.s.delivered += 1;
            if real.delays.len() < 100_000 {
                real.delays
                    .push(now_ns().saturating_sub(h.trace.capture_ns) as f64 * 1e-6);
            }
            real.spare.push(h.bytes);
        }
        Ok(())
    }

    /// Renders (or reads) one frame into a loaned sample and publishes it; false when
    /// nothing was sent (a file at its end).
    fn publish_one(
        &mut self,
        ports: &CameraPorts,
        trace: Trace,
        sim_ns: u64,
        body: Option<Rigid>,
        motion: Motion,
    ) -> anyhow::Result<bool> {
        let out = &ports.frames;
        let camera = self.camera;
        let size = self.size;
        if let (Some(track), Some(sub)) = (self.head.as_mut(), ports.head_state.as_ref()) {
            sub.drain(|h| {
                if h.link_up == 0 {
                    track.clear();
                } else if !track.push(h.measured_ns, h.pan_deg, h.tilt_deg) {
                    self.s.head_refused += 1;
                }
            });
        }
        if let Some(r) = self.renderer.as_mut() {
            if let Some((port, home)) = &self.head_sim {
                let t = trace.capture_ns;
                let (pan, tilt) = port.true_angles_at(t);
                r.set_ground_in_world(dualcam_model::head::turned(home, pan, tilt));
                // how far the frame's angles (from the measured replies) are from the truth
                if let Some(track) = &self.head {
                    let a = track.at(t);
                    if a.known() {
                        let (p0, q0) = port.true_angles_at(t.saturating_sub(10_000_000));
                        let moving = (pan - p0).hypot(tilt - q0) / 0.01 > 1.0;
                        let e = (a.pan_deg - pan).hypot(a.tilt_deg - tilt);
                        self.pointing.push(moving, e);
                    }
                }
            }
            if let Some(w) = self.wave {
                let t = trace.capture_ns.saturating_sub(self.start_ns) as f64 * 1e-9;
                r.set_lighting(
                    self.lighting
                        * (1.0 + w.amplitude * (std::f64::consts::TAU * t / w.period_s).sin()),
                );
            }
            let t0 = now_ns();
            let body = body.unwrap_or(self.pose);
            if let Some(real) = self.real.as_mut() {
                let t_s = trace.capture_ns.saturating_sub(self.start_ns) as f64 * 1e-9;
                let fate = real.timing.fate(t_s);
                let mut bytes = real.spare.pop().unwrap_or_default();
                bytes.resize(r.frame_len(), 0);
                let ex = Exposure {
                    start_s: fate.start_s,
                    ..real.exposure
                };
                if ex == Exposure::default() {
                    r.render(&body, &mut bytes);
                } else {
                    r.render_moving(&body, &motion, &ex, &mut bytes);
                }
                if let Some(sensor) = real.sensor.as_mut() {
                    sensor.expose(&mut bytes, t_s + fate.start_s, 1.0);
                    real.s.exposure_gain = sensor.gain();
                    real.s.white_balance = sensor.white_balance();
                }
                let t1 = now_ns();
                self.timer.record(trace.capture_ns, t0, t1);
                self.s.render_us_max = self.s.render_us_max.max((t1 - t0) as f64 / 1e3);
                if fate.dropped {
                    real.s.lost += 1;
                    real.spare.push(bytes);
                } else {
                    real.held.push_back(Held {
                        due_ns: trace.capture_ns + (fate.delivery_s * 1e9) as u64,
                        trace,
                        sim_ns,
                        bytes,
                    });
                    self.deliver(ports)?;
                }
                return Ok(true);
            }
            let canvases = &mut self.canvases;
            // a sample of the pool that held an earlier frame only has that frame's discs
            // painted over with its background; a new one gets the whole background
            let head = self.head.as_ref().map(|h| (h, &mut self.s.head_angles.0));
            publish(out, camera, trace, sim_ns, false, head, |data, key| {
                let (_, canvas) = r.render_reusing(&body, data, canvases.get(&key));
                match canvas {
                    Some(c) => canvases.insert(key, c),
                    None => canvases.remove(&key),
                };
                Some((size.0, size.1, trace.capture_ns))
            })?;
            let t1 = now_ns();
            self.timer.record(trace.capture_ns, t0, t1);
            self.s.render_us_max = self.s.render_us_max.max((t1 - t0) as f64 / 1e3);
            Ok(true)
        } else if let Some(c) = self.capture.as_mut() {
            let mut err = None;
            let mut delivered = None;
            let head = self.head.as_ref().map(|h| (h, &mut self.s.head_angles.0));
            let sent = publish(out, camera, trace, sim_ns, true, head, |data, _| {
                match c.read(data, now_ns()) {
                    Ok(Some(f)) => {
                        delivered = Some((f.width, f.height));
                        // a frame of another size than the rig's is never published
                        ((f.width, f.height) == size).then_some((f.width, f.height, f.capture_ns))
                    }
                    Ok(None) => None,
                    Err(e) => {
                        err = Some(e);
                        None
                    }
                }
            })?;
            if let Some(e) = err {
                return Err(anyhow::anyhow!(e).context(format!("camera {}", camera.as_str())));
            }
            if let Some((w, h)) = delivered.filter(|d| *d != size) {
                anyhow::bail!(
                    "camera {}: the source {:?} delivers {w}x{h} frames but the rig {} describes this camera at {}x{}: calibrate it at the size it delivers, or set the rig's width and height",
                    camera.as_str(),
                    self.source,
                    self.rig_source,
                    size.0,
                    size.1
                );
            }
            Ok(sent)
        } else {
            Ok(false)
        }
    }
}
