//! The recorder process: every topic of the set into one MCAP file.
//!
//! Two threads, both in the background: the receiver (which also sends the heartbeat) at
//! nice 10, the writer at nice 19, or SCHED_IDLE with `--background idle`.
//!
//! The service's loop is never woken by the set's messages: waking with the cameras'
//! trigger would take a core from them at the worst moment. Every `--poll-ms` (5 ms) it
//! drains every subscriber. It copies each message (a frame's pixels only when the frame
//! policy keeps the image and fewer than `--image-buffers` images are waiting) and hands it
//! to the writer with a non-blocking send; the writer thread encodes and writes.
//!
//! Nothing the recorder does waits on the loop's services, and the loop never waits on the
//! recorder. A full queue or no free image buffer is counted as missed per topic, as is a
//! seq that never arrived (see [`crate::policy::Tally`]), and the summary says so.
//!
//! The writer also follows the supervisor's `events.log` (the run's events), and at the end
//! writes the counts as the file's `dualcam.recorder.summary` metadata, finishes the file
//! (index, footer) and writes the same summary beside it as `<file>.json`.
//!
//! With `--ring S` it writes no whole recording: the writer keeps the last S seconds in a
//! ring ([`crate::ring`]) and writes `ring-NNN-<trigger>.mcap` into the run directory when a
//! trigger fires (with `--ring-after` seconds after it), each listed in `events.log`.

use std::collections::BTreeMap;
use std::io::{Read, Seek};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::Context;
use dualcam_ipc::{
    Actuation, BlobList, ControlCommand, ControllerState, Frame, Heartbeat, PlantState,
    PoseEstimate, RecorderProgress, RoverState, TransmitterControl, TransmitterStatus, Trigger,
    names,
};
use dualcam_runtime::{
    ActorSpec, Event, EventSubscriber, Exit, Flow, LoopCtx, Qos, Service, supervision,
};
use serde::Serialize;

use crate::policy::{Compress, FramePolicy, Tally, TopicCount};
use crate::topics::{self, FrameHeader, Msg, TOPICS};
use crate::writer::{Clock, FileOptions, McapFile, realtime_ns};
use dualcam_runtime::{RUN_DIR_ENV, quiet};

/// Arguments of `dualcam-recorder`.
#[derive(Debug, Clone, clap::Args)]
pub struct RecorderArgs {
    /// The MCAP file to write (it must not exist); default `recording.mcap` in the run
    /// directory (`$DUALCAM_RUN_DIR`, which `dualcam up` sets).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Which frames' images to write: all, every:N (seq a multiple of N) or none; every
    /// frame's header and trace are written whatever this says.
    #[arg(long, default_value = "all")]
    pub frames: FramePolicy,
    /// Chunk compression.
    #[arg(long, value_enum, default_value_t = Compress::Zstd)]
    pub compress: Compress,
    /// The topics to subscribe, comma-separated (default: every topic a set can have).
    #[arg(long, value_delimiter = ',', value_parser = parse_topic)]
    pub topics: Vec<String>,
    /// A file to attach (the rig, a colour table, a mission, the transmitter's config),
    /// under the name given here.
    #[arg(long = "attach")]
    pub attach: Vec<PathBuf>,
    /// The supervisor's event log to follow (default: `events.log` of the run directory,
    /// when there is one).
    #[arg(long)]
    pub events: Option<PathBuf>,
    /// Images waiting for the writer at most (each 600 KB); beyond, a frame's image is
    /// missed and its header still recorded.
    #[arg(long, default_value_t = 32, value_parser = clap::value_parser!(u32).range(1..=4096))]
    pub image_buffers: u32,
    /// Messages waiting for the writer at most; beyond, a message is missed.
    #[arg(long, default_value_t = 4096, value_parser = clap::value_parser!(u32).range(16..=1_000_000))]
    pub queue: u32,
    /// Publish the progress on the compared streams (`recorder/progress`) for a lock-step
    /// replay to wait on.
    #[arg(long)]
    pub progress: bool,
    /// How often the subscribers are drained, ms. The recorder is never woken by the set's
    /// messages (waking with the cameras' trigger would take a core from them at the worst
    /// moment); each topic's queue holds more than a period of its messages at the default.
    #[arg(long, default_value_t = 5.0, value_parser = dualcam_runtime::args::finite_in(0.5, 50.0))]
    pub poll_ms: f64,
    /// How the recorder stays out of the loop's way: `nice` (the receiver, which also sends
    /// the heartbeat, at nice 10, the writer at nice 19) or `idle` (the writer SCHED_IDLE:
    /// it then runs only on a CPU nothing else wants, and a busy machine starves it into
    /// missed images).
    #[arg(long, value_enum, default_value_t = Background::Nice)]
    pub background: Background,
    /// A flight recorder's ring instead of a whole recording: the last SECONDS of every
    /// topic kept in memory and written, with `--ring-after` seconds after, when a trigger
    /// fires (a restart, hang, stall, promotion, aborted swap, failsafe, `dualcam record
    /// save`).
    #[arg(long, value_name = "SECONDS", value_parser = dualcam_runtime::args::finite_in(1.0, 600.0))]
    pub ring: Option<f64>,
    /// With --ring: seconds kept after a trigger (default: as many as before).
    #[arg(long, value_name = "SECONDS", requires = "ring", value_parser = dualcam_runtime::args::finite_in(0.0, 600.0))]
    pub ring_after: Option<f64>,
    /// With --ring: the most memory the ring holds, MB (the oldest goes first beyond it).
    #[arg(long, default_value_t = 1024, requires = "ring", value_parser = clap::value_parser!(u32).range(16..=65_536))]
    pub ring_mb: u32,
}

fn parse_topic(s: &str) -> Result<String, String> {
    match topics::info(s) {
        Some(i) => Ok(i.topic.to_string()),
        None => Err(format!(
            "no topic {s:?} a recorder knows; the topics: {}",
            TOPICS
                .iter()
                .map(|i| i.topic)
                .collect::<Vec<_>>()
                .join(", ")
        )),
    }
}

impl RecorderArgs {
    /// Whether `topic` is subscribed.
    pub fn wants(&self, topic: &str) -> bool {
        self.topics.is_empty() || self.topics.iter().any(|t| t == topic)
    }

    fn run_dir() -> Option<PathBuf> {
        std::env::var_os(RUN_DIR_ENV).map(PathBuf::from)
    }

    /// The file to write.
    pub fn out_path(&self) -> anyhow::Result<PathBuf> {
        match (&self.out, Self::run_dir()) {
            (Some(p), _) => Ok(p.clone()),
            // a restarted recorder writes a new part: recording-2.mcap, …
            (None, Some(d)) => Ok((1..)
                .map(|n| {
                    d.join(if n == 1 {
                        "recording.mcap".to_string()
                    } else {
                        format!("recording-{n}.mcap")
                    })
                })
                .find(|p| !p.exists())
                .unwrap_or_else(|| d.join("recording.mcap"))),
            (None, None) => anyhow::bail!(
                "no --out, and no run directory (${RUN_DIR_ENV}, which dualcam up sets): say where to write the recording"
            ),
        }
    }

    fn events_path(&self) -> Option<PathBuf> {
        self.events
            .clone()
            .or_else(|| Self::run_dir().map(|d| d.join("events.log")))
    }
}

dualcam_runtime::ports! {
    /// The recorder's ports: a subscriber on every topic it records.
    pub struct RecorderPorts(a: RecorderArgs) {
        inputs RecorderInput {}
        polled {
            /// The cameras' trigger.
            trigger: Trigger = names::TRIGGER, Qos::TRIGGER, when a.wants(names::TRIGGER);
            /// Ground frames.
            frames_ground: Frame = names::FRAMES_GROUND, Qos::FRAMES,
                when a.wants(names::FRAMES_GROUND);
            /// On-board frames.
            frames_onboard: Frame = names::FRAMES_ONBOARD, Qos::FRAMES,
                when a.wants(names::FRAMES_ONBOARD);
            /// Ground blobs.
            blobs_ground: BlobList = names::BLOBS_GROUND, Qos::STREAM,
                when a.wants(names::BLOBS_GROUND);
            /// On-board blobs.
            blobs_onboard: BlobList = names::BLOBS_ONBOARD, Qos::STREAM,
                when a.wants(names::BLOBS_ONBOARD);
            /// Poses.
            pose: PoseEstimate = names::POSE, Qos::STREAM, when a.wants(names::POSE);
            /// Commands of every generation.
            command: ControlCommand = names::COMMAND, Qos::MULTI,
                when a.wants(names::COMMAND);
            /// The controllers' state.
            controller_state: ControllerState = names::CONTROLLER_STATE,
                Qos::LATEST, when a.wants(names::CONTROLLER_STATE);
            /// Actuations.
            actuation: Actuation = names::ACTUATION, Qos::STREAM,
                when a.wants(names::ACTUATION);
            /// The transmitter's status.
            tx_status: TransmitterStatus = names::TRANSMITTER_STATUS, Qos::LATEST,
                when a.wants(names::TRANSMITTER_STATUS);
            /// The transmitter's control requests.
            tx_control: TransmitterControl = names::TRANSMITTER_CONTROL,
                Qos::MULTI, when a.wants(names::TRANSMITTER_CONTROL);
            /// Plant truth.
            plant: PlantState = names::PLANT, Qos::STREAM, when a.wants(names::PLANT);
            /// The robot carrying the ground camera.
            rover: RoverState = names::ROVER, Qos::STREAM, when a.wants(names::ROVER);
            /// Every service's heartbeat.
            heartbeat: Heartbeat = names::HEARTBEAT, Qos::HEARTBEAT,
                when a.wants(names::HEARTBEAT);
        }
        outputs {
            /// Progress on the compared streams (replays).
            progress: RecorderProgress = names::RECORDER_PROGRESS, Qos::LATEST, when a.progress;
        }
    }
}

/// One message for the writer.
#[derive(Clone)]
struct Item {
    topic: &'static str,
    log_time: u64,
    msg: Msg,
}

/// What the recorder did, printed as one JSON line at the end and written beside the file.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RecorderSummary {
    /// The file.
    pub file: PathBuf,
    /// Its size, bytes.
    pub bytes: u64,
    /// Seconds recorded.
    pub seconds: f64,
    /// Megabytes (10⁶ B) written per second.
    pub mb_per_s: f64,
    /// The frame policy and compression.
    pub frames: String,
    /// Chunk compression.
    pub compress: String,
    /// The writer thread's scheduling.
    pub writer_scheduling: Nice,
    /// The receiving thread's scheduling.
    pub receiver_scheduling: Nice,
    /// Supervisor events written.
    pub events: u64,
    /// Messages missed over every topic.
    pub missed_total: u64,
    /// Per topic.
    pub topics: BTreeMap<String, TopicCount>,
    /// Why the writer stopped early, if it did (the file is then truncated).
    pub writer_error: Option<String>,
    /// With --ring: what the ring held and wrote.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ring: Option<RingReport>,
}

/// What the ring did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RingReport {
    /// Seconds kept before a trigger, and after.
    pub span_s: f64,
    pub after_s: f64,
    /// The most it held at once, MB, and the messages dropped for its memory bound.
    pub held_max_mb: f64,
    pub dropped_for_memory: u64,
    /// The files written.
    pub saves: Vec<RingSaved>,
    /// Saves that failed, and why.
    pub errors: Vec<String>,
}

/// One file the ring wrote.
#[derive(Debug, Clone, Serialize)]
pub struct RingSaved {
    pub file: PathBuf,
    pub trigger: String,
    /// Triggers it took in.
    pub triggers: usize,
    /// The later triggers it took in, in order (the first is `trigger`).
    pub joined: Vec<String>,
    pub messages: u64,
    pub bytes: u64,
    /// Seconds it holds before and after its trigger.
    pub before_s: f64,
    pub after_s: f64,
}

/// The file `dualcam record save` leaves in the run directory for the ring (its content:
/// the reason), taken within 200 ms.
pub const SAVE_REQUEST: &str = "record-save";

/// The background scheduling of the recorder's threads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Background {
    /// SCHED_IDLE: runs only when nothing else wants the CPU.
    Idle,
    /// Normal scheduling, niced.
    Nice,
}

/// A thread's scheduling as applied (`None`, with the refusal, when not).
#[derive(Debug, Clone, Default, Serialize)]
pub struct Nice {
    /// Applied (`SCHED_IDLE`, `nice 19`).
    pub applied: Option<String>,
    /// Why not.
    pub refused: Option<String>,
}

impl From<Result<String, String>> for Nice {
    fn from(r: Result<String, String>) -> Self {
        match r {
            Ok(n) => Self {
                applied: Some(n),
                refused: None,
            },
            Err(e) => Self {
                applied: None,
                refused: Some(e),
            },
        }
    }
}

/// The recorder's state.
pub struct RecorderService {
    frames: FramePolicy,
    image_limit: usize,
    images_in_flight: Arc<AtomicUsize>,
    tx: Option<SyncSender<Item>>,
    writer: Option<JoinHandle<WriterEnd>>,
    tally: Tally,
    out: PathBuf,
    compress: Compress,
    started: Instant,
    receiver_nice: Result<String, String>,
    writer_nice: Arc<std::sync::Mutex<Result<String, String>>>,
    progress: RecorderProgress,
    poll: Duration,
    writer_tid: Arc<std::sync::atomic::AtomicI32>,
}

struct WriterEnd {
    file: Option<McapFile>,
    error: Option<String>,
    ring: Option<RingReport>,
}

/// Keeps the images' memory in the process: a kept image (600 KiB) is allocated by the
/// receiver and freed by the writer or the ring. glibc may map such a block anew (below its
/// dynamic threshold's first rise) and trim freed memory back to the kernel, each time
/// costing fresh pages (faults, zeroing) on the loop's cores; here the blocks always come
/// from the heap and freed ones are reused. The memory held is the ring's or the queue's,
/// bounded as before; it is simply not handed back between images. Called before any thread
/// starts. Returns what glibc refused.
fn keep_image_memory() -> Vec<&'static str> {
    let mut refused = Vec::new();
    // SAFETY: mallopt takes plain integers and changes only the allocator's thresholds.
    unsafe {
        // glibc's largest threshold (32 MiB on 64-bit): any image comes from the heap
        if libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20) == 0 {
            refused.push("M_MMAP_THRESHOLD");
        }
        if libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX) == 0 {
            refused.push("M_TRIM_THRESHOLD");
        }
    }
    refused
}

/// Puts the calling thread in the background: SCHED_IDLE, or the niceness `nice`.
fn set_background(how: Background, nice: i32) -> Result<String, String> {
    match how {
        Background::Idle => {
            let p = libc::sched_param { sched_priority: 0 };
            // SAFETY: pid 0 is the calling thread; `p` outlives the call.
            let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &p) };
            if r == 0 {
                Ok("SCHED_IDLE".into())
            } else {
                Err(format!(
                    "sched_setscheduler(SCHED_IDLE): {}",
                    std::io::Error::last_os_error()
                ))
            }
        }
        Background::Nice => dualcam_runtime::realtime::nice_thread(nice).map_err(|e| e.to_string()),
    }
}

impl Service for RecorderService {
    const BINARY: &'static str = "dualcam-recorder";
    const ABOUT: &'static str = "Records every topic of the set into one MCAP file";
    type Ports = RecorderPorts;
    type Summary = RecorderSummary;

    fn spec(_: &RecorderArgs) -> ActorSpec {
        ActorSpec {
            // in the background, its ticks come when the CPU is free: late is not missed
            tick_deadline: false,
            ..ActorSpec::new("recorder", "recorder")
        }
    }

    fn start(a: &RecorderArgs) -> anyhow::Result<Self> {
        let refused = keep_image_memory();
        if !refused.is_empty() {
            tracing::warn!(
                "the allocator refused {refused:?}: each image's memory is mapped and returned anew"
            );
        }
        if a.ring.is_some() {
            return Self::start_ring(a);
        }
        let out = a.out_path()?;
        if out.exists() {
            anyhow::bail!(
                "{} exists: a recording is never overwritten; remove it or give another --out",
                out.display()
            );
        }
        let file = FileHead::of(a)?.create(&out)?;
        let events = a.events_path();
        Self::with_writer(a, out, move |rx, in_flight| {
            write_loop(file, rx, in_flight, events)
        })
    }

    fn tick(&self) -> Option<Duration> {
        Some(self.poll)
    }

    fn opened(&mut self, _: &RecorderPorts, _: &dualcam_runtime::Actor) -> anyhow::Result<()> {
        self.started = Instant::now();
        Ok(())
    }

    fn handle(
        &mut self,
        event: Event<RecorderInput>,
        p: &RecorderPorts,
        ctx: &mut LoopCtx,
    ) -> anyhow::Result<Flow> {
        if event != Event::Tick {
            return Ok(Flow::Continue);
        }
        self.take(&p.trigger, names::TRIGGER, ctx, |m| Msg::Trigger(*m));
        self.frames(&p.frames_ground, names::FRAMES_GROUND, ctx);
        self.frames(&p.frames_onboard, names::FRAMES_ONBOARD, ctx);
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
        self.take(&p.tx_control, names::TRANSMITTER_CONTROL, ctx, |m| {
            Msg::TxControl(*m)
        });
        self.take(&p.plant, names::PLANT, ctx, |m| Msg::Plant(*m));
        self.take(&p.rover, names::ROVER, ctx, |m| Msg::Rover(*m));
        self.take(&p.heartbeat, names::HEARTBEAT, ctx, |m| Msg::Heartbeat(*m));
        if let Some(port) = &p.progress {
            let before = self.progress.messages;
            self.progress.messages = self.tally_taken();
            if self.progress.messages != before {
                self.progress.stamp_ns = dualcam_runtime::now_ns();
                port.send_copy(self.progress)?;
            }
        }
        if self.writer.as_ref().is_some_and(|w| w.is_finished()) {
            // the writer gave up (a full disk): the summary says why
            return Ok(Flow::Stop);
        }
        Ok(Flow::Continue)
    }

    fn finish(
        mut self,
        _: Exit,
        _: &RecorderPorts,
        _: &LoopCtx,
    ) -> anyhow::Result<RecorderSummary> {
        drop(self.tx.take());
        // on the way down the writer must finish the file within the supervisor's grace:
        // back to normal scheduling, so a busy machine cannot starve it into a SIGKILL
        let tid = self.writer_tid.load(Ordering::Acquire);
        if tid > 0 {
            let p = libc::sched_param { sched_priority: 0 };
            // SAFETY: `tid` is our writer thread (alive until joined below); `p` outlives
            // the call.
            unsafe {
                libc::sched_setscheduler(tid, libc::SCHED_OTHER, &p);
                libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, 0);
            }
        }
        let end = match self.writer.take().map(JoinHandle::join) {
            Some(Ok(end)) => end,
            Some(Err(_)) => WriterEnd {
                file: None,
                error: Some("the writer thread panicked".into()),
                ring: None,
            },
            None => WriterEnd {
                file: None,
                error: Some("no writer".into()),
                ring: None,
            },
        };
        let seconds = self.started.elapsed().as_secs_f64();
        let mut s = RecorderSummary {
            file: self.out.clone(),
            seconds,
            frames: self.frames.to_string(),
            compress: self.compress.as_str().into(),
            writer_scheduling: self
                .writer_nice
                .lock()
                .map_or(Err("unknown".into()), |g| g.clone())
                .into(),
            receiver_scheduling: self.receiver_nice.clone().into(),
            writer_error: end.error,
            ..RecorderSummary::default()
        };
        if let Some(ring) = end.ring {
            s.topics = self.tally.counts().clone();
            s.missed_total = s.topics.values().map(|c| c.missed).sum();
            s.bytes = ring.saves.iter().map(|f| f.bytes).sum();
            s.mb_per_s = s.bytes as f64 / 1e6 / seconds.max(1e-9);
            s.ring = Some(ring);
            let beside = self.out.join("ring.json");
            if let Err(e) = std::fs::write(&beside, serde_json::to_string_pretty(&s)?) {
                tracing::warn!("cannot write {}: {e}", beside.display());
            }
            return Ok(s);
        }
        if let Some(file) = end.file {
            self.tally.merge(&file.tally);
            s.events = file.events;
            s.topics = self.tally.counts().clone();
            s.missed_total = s.topics.values().map(|c| c.missed).sum();
            let json = serde_json::to_string(&s).unwrap_or_default();
            let mut meta = BTreeMap::new();
            meta.insert("json".to_string(), json);
            match file.finish(meta) {
                Ok(bytes) => s.bytes = bytes,
                Err(e) => s.writer_error = Some(e.to_string()),
            }
        } else {
            s.topics = self.tally.counts().clone();
            s.missed_total = s.topics.values().map(|c| c.missed).sum();
            s.bytes = std::fs::metadata(&self.out).map_or(0, |m| m.len());
        }
        s.mb_per_s = s.bytes as f64 / 1e6 / seconds.max(1e-9);
        let beside = self.out.with_extension("json");
        if let Err(e) = std::fs::write(&beside, serde_json::to_string_pretty(&s)?) {
            tracing::warn!("cannot write {}: {e}", beside.display());
        }
        if let Some(e) = &s.writer_error {
            anyhow::bail!("the recording {} is incomplete: {e}", self.out.display());
        }
        Ok(s)
    }
}

impl RecorderService {
    /// The ring's recorder: nothing written until a trigger fires.
    fn start_ring(a: &RecorderArgs) -> anyhow::Result<Self> {
        let dir = match (&a.out, RecorderArgs::run_dir()) {
            (Some(d), _) => d.clone(),
            (None, Some(d)) => d,
            (None, None) => anyhow::bail!(
                "--ring: no --out directory, and no run directory (${RUN_DIR_ENV}, which dualcam up sets): say where the ring's files go"
            ),
        };
        if !dir.is_dir() {
            anyhow::bail!(
                "--ring --out {}: not a directory (the ring writes one file per trigger into it)",
                dir.display()
            );
        }
        let span = a.ring.unwrap_or(30.0);
        let setup = RingSetup {
            dir: dir.clone(),
            head: FileHead::of(a)?,
            span_ns: (span * 1e9) as u64,
            after_ns: (a.ring_after.unwrap_or(span) * 1e9) as u64,
            max_bytes: a.ring_mb as usize * 1_000_000,
            events_log: RecorderArgs::run_dir().map(|d| d.join("events.log")),
        };
        let events = a.events_path();
        Self::with_writer(a, dir, move |rx, in_flight| {
            ring_loop(setup, rx, in_flight, events)
        })
    }

    /// The recorder with its writer thread running `work` (in the background).
    fn with_writer(
        a: &RecorderArgs,
        out: PathBuf,
        work: impl FnOnce(Receiver<Item>, Arc<AtomicUsize>) -> WriterEnd + Send + 'static,
    ) -> anyhow::Result<Self> {
        let (tx, rx) = std::sync::mpsc::sync_channel(a.queue as usize);
        let in_flight = Arc::new(AtomicUsize::new(0));
        let writer_nice = Arc::new(std::sync::Mutex::new(Err("not started".to_string())));
        let writer_tid = Arc::new(std::sync::atomic::AtomicI32::new(0));
        let writer = {
            let in_flight = Arc::clone(&in_flight);
            let nice = Arc::clone(&writer_nice);
            let background = a.background;
            let tid = Arc::clone(&writer_tid);
            std::thread::Builder::new()
                .name("mcap-writer".into())
                .spawn(move || {
                    // SAFETY: gettid has no preconditions.
                    tid.store(unsafe { libc::gettid() }, Ordering::Release);
                    let n = set_background(background, 19);
                    if let Err(e) = &n {
                        tracing::warn!("the writer runs at normal priority: {e}");
                    }
                    if let Ok(mut g) = nice.lock() {
                        *g = n;
                    }
                    work(rx, in_flight)
                })
                .context("starting the writer thread")?
        };
        // the loop's thread (this one); the writer set its own
        // the receiver sends the heartbeat: it must run on a busy machine too (SCHED_IDLE
        // could starve it into a hang), so it is niced, never idle
        let receiver_nice = set_background(Background::Nice, 10);
        if let Err(e) = &receiver_nice {
            tracing::warn!("the receiver runs at normal priority: {e}");
        }
        Ok(Self {
            frames: a.frames,
            image_limit: a.image_buffers as usize,
            images_in_flight: in_flight,
            tx: Some(tx),
            writer: Some(writer),
            tally: Tally::default(),
            out,
            compress: a.compress,
            started: Instant::now(),
            receiver_nice,
            writer_nice,
            progress: RecorderProgress::default(),
            poll: Duration::from_secs_f64(a.poll_ms / 1e3),
            writer_tid,
        })
    }

    fn tally_taken(&self) -> u64 {
        self.progress.taken.iter().sum()
    }

    /// Notes a compared stream's message in the progress.
    fn note(&mut self, topic: &str, msg: &Msg) {
        let seq = msg.seq().unwrap_or(0);
        let p = &mut self.progress;
        match topic {
            names::COMMAND => {
                p.last_command_seq = seq;
                p.taken[0] += 1;
            }
            names::POSE => {
                p.last_pose_seq = seq;
                p.taken[1] += 1;
            }
            names::BLOBS_GROUND => {
                p.last_blobs_seq[0] = seq;
                p.taken[2] += 1;
            }
            names::BLOBS_ONBOARD => {
                p.last_blobs_seq[1] = seq;
                p.taken[3] += 1;
            }
            _ => {}
        }
    }

    fn send(&mut self, topic: &'static str, msg: Msg, ctx: &mut LoopCtx) {
        self.note(topic, &msg);
        // a topic's one publisher counts its seq, or each of the processes that share it
        let source = msg.source();
        let counted = source.is_some() || topics::info(topic).is_some_and(|i| i.seq_counted);
        self.tally.arrived_from(
            topic,
            source.as_deref(),
            counted.then(|| msg.seq()).flatten(),
        );
        let Some(tx) = &self.tx else { return };
        let image = matches!(msg, Msg::Frame(_, Some(_)));
        let item = Item {
            topic,
            log_time: realtime_ns(),
            msg,
        };
        let taken = match tx.try_send(item) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => false,
            Err(TrySendError::Disconnected(_)) => false,
        };
        if !taken {
            ctx.dropped += 1;
            if image {
                self.images_in_flight.fetch_sub(1, Ordering::AcqRel);
            }
        } else {
            ctx.produced += 1;
        }
        self.tally.queued(topic, taken);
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
            self.send(topic, m, ctx);
        }
    }

    fn frames(
        &mut self,
        port: &Option<EventSubscriber<Frame>>,
        topic: &'static str,
        ctx: &mut LoopCtx,
    ) {
        let Some(port) = port else { return };
        quiet(port);
        let mut got = Vec::new();
        let mut lost_images = 0;
        port.drain(|f| {
            let keep = self.frames.keeps(f.trace.seq);
            let px = if keep
                && self.images_in_flight.fetch_add(1, Ordering::AcqRel) < self.image_limit
            {
                Some(f.pixels().to_vec())
            } else {
                if keep {
                    self.images_in_flight.fetch_sub(1, Ordering::AcqRel);
                    lost_images += 1;
                }
                None
            };
            got.push(Msg::Frame(FrameHeader::of(f, px.is_some()), px));
        });
        for _ in 0..lost_images {
            self.tally.image(topic, false);
        }
        for m in got {
            if matches!(m, Msg::Frame(_, Some(_))) {
                self.tally.image(topic, true);
            }
            self.send(topic, m, ctx);
        }
    }
}

/// The writer thread: messages to the file until the receiver hangs up, the event log
/// followed every 200 ms.
fn write_loop(
    mut file: McapFile,
    rx: Receiver<Item>,
    in_flight: Arc<AtomicUsize>,
    events: Option<PathBuf>,
) -> WriterEnd {
    let mut follow = events.map(EventFollower::new);
    let mut next_poll = Instant::now();
    loop {
        let r = rx.recv_timeout(Duration::from_millis(200));
        let done = matches!(r, Err(RecvTimeoutError::Disconnected));
        if let Ok(item) = r {
            let image = matches!(item.msg, Msg::Frame(_, Some(_)));
            let w = file.write(item.topic, item.log_time, item.msg);
            if image {
                in_flight.fetch_sub(1, Ordering::AcqRel);
            }
            if let Err(e) = w {
                return WriterEnd {
                    file: None,
                    error: Some(e.to_string()),
                    ring: None,
                };
            }
        }
        if done || Instant::now() >= next_poll {
            next_poll = Instant::now() + Duration::from_millis(200);
            if let Some(f) = follow.as_mut() {
                for line in f.new_lines() {
                    if let Err(e) = file.event(&line, realtime_ns()) {
                        return WriterEnd {
                            file: None,
                            error: Some(e.to_string()),
                            ring: None,
                        };
                    }
                }
            }
        }
        if done {
            return WriterEnd {
                file: Some(file),
                error: None,
                ring: None,
            };
        }
    }
}

/// What every file of a recorder begins with: the run's metadata and the attachments.
#[derive(Clone)]
struct FileHead {
    compress: Compress,
    run: BTreeMap<String, String>,
    attachments: Vec<(String, Vec<u8>)>,
    clock: Clock,
}

impl FileHead {
    fn of(a: &RecorderArgs) -> anyhow::Result<Self> {
        let mut attachments = Vec::new();
        for p in &a.attach {
            let data = std::fs::read(p)
                .with_context(|| format!("--attach {}: cannot read it", p.display()))?;
            attachments.push((p.display().to_string(), data));
        }
        if let Some(d) = RecorderArgs::run_dir() {
            let m = d.join("manifest.toml");
            if let Ok(data) = std::fs::read(&m) {
                attachments.push(("manifest.toml".into(), data));
            }
        }
        let mut run = BTreeMap::new();
        let cwd = std::env::current_dir().unwrap_or_default();
        run.insert("workdir".into(), cwd.display().to_string());
        run.insert("frames".into(), a.frames.to_string());
        run.insert("started_unix_ns".into(), realtime_ns().to_string());
        run.insert("version".into(), env!("CARGO_PKG_VERSION").into());
        if let Some(d) = RecorderArgs::run_dir() {
            run.insert("run_dir".into(), d.display().to_string());
        }
        if let Ok(pid) = std::env::var(supervision::SUPERVISOR_PID_ENV) {
            run.insert("supervisor_pid".into(), pid);
        }
        Ok(Self {
            compress: a.compress,
            run,
            attachments,
            clock: Clock::now(),
        })
    }

    /// A new file at `path` with this head written.
    fn create(&self, path: &Path) -> Result<McapFile, crate::writer::WriteError> {
        let mut file = McapFile::create(
            path,
            &FileOptions {
                compress: self.compress,
                run: self.run.clone(),
            },
            self.clock,
        )?;
        for (name, data) in &self.attachments {
            let media = if name.ends_with(".toml") {
                "application/toml"
            } else {
                "text/plain"
            };
            file.attach(name, media, data)?;
        }
        Ok(file)
    }
}

/// The ring's settings.
struct RingSetup {
    dir: PathBuf,
    head: FileHead,
    span_ns: u64,
    after_ns: u64,
    max_bytes: usize,
    /// Where each file written is listed.
    events_log: Option<PathBuf>,
}

/// What the ring holds: the set's messages and the supervisor's event lines.
#[derive(Clone)]
enum RingItem {
    Msg(Box<Item>),
    Event(String),
}

/// About the bytes an item holds in memory.
fn item_bytes(i: &Item) -> usize {
    match &i.msg {
        Msg::Frame(_, Some(px)) => px.len() + 256,
        Msg::ControllerState(_) => std::mem::size_of::<ControllerState>() + 64,
        _ => 512,
    }
}

/// The ring's writer thread: items into the ring, event lines and save requests every
/// 200 ms, a file per save when its after-time is over (and what is pending at the end).
fn ring_loop(
    setup: RingSetup,
    rx: Receiver<Item>,
    in_flight: Arc<AtomicUsize>,
    events: Option<PathBuf>,
) -> WriterEnd {
    use crate::ring::{MissBursts, Ring, Saver, trigger_of_event};
    let mut ring: Ring<RingItem> = Ring::new(setup.span_ns, setup.max_bytes);
    let mut saver = Saver::new(setup.span_ns, setup.after_ns);
    let mut bursts = MissBursts::default();
    let mut follow = events.map(EventFollower::new);
    let mut report = RingReport {
        span_s: setup.span_ns as f64 * 1e-9,
        after_s: setup.after_ns as f64 * 1e-9,
        ..RingReport::default()
    };
    let mut failsafe = false;
    let mut next_poll = Instant::now();
    let request = setup.dir.join(SAVE_REQUEST);
    loop {
        let r = rx.recv_timeout(Duration::from_millis(200));
        let done = matches!(r, Err(RecvTimeoutError::Disconnected));
        if let Ok(item) = r {
            if matches!(item.msg, Msg::Frame(_, Some(_))) {
                // in the ring an image counts against its memory bound, not the queue's
                in_flight.fetch_sub(1, Ordering::AcqRel);
            }
            if let Msg::TxStatus(st) = &item.msg {
                let now = st.phase >= dualcam_ipc::TransmitterPhase::FailsafeHold as u8;
                if now && !failsafe {
                    saver.trigger("failsafe", item.log_time);
                }
                failsafe = now;
            }
            if let Msg::Heartbeat(h) = &item.msg
                && let Some(t) = bursts.beat(
                    &dualcam_ipc::name_str(&h.instance),
                    h.pid,
                    h.stamp_ns,
                    h.cycles,
                    h.deadline_misses,
                )
            {
                saver.trigger(&t, item.log_time);
            }
            let bytes = item_bytes(&item);
            ring.push(
                item.log_time,
                bytes,
                RingItem::Msg(Box::new(item)),
                saver.keep_from(),
            );
            report.held_max_mb = report.held_max_mb.max(ring.bytes() as f64 / 1e6);
        }
        if !done && Instant::now() < next_poll {
            continue;
        }
        next_poll = Instant::now() + Duration::from_millis(200);
        let now = realtime_ns();
        for line in follow
            .as_mut()
            .map(EventFollower::new_lines)
            .unwrap_or_default()
        {
            if crate::ring::is_stop(&line) {
                saver.close();
            }
            if let Some(t) = trigger_of_event(&line) {
                saver.trigger(&t, now);
            }
            ring.push(
                now,
                line.len() + 64,
                RingItem::Event(line),
                saver.keep_from(),
            );
        }
        if let Ok(reason) = std::fs::read_to_string(&request) {
            let _ = std::fs::remove_file(&request);
            let reason = reason.trim();
            saver.trigger(if reason.is_empty() { "save" } else { reason }, now);
        }
        if let Some(save) = saver.due(now, done) {
            match write_save(&setup, &ring, &save, saver.written) {
                Ok(saved) => {
                    list_save(&setup, &saved);
                    report.saves.push(saved);
                }
                Err(e) => {
                    tracing::warn!("the ring's save for {} failed: {e}", save.trigger);
                    report.errors.push(format!("{}: {e}", save.trigger));
                }
            }
        }
        if done {
            report.dropped_for_memory = ring.dropped_for_bytes;
            return WriterEnd {
                file: None,
                error: None,
                ring: Some(report),
            };
        }
    }
}

/// Writes a save's items (taken out of the ring) into their own file.
fn write_save(
    setup: &RingSetup,
    ring: &crate::ring::Ring<RingItem>,
    save: &crate::ring::Save,
    n: u64,
) -> Result<RingSaved, crate::writer::WriteError> {
    let path = setup.dir.join(crate::ring::file_name(n, &save.trigger));
    let mut file = setup.head.create(&path)?;
    let (mut first, mut last) = (None, save.at_ns);
    let mut messages = 0u64;
    // each item copied as it is written: no second copy of the ring at once
    for (t, item) in ring.from(save.from_ns) {
        first.get_or_insert(t);
        last = t;
        match item.clone() {
            RingItem::Msg(i) => {
                let i = *i;
                file.write(i.topic, i.log_time, i.msg)?;
                messages += 1;
            }
            RingItem::Event(line) => file.event(&line, t)?,
        }
    }
    let first = first.unwrap_or(save.at_ns);
    let mut meta = BTreeMap::new();
    meta.insert("trigger".to_string(), save.trigger.clone());
    meta.insert("trigger_unix_ns".to_string(), save.at_ns.to_string());
    meta.insert("triggers".to_string(), save.triggers().to_string());
    if !save.joined.is_empty() {
        meta.insert("joined".to_string(), save.joined.join(","));
    }
    let bytes = file.finish(meta)?;
    Ok(RingSaved {
        file: path,
        trigger: save.trigger.clone(),
        triggers: save.triggers(),
        joined: save.joined.clone(),
        messages,
        bytes,
        before_s: save.at_ns.saturating_sub(first) as f64 * 1e-9,
        after_s: last.saturating_sub(save.at_ns) as f64 * 1e-9,
    })
}

/// Lists a save in the run's `events.log` (one appended line, as the supervisor writes).
fn list_save(setup: &RingSetup, saved: &RingSaved) {
    tracing::info!(
        file = %saved.file.display(),
        trigger = %saved.trigger,
        messages = saved.messages,
        "the ring wrote the seconds around a trigger"
    );
    let Some(log) = &setup.events_log else { return };
    let line = dualcam_runtime::event_line(serde_json::json!({
        "event": "ring_saved",
        "file": saved.file.display().to_string(),
        "trigger": saved.trigger,
        "joined": saved.joined,
        "messages": saved.messages,
    }));
    let appended = std::fs::File::options()
        .append(true)
        .open(log)
        .and_then(|mut f| std::io::Write::write_all(&mut f, line.as_bytes()));
    if let Err(e) = appended {
        tracing::warn!("{} not appended to: {e}", log.display());
    }
}

/// Reads the lines appended to a file since the last call (a partial last line waits).
pub struct EventFollower {
    path: PathBuf,
    offset: u64,
    partial: String,
}

impl EventFollower {
    /// Follows `path` from its start.
    pub fn new(path: PathBuf) -> Self {
        Self {
            path,
            offset: 0,
            partial: String::new(),
        }
    }

    /// The complete lines appended since the last call.
    pub fn new_lines(&mut self) -> Vec<String> {
        let Ok(mut f) = std::fs::File::open(&self.path) else {
            return Vec::new();
        };
        if f.seek(std::io::SeekFrom::Start(self.offset)).is_err() {
            return Vec::new();
        }
        let mut text = String::new();
        let Ok(n) = f.read_to_string(&mut text) else {
            return Vec::new();
        };
        self.offset += n as u64;
        self.partial.push_str(&text);
        let mut lines: Vec<String> = self.partial.split('\n').map(str::to_string).collect();
        self.partial = lines.pop().unwrap_or_default();
        lines.retain(|l| !l.trim().is_empty());
        lines
    }
}

/// The file a recorder writes beside its recording: its summary.
pub fn summary_path(recording: &Path) -> PathBuf {
    recording.with_extension("json")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_follower_returns_whole_lines_once() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("events.log");
        let mut f = EventFollower::new(p.clone());
        assert!(f.new_lines().is_empty(), "no file yet");
        std::fs::write(&p, "{\"a\":1}\n{\"b\":").unwrap();
        assert_eq!(f.new_lines(), ["{\"a\":1}"]);
        use std::io::Write;
        let mut h = std::fs::OpenOptions::new().append(true).open(&p).unwrap();
        h.write_all(b"2}\n\n{\"c\":3}\n").unwrap();
        assert_eq!(f.new_lines(), ["{\"b\":2}", "{\"c\":3}"]);
        assert!(f.new_lines().is_empty());
    }

    #[test]
    fn unknown_topics_are_refused_with_the_list() {
        let e = parse_topic("poses").unwrap_err();
        assert!(e.contains("pose") && e.contains("frames/ground"), "{e}");
        assert_eq!(parse_topic("pose").unwrap(), "pose");
    }
}
