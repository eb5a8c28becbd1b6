//! The player process: a recording's topics published again, in place of the services that
//! made them, for a replay (`dualcam replay`).
//!
//! `--replace cameras` publishes both cameras' frames (the recording must hold every image:
//! `--frames all`); `trackers` the blob lists; `estimator` the poses. Each message keeps
//! its seq, its simulated time and its payload bit for bit; its clock stamps are moved by
//! one constant (the replay's start minus the recording's), so every difference of stamps a
//! service computes (the estimator's and the controller's dt) is the recorded one.
//!
//! `--rate 1` publishes at the recorded pace. `--rate max` steps the set: the messages of one
//! seq, then a wait until the last thing the recording shows the set making of that seq
//! (its command, else its pose, else its blob lists) has come back, bounded by
//! `--step-timeout-ms`. Lock-step removes the timing from the replay (no pairing timeout,
//! no stale stream), which makes it deterministic. At the end of the file the player exits
//! (`completed`), which ends the replay's run (`ends-set`).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use dualcam_ipc::{
    BlobList, CameraId, ControlCommand, FRAME_MAX_BYTES, Frame, PoseEstimate, RecorderProgress,
    Trace, names,
};
use dualcam_runtime::{ActorSpec, Event, Exit, Flow, LoopCtx, Qos, Service, now_ns};
use serde::Serialize;

use crate::read::Recording;
use crate::topics::{self, FrameHeader};

/// What a replay takes from the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Replace {
    /// Both cameras' frames (the trackers, estimator, controller and transmitter run).
    Cameras,
    /// Both trackers' blob lists (the estimator, controller and transmitter run).
    Trackers,
    /// The poses (the controller and transmitter run).
    Estimator,
}

impl Replace {
    /// The topics the player publishes.
    pub fn topics(self) -> &'static [&'static str] {
        match self {
            Self::Cameras => &[names::FRAMES_GROUND, names::FRAMES_ONBOARD],
            Self::Trackers => &[names::BLOBS_GROUND, names::BLOBS_ONBOARD],
            Self::Estimator => &[names::POSE],
        }
    }

    /// The binaries whose work the file stands in for: the replaced services and those
    /// upstream of them (the plant drives the cameras, the robot the plant).
    pub fn replaced_binaries(self) -> &'static [&'static str] {
        match self {
            Self::Cameras => &["dualcam-camera", "dualcam-plant", "dualcam-robot"],
            Self::Trackers => &[
                "dualcam-camera",
                "dualcam-plant",
                "dualcam-robot",
                "dualcam-tracker",
            ],
            Self::Estimator => &[
                "dualcam-camera",
                "dualcam-plant",
                "dualcam-robot",
                "dualcam-tracker",
                "dualcam-estimator",
            ],
        }
    }

    /// The topics downstream services make in the replay, to be compared with the file's.
    pub fn compared(self) -> &'static [&'static str] {
        match self {
            Self::Cameras => &[
                names::BLOBS_GROUND,
                names::BLOBS_ONBOARD,
                names::POSE,
                names::COMMAND,
            ],
            Self::Trackers => &[names::POSE, names::COMMAND],
            Self::Estimator => &[names::COMMAND],
        }
    }

    /// The name `--replace` takes.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Cameras => "cameras",
            Self::Trackers => "trackers",
            Self::Estimator => "estimator",
        }
    }
}

/// `--rate`: the recorded pace or lock-step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Rate {
    /// The recorded pace times this factor.
    Paced(f64),
    /// Lock-step, as fast as the set goes.
    Max,
}

impl std::str::FromStr for Rate {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "max" {
            return Ok(Self::Max);
        }
        match s.parse::<f64>() {
            Ok(r) if r.is_finite() && (0.01..=100.0).contains(&r) => Ok(Self::Paced(r)),
            _ => Err(format!(
                "rate {s:?}: max (lock-step) or a factor of the recorded pace from 0.01 to 100 (1 = as recorded)"
            )),
        }
    }
}

/// Arguments of `dualcam-player`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlayerArgs {
    /// The recording.
    #[arg(long)]
    pub file: PathBuf,
    /// What to publish from it.
    #[arg(long, value_enum)]
    pub replace: Replace,
    /// max (lock-step) or a factor of the recorded pace.
    #[arg(long, default_value = "max")]
    pub rate: Rate,
    /// Lock-step: the longest wait for the set's answer to one seq, ms.
    #[arg(long, default_value_t = 2000.0, value_parser = dualcam_runtime::args::finite_in(1.0, 60_000.0))]
    pub step_timeout_ms: f64,
    /// Lock-step: also wait for the replay's recorder to have taken each step's messages
    /// (its `recorder/progress`), so that the replay never outruns its own recording.
    #[arg(long)]
    pub await_recorder: bool,
}

impl PlayerArgs {
    fn publishes(&self, topic: &str) -> bool {
        self.replace.topics().contains(&topic)
    }
    fn live(&self, topic: &str) -> bool {
        self.replace.compared().contains(&topic)
    }
}

dualcam_runtime::ports! {
    /// The player's ports: the replaced topics out, the set's answers in (lock-step).
    pub struct PlayerPorts(a: PlayerArgs) {
        inputs PlayerInput {
            /// Blob lists the live trackers make.
            BlobsGround => blobs_ground: BlobList = names::BLOBS_GROUND, Qos::STREAM,
                when a.live(names::BLOBS_GROUND);
            /// The on-board tracker's.
            BlobsOnboard => blobs_onboard: BlobList = names::BLOBS_ONBOARD, Qos::STREAM,
                when a.live(names::BLOBS_ONBOARD);
            /// Poses the live estimator makes.
            Pose => pose: PoseEstimate = names::POSE, Qos::STREAM, when a.live(names::POSE);
            /// Commands the live controller makes.
            Command => command: ControlCommand = names::COMMAND, Qos::MULTI;
            /// The replay's recorder's progress.
            Recorder => recorder: RecorderProgress = names::RECORDER_PROGRESS, Qos::LATEST,
                when a.await_recorder;
        }
        outputs {
            /// Ground frames from the file.
            frames_ground: Frame = names::FRAMES_GROUND, Qos::FRAMES,
                when a.publishes(names::FRAMES_GROUND);
            /// On-board frames from the file.
            frames_onboard: Frame = names::FRAMES_ONBOARD, Qos::FRAMES,
                when a.publishes(names::FRAMES_ONBOARD);
            /// Ground blob lists from the file.
            blobs_ground_out: BlobList = names::BLOBS_GROUND, Qos::STREAM,
                when a.publishes(names::BLOBS_GROUND);
            /// On-board blob lists from the file.
            blobs_onboard_out: BlobList = names::BLOBS_ONBOARD, Qos::STREAM,
                when a.publishes(names::BLOBS_ONBOARD);
            /// Poses from the file.
            pose_out: PoseEstimate = names::POSE, Qos::STREAM, when a.publishes(names::POSE);
        }
    }
}

/// One message to publish again.
enum Out {
    Frame(FrameHeader, Vec<u8>),
    Blobs(BlobList),
    Pose(PoseEstimate),
}

/// The streams a lock-step waits on, in this order: command, pose, ground and on-board
/// blob lists.
const STREAMS: [&str; 4] = [
    names::COMMAND,
    names::POSE,
    names::BLOBS_GROUND,
    names::BLOBS_ONBOARD,
];

/// The messages of one seq, at their recorded time, and which of the live services'
/// streams the recording shows for it (what a lock-step waits for).
struct Step {
    seq: u64,
    log_time: u64,
    out: Vec<Out>,
    expect: [bool; 4],
}

/// What the player did.
#[derive(Debug, Default, Serialize)]
pub struct PlayerSummary {
    /// Steps (seqs) published.
    pub steps: u64,
    /// Messages published.
    pub messages: u64,
    /// Lock-step waits the set answered, and those that timed out.
    pub answered: u64,
    /// Lock-step waits that timed out.
    pub timed_out: u64,
    /// The first seqs whose wait timed out (at most 20).
    pub timed_out_seqs: Vec<u64>,
    /// Seconds from the first step to the last.
    pub seconds: f64,
    /// `max` or the pace factor.
    pub rate: String,
}

/// The player's state.
pub struct PlayerService {
    steps: Vec<Step>,
    next: usize,
    rate: Rate,
    step_timeout_ns: u64,
    /// The recorded log time of the first step and the replay's start, ns.
    t0_rec: u64,
    t0_now: u64,
    /// Added to every clock stamp.
    shift: i64,
    /// Lock-step: the seq being awaited, since when, and what has come.
    waiting: Option<(u64, u64)>,
    seen: [bool; 4],
    progress: RecorderProgress,
    await_recorder: bool,
    s: PlayerSummary,
}

impl Service for PlayerService {
    const BINARY: &'static str = "dualcam-player";
    const ABOUT: &'static str = "Publishes a recording's topics again, for a replay";
    type Ports = PlayerPorts;
    type Summary = PlayerSummary;

    fn spec(_: &PlayerArgs) -> ActorSpec {
        ActorSpec::new("player", "player")
    }

    fn start(a: &PlayerArgs) -> anyhow::Result<Self> {
        let steps = load(a)?;
        if steps.is_empty() {
            bail!(
                "{}: nothing to replay for --replace {} (no {} recorded)",
                a.file.display(),
                a.replace.as_str(),
                a.replace.topics().join(", ")
            );
        }
        Ok(Self {
            steps,
            next: 0,
            rate: a.rate,
            step_timeout_ns: (a.step_timeout_ms * 1e6) as u64,
            t0_rec: 0,
            t0_now: 0,
            shift: 0,
            waiting: None,
            seen: [false; 4],
            progress: RecorderProgress::default(),
            await_recorder: a.await_recorder,
            s: PlayerSummary {
                rate: match a.rate {
                    Rate::Max => "max".into(),
                    Rate::Paced(r) => r.to_string(),
                },
                ..PlayerSummary::default()
            },
        })
    }

    fn tick(&self) -> Option<Duration> {
        Some(Duration::from_millis(1))
    }

    fn handle(
        &mut self,
        event: Event<PlayerInput>,
        p: &PlayerPorts,
        ctx: &mut LoopCtx,
    ) -> anyhow::Result<Flow> {
        let now = now_ns();
        match event {
            Event::Input(i) => self.answers(i, p),
            Event::Missed(_) => {}
            Event::Tick => {}
        }
        if let Some((_, since)) = self.waiting
            && now.saturating_sub(since) > self.step_timeout_ns
        {
            let (seq, _) = self.waiting.take().unwrap_or_default();
            self.s.timed_out += 1;
            if self.s.timed_out_seqs.len() < 20 {
                self.s.timed_out_seqs.push(seq);
            }
            tracing::warn!(seq, "the set did not answer this step in time");
        }
        if self.waiting.is_some() {
            return Ok(Flow::Continue);
        }
        if self.next >= self.steps.len() {
            return Ok(Flow::Stop);
        }
        if self.next == 0 {
            self.t0_rec = self.steps[0].log_time;
            self.t0_now = now;
            self.shift = now as i64 - first_capture(&self.steps[0]) as i64;
        }
        let due = match self.rate {
            Rate::Max => true,
            Rate::Paced(r) => {
                let rec = self.steps[self.next].log_time.saturating_sub(self.t0_rec);
                now >= self.t0_now + (rec as f64 / r) as u64
            }
        };
        if due {
            self.publish(p, ctx)?;
        }
        Ok(Flow::Continue)
    }

    fn exit_label(&self, exit: Exit) -> &'static str {
        match exit {
            Exit::Stopped => "completed",
            Exit::Terminated => "terminated",
        }
    }

    fn finish(mut self, _: Exit, _: &PlayerPorts, _: &LoopCtx) -> anyhow::Result<PlayerSummary> {
        self.s.seconds = now_ns().saturating_sub(self.t0_now) as f64 * 1e-9;
        Ok(self.s)
    }
}

impl PlayerService {
    /// Takes the set's answers; the wait ends once every expected one has come (and the
    /// recorder has taken them, when awaited).
    fn answers(&mut self, i: PlayerInput, p: &PlayerPorts) {
        let seq = self.waiting.map(|(s, _)| s);
        let mut mark = |k: usize, got: u64| {
            if Some(got) == seq {
                self.seen[k] = true;
            }
        };
        match i {
            PlayerInput::Command => p.command.drain(|c| mark(0, c.trace.seq)),
            PlayerInput::Pose => p
                .pose
                .as_ref()
                .map_or(0, |x| x.drain(|m| mark(1, m.trace.seq))),
            PlayerInput::BlobsGround => p
                .blobs_ground
                .as_ref()
                .map_or(0, |x| x.drain(|m| mark(2, m.trace.seq))),
            PlayerInput::BlobsOnboard => p
                .blobs_onboard
                .as_ref()
                .map_or(0, |x| x.drain(|m| mark(3, m.trace.seq))),
            PlayerInput::Recorder => {
                if let Some(x) = &p.recorder
                    && let Some(latest) = x.latest()
                {
                    self.progress = latest;
                }
                0
            }
        };
        let Some(seq) = seq else { return };
        let expect = self.steps[self.next - 1].expect;
        let recorded = [
            self.progress.last_command_seq,
            self.progress.last_pose_seq,
            self.progress.last_blobs_seq[0],
            self.progress.last_blobs_seq[1],
        ];
        let done = (0..4)
            .all(|k| !expect[k] || (self.seen[k] && (!self.await_recorder || recorded[k] >= seq)));
        if done {
            self.waiting = None;
            self.s.answered += 1;
        }
    }

    fn publish(&mut self, p: &PlayerPorts, ctx: &mut LoopCtx) -> anyhow::Result<()> {
        let shift = self.shift;
        let now = now_ns();
        let step = &self.steps[self.next];
        for o in &step.out {
            match o {
                Out::Frame(h, px) => {
                    let port = match CameraId::from_u8(h.camera) {
                        Some(CameraId::Ground) => &p.frames_ground,
                        _ => &p.frames_onboard,
                    };
                    let Some(port) = port else { continue };
                    let mut trace = shifted(h.trace, shift);
                    trace.publish_ns = now_ns();
                    // SAFETY: every field of the frame is written; the pixel array up to
                    // `len` (what a reader may read), the rest keeps a previous frame's bytes.
                    unsafe {
                        port.send_in_place(|m| {
                            dualcam_ipc::FrameHeader {
                                camera: h.camera,
                                pixel_format: h.pixel_format,
                                width: h.width,
                                height: h.height,
                                stride: h.stride,
                                len: px.len() as u32,
                                trace,
                                sim_time_ns: h.sim_time_ns,
                                head: h.head,
                            }
                            .write(m);
                            let data = dualcam_ipc::Frame::pixels_of(m).cast::<u8>();
                            std::ptr::copy_nonoverlapping(px.as_ptr(), data, px.len());
                        })?;
                    }
                }
                Out::Blobs(b) => {
                    let port = match CameraId::from_u8(b.camera) {
                        Some(CameraId::Ground) => &p.blobs_ground_out,
                        _ => &p.blobs_onboard_out,
                    };
                    if let Some(port) = port {
                        let mut b = *b;
                        b.trace = shifted(b.trace, shift);
                        b.trace.tracked_ns = now;
                        port.send_copy(b)?;
                    }
                }
                Out::Pose(pose) => {
                    if let Some(port) = &p.pose_out {
                        let mut pose = *pose;
                        pose.trace = shifted(pose.trace, shift);
                        pose.trace.estimated_ns = now;
                        port.send_copy(pose)?;
                    }
                }
            }
            self.s.messages += 1;
            ctx.produced += 1;
        }
        self.s.steps += 1;
        if self.rate == Rate::Max && step.expect.iter().any(|&e| e) {
            self.waiting = Some((step.seq, now_ns()));
            self.seen = [false; 4];
        }
        self.next += 1;
        Ok(())
    }
}

/// The clock stamps of `t` moved by `shift` (0 stays 0: not reached). The stamps after
/// the replayed stage are cleared: the live services set them again.
fn shifted(t: Trace, shift: i64) -> Trace {
    let m = |x: u64| {
        if x == 0 {
            0
        } else {
            (x as i64).saturating_add(shift).max(1) as u64
        }
    };
    Trace {
        seq: t.seq,
        capture_ns: m(t.capture_ns),
        publish_ns: m(t.publish_ns),
        tracked_ns: m(t.tracked_ns),
        estimated_ns: m(t.estimated_ns),
        controlled_ns: 0,
        transmitted_ns: 0,
    }
}

fn first_capture(s: &Step) -> u64 {
    s.out
        .iter()
        .map(|o| match o {
            Out::Frame(h, _) => h.trace.capture_ns,
            Out::Blobs(b) => b.trace.capture_ns,
            Out::Pose(p) => p.trace.capture_ns,
        })
        .min()
        .unwrap_or(0)
}

/// The step of `seq`, created at `log_time` when it is the seq's first message.
fn step_at(steps: &mut BTreeMap<u64, Step>, seq: u64, log_time: u64) -> &mut Step {
    steps.entry(seq).or_insert_with(|| Step {
        seq,
        log_time,
        out: Vec::new(),
        expect: [false; 4],
    })
}

/// The steps of a recording for `a.replace`, by seq, with what to await after each.
fn load(a: &PlayerArgs) -> anyhow::Result<Vec<Step>> {
    let rec = Recording::open(&a.file)?;
    let wanted: Vec<&str> = a.replace.topics().to_vec();
    let mut steps: BTreeMap<u64, Step> = BTreeMap::new();
    let mut images: BTreeMap<(String, u32), Vec<u8>> = BTreeMap::new();
    let mut headers: Vec<(u64, FrameHeader)> = Vec::new();
    let mut answers: BTreeMap<u64, [bool; 4]> = BTreeMap::new();
    let mut bad: Option<String> = None;
    let frames = a.replace == Replace::Cameras;
    let scan = rec.visit(|m| {
        if bad.is_some() {
            return;
        }
        let topic = m.topic();
        // what the live services made of each seq in the recording
        if let Some(t) = topic
            && a.live(t)
            && let Some(k) = STREAMS.iter().position(|s| *s == t)
        {
            answers.entry(u64::from(m.sequence)).or_default()[k] = true;
        }
        if frames && m.schema == "foxglove.RawImage" {
            if let Some(t) = wanted
                .iter()
                .find(|t| topics::image_channel(t) == m.channel)
            {
                match m.raw_image() {
                    Ok(img) => {
                        images.insert((t.to_string(), m.sequence), img.data.to_vec());
                    }
                    Err(e) => bad = Some(format!("image {} of {}: {e}", m.sequence, m.channel)),
                }
            }
            return;
        }
        let Some(topic) = topic.filter(|t| wanted.contains(t)) else {
            return;
        };
        let out = match topics::info(topic).map(|i| i.kind) {
            Some(topics::Kind::Frames) => match m.decode::<FrameHeader>() {
                Ok(h) => {
                    headers.push((m.log_time, h));
                    return;
                }
                Err(e) => Err(e),
            },
            Some(topics::Kind::Blobs) => m.decode::<BlobList>().map(Out::Blobs),
            Some(topics::Kind::Pose) => m.decode::<PoseEstimate>().map(Out::Pose),
            _ => return,
        };
        match out {
            Ok(o) => {
                let seq = match &o {
                    Out::Blobs(b) => b.trace.seq,
                    Out::Pose(p) => p.trace.seq,
                    Out::Frame(h, _) => h.trace.seq,
                };
                step_at(&mut steps, seq, m.log_time).out.push(o);
            }
            Err(e) => bad = Some(format!("message on {}: {e}", m.channel)),
        }
    });
    if let Some(e) = bad {
        bail!("{}: {e}", a.file.display());
    }
    if let Some(d) = scan.damage {
        tracing::warn!(
            "{} is damaged ({d}); replaying what is readable",
            a.file.display()
        );
    }
    for (log, h) in headers {
        let topic =
            names::frames(CameraId::from_u8(h.camera).context("a frame header of no camera")?);
        let px = images.remove(&(topic.to_string(), h.trace.seq as u32));
        let Some(px) = px.filter(|_| h.image) else {
            bail!(
                "{}: frame {} of {topic} has no image (recorded with --frames {}); replaying the cameras needs every image: record with --frames all",
                a.file.display(),
                h.trace.seq,
                rec.extras()
                    .meta("dualcam.run")
                    .and_then(|m| m.get("frames").cloned())
                    .unwrap_or_else(|| "?".into())
            );
        };
        if px.len() > FRAME_MAX_BYTES || px.len() != h.len as usize {
            bail!(
                "{}: frame {} of {topic}: an image of {} bytes for a header of {} (at most {FRAME_MAX_BYTES})",
                a.file.display(),
                h.trace.seq,
                px.len(),
                h.len
            );
        }
        step_at(&mut steps, h.trace.seq, log)
            .out
            .push(Out::Frame(h, px));
    }
    let mut out: Vec<Step> = steps.into_values().collect();
    for s in &mut out {
        s.expect = answers.get(&s.seq).copied().unwrap_or_default();
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shifting_keeps_every_difference_and_clears_the_later_stages() {
        let t = Trace {
            seq: 5,
            capture_ns: 1_000,
            publish_ns: 1_500,
            tracked_ns: 0,
            estimated_ns: 0,
            controlled_ns: 9,
            transmitted_ns: 9,
        };
        let s = shifted(t, 10_000_000);
        assert_eq!(s.seq, 5);
        assert_eq!(s.publish_ns - s.capture_ns, 500);
        assert_eq!(s.tracked_ns, 0, "unset stays unset");
        assert_eq!((s.controlled_ns, s.transmitted_ns), (0, 0));
        let back = shifted(s, -10_000_000);
        assert_eq!(back.capture_ns, 1_000);
    }

    /// A recording of `n` frame pairs, with images only where `image(seq)`.
    fn recording(dir: &std::path::Path, n: u64, image: impl Fn(u64) -> bool) -> PathBuf {
        use crate::topics::Msg;
        use crate::writer::{Clock, FileOptions, McapFile};
        let path = dir.join("r.mcap");
        let mut f = McapFile::create(
            &path,
            &FileOptions {
                compress: crate::policy::Compress::Lz4,
                run: Default::default(),
            },
            Clock::now(),
        )
        .unwrap();
        for seq in 1..=n {
            for camera in [CameraId::Ground, CameraId::Onboard] {
                let px = vec![seq as u8; 64];
                let h = FrameHeader {
                    camera: camera as u8,
                    pixel_format: dualcam_ipc::PIXEL_FORMAT_YUYV,
                    width: 8,
                    height: 4,
                    stride: 16,
                    len: 64,
                    trace: Trace::new(seq, 1_000 + seq * 33_000_000),
                    sim_time_ns: seq * 33_000_000,
                    head: Default::default(),
                    image: image(seq),
                };
                let msg = Msg::Frame(h, image(seq).then_some(px));
                f.write(names::frames(camera), seq * 1000, msg).unwrap();
            }
        }
        f.finish(Default::default()).unwrap();
        path
    }

    fn args(file: PathBuf, replace: Replace) -> PlayerArgs {
        PlayerArgs {
            file,
            replace,
            rate: Rate::Max,
            step_timeout_ms: 100.0,
            await_recorder: false,
        }
    }

    #[test]
    fn a_recording_loads_as_steps_of_both_cameras_bit_for_bit() {
        let dir = tempfile::tempdir().unwrap();
        let p = recording(dir.path(), 5, |_| true);
        let steps = load(&args(p, Replace::Cameras)).unwrap();
        assert_eq!(steps.len(), 5);
        for (i, s) in steps.iter().enumerate() {
            assert_eq!(s.seq, i as u64 + 1);
            assert_eq!(s.out.len(), 2, "both cameras");
            for o in &s.out {
                let Out::Frame(h, px) = o else {
                    panic!("a frame")
                };
                assert_eq!((h.trace.seq, px.len(), px[0]), (s.seq, 64, s.seq as u8));
            }
            // nothing downstream in this recording: nothing to wait for
            assert_eq!(s.expect, [false; 4]);
        }
    }

    #[test]
    fn replaying_cameras_needs_every_image_and_other_streams_must_be_there() {
        let dir = tempfile::tempdir().unwrap();
        let p = recording(dir.path(), 6, |seq| seq % 3 == 0);
        let e = load(&args(p.clone(), Replace::Cameras))
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("has no image") && e.contains("--frames all"),
            "{e}"
        );
        // no blob lists in it: a trackers replay has nothing to publish
        match PlayerService::start(&args(p, Replace::Trackers)) {
            Err(e) => assert!(e.to_string().contains("nothing to replay"), "{e}"),
            Ok(_) => panic!("a replay of nothing"),
        }
    }

    #[test]
    fn rates_parse() {
        assert_eq!("max".parse(), Ok(Rate::Max));
        assert_eq!("1".parse(), Ok(Rate::Paced(1.0)));
        assert_eq!("0.5".parse(), Ok(Rate::Paced(0.5)));
        for bad in ["0", "-1", "fast", "1000", "NaN"] {
            assert!(bad.parse::<Rate>().is_err(), "{bad}");
        }
    }

    #[test]
    fn each_replacement_removes_its_upstream() {
        assert!(
            Replace::Trackers
                .replaced_binaries()
                .contains(&"dualcam-camera")
        );
        assert!(
            !Replace::Cameras
                .replaced_binaries()
                .contains(&"dualcam-tracker")
        );
        for r in [Replace::Cameras, Replace::Trackers, Replace::Estimator] {
            for t in r.topics() {
                assert!(
                    !r.compared().contains(t),
                    "{t} is both replayed and compared"
                );
            }
        }
    }
}
