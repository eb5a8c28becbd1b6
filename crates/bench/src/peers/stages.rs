//! The five stages on iceoryx2: as dualcam services (the one service shape, its ports, its
//! loop) and on raw iceoryx2 (a publisher and a notifier per output, a subscriber and a
//! listener per input, the listener blocking). The stamps, the work and the report are the
//! `dualcam-peers` crate's, the same the dora nodes run.

use std::mem::MaybeUninit;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, anyhow, bail};
use dualcam_peers::{
    END, FRAME_BYTES, HEAD_WORDS, Head, Pace, SMALL_PAD, STAGES, Schedule, Stage, Work, mark_ready,
    now_ns, ready_path, sleep_until, write_report,
};
use dualcam_runtime::service::{CommonArgs, Event, Service};
use dualcam_runtime::{Actor, ActorSpec, Exit, Flow, IpcArgs, LoopCtx, Qos};
use iceoryx2::prelude::*;

use crate::ipc::{event, full, node, raw_pubsub};

/// Each stage's output topic, by stage (the last stage's `done` answers the camera when
/// unthrottled).
pub const TOPICS: [&str; STAGES] = [
    "peers/frame",
    "peers/blobs",
    "peers/pose",
    "peers/command",
    "peers/done",
];

/// A frame: the stamps, then 640×480 YUYV.
#[derive(Debug, ZeroCopySend)]
#[type_name("dualcam::bench::PeerFrame@1")]
#[repr(C)]
pub struct PeerFrame {
    head: [u64; HEAD_WORDS],
    pixels: [u8; FRAME_BYTES],
}

/// A blob list, pose, command or done: the stamps in 256 bytes.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("dualcam::bench::PeerMsg@1")]
#[repr(C)]
pub struct PeerMsg {
    head: [u64; HEAD_WORDS],
    pad: [u8; SMALL_PAD],
}

/// Which runtime carries the messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Runtime {
    /// dualcam's service shape on iceoryx2.
    Dualcam,
    /// iceoryx2 with a listener per input.
    Raw,
}

/// Arguments of one stage (`dualcam bench peer-stage`, started by `dualcam bench peers`).
#[derive(Debug, Clone, clap::Args)]
pub struct PeerStageArgs {
    /// The runtime.
    #[arg(long, value_enum)]
    pub runtime: Runtime,
    /// Which stage (0 camera … 4 actuate).
    #[arg(long, value_parser = clap::value_parser!(u8).range(0..STAGES as i64))]
    pub stage: u8,
    /// `fixed` or `none`.
    #[arg(long, value_parser = Work::parse)]
    pub work: Work,
    /// The camera's rate in Hz, or `unthrottled`.
    #[arg(long, value_parser = Pace::parse)]
    pub pace: Pace,
    /// Seconds the camera sends for.
    #[arg(long)]
    pub duration: f64,
    /// Seconds the camera waits before its first frame.
    #[arg(long)]
    pub settle: f64,
    /// The run directory (ready marks, reports).
    #[arg(long)]
    pub dir: PathBuf,
}

impl PeerStageArgs {
    fn index(&self) -> usize {
        usize::from(self.stage)
    }
    fn unthrottled(&self) -> bool {
        self.pace == Pace::Unthrottled
    }
    /// Whether this stage publishes (the last one only to answer an unthrottled camera).
    fn publishes(&self) -> bool {
        self.index() + 1 < STAGES || self.unthrottled()
    }
    fn input_topic(&self) -> &'static str {
        TOPICS[self.index().saturating_sub(1)]
    }
    fn mark_ready(&self) -> anyhow::Result<()> {
        mark_ready(&self.dir, self.index())
            .with_context(|| format!("writing {}", ready_path(&self.dir, self.index()).display()))
    }
}

/// Runs one stage in this process until the end marker has passed it.
pub fn run(common: CommonArgs, a: PeerStageArgs) -> anyhow::Result<()> {
    let report = match (a.runtime, a.stage) {
        (Runtime::Dualcam, 0) => dualcam_runtime::service::run::<CameraSvc>(&common, a.clone())?,
        (Runtime::Dualcam, 1) => {
            dualcam_runtime::service::run::<RelaySvc<FramePorts>>(&common, a.clone())?
        }
        (Runtime::Dualcam, _) => {
            dualcam_runtime::service::run::<RelaySvc<MsgPorts>>(&common, a.clone())?
        }
        (Runtime::Raw, _) => {
            if let Some(core) = common.rt.core {
                dualcam_peers::pin(core)?;
            }
            let r = raw(&common.ipc, &a)?;
            return write_report(&a.dir, &r).context("writing the stage's report");
        }
    }
    .summary;
    write_report(&a.dir, &report).context("writing the stage's report")
}

/// Writes a frame for `head` into a loaned slot: the pixels (fixed work), then the stamps,
/// the departure stamped last.
fn fill_frame(slot: &mut MaybeUninit<PeerFrame>, st: &mut Stage, mut head: Head) {
    let p = slot.as_mut_ptr();
    // SAFETY: only raw pointers into the loaned chunk are written; the pixel slice covers
    // the chunk's pixel array, whose bytes the OS zeroed on first mapping or a previous
    // frame wrote (see `EventPublisher::send_in_place`).
    unsafe {
        if st.work == Work::Fixed && head.seq != END {
            let px = std::ptr::addr_of_mut!((*p).pixels).cast::<u8>();
            st.camera_pixels(std::slice::from_raw_parts_mut(px, FRAME_BYTES), head.seq);
        }
        st.sent(&mut head);
        std::ptr::addr_of_mut!((*p).head).write(head.to_words());
    }
}

/// A small message for `head`, stamped as it leaves.
fn message(st: &mut Stage, mut head: Head) -> PeerMsg {
    st.sent(&mut head);
    PeerMsg {
        head: head.to_words(),
        pad: [0; SMALL_PAD],
    }
}

/// What a stage reads of its input.
trait PeerIn: std::fmt::Debug + ZeroCopySend + 'static {
    fn head(&self) -> Head;
    fn pixels(&self) -> Option<&[u8]>;
}

impl PeerIn for PeerFrame {
    fn head(&self) -> Head {
        Head::from_words(&self.head)
    }
    fn pixels(&self) -> Option<&[u8]> {
        Some(&self.pixels)
    }
}

impl PeerIn for PeerMsg {
    fn head(&self) -> Head {
        Head::from_words(&self.head)
    }
    fn pixels(&self) -> Option<&[u8]> {
        None
    }
}

fn spec(a: &PeerStageArgs) -> ActorSpec {
    let mut s = ActorSpec::new(
        "bench-peers",
        &format!("peers@{}", dualcam_peers::STAGE_NAMES[a.index()]),
    );
    // the camera's trigger, like the plant's, wakes on time to the microsecond
    s.precise_tick = a.index() == 0 && !a.unthrottled();
    s
}

dualcam_runtime::ports! {
    /// The camera's ports.
    pub struct CameraPorts(a: PeerStageArgs) {
        inputs CameraInput {
            /// The last stage's answer (unthrottled only).
            Done => done: PeerMsg = TOPICS[STAGES - 1], Qos::STREAM, when a.unthrottled();
        }
        outputs {
            /// Frames.
            frame: PeerFrame = TOPICS[0], Qos::FRAMES;
        }
    }
}

dualcam_runtime::ports! {
    /// The tracker's ports.
    pub struct FramePorts(a: PeerStageArgs) {
        inputs FrameInput {
            /// Frames.
            Input => input: PeerFrame = a.input_topic(), Qos::FRAMES;
        }
        outputs {
            /// Blob lists.
            out: PeerMsg = TOPICS[a.index()], Qos::STREAM, when a.publishes();
        }
    }
}

dualcam_runtime::ports! {
    /// The pose, control and actuate stages' ports.
    pub struct MsgPorts(a: PeerStageArgs) {
        inputs MsgInput {
            /// The previous stage's message.
            Input => input: PeerMsg = a.input_topic(), Qos::STREAM;
        }
        outputs {
            /// This stage's message.
            out: PeerMsg = TOPICS[a.index()], Qos::STREAM, when a.publishes();
        }
    }
}

/// The camera as a dualcam service: its trigger is the loop's tick (rate pace), or the last
/// stage's answer with a one-second watchdog (unthrottled).
struct CameraSvc {
    a: PeerStageArgs,
    st: Stage,
    /// When the camera stops (set at its first frame).
    end_ns: Option<u64>,
    /// Unthrottled: the frame in flight and when it left.
    outstanding: Option<(u64, u64)>,
    next_seq: u64,
    /// The end marker has gone out.
    ended: bool,
}

impl CameraSvc {
    fn send(&mut self, ports: &CameraPorts, trigger_ns: u64) -> anyhow::Result<()> {
        let end = *self
            .end_ns
            .get_or_insert(trigger_ns + (self.a.duration * 1e9) as u64);
        let seq = if trigger_ns >= end {
            END
        } else {
            self.next_seq += 1;
            self.next_seq - 1
        };
        let head = Head::new(seq, trigger_ns);
        let st = &mut self.st;
        // SAFETY: fill_frame writes the head and (with work) every pixel.
        unsafe {
            ports
                .frame
                .send_in_place(|slot| fill_frame(slot, st, head))?
        };
        self.ended = seq == END;
        self.outstanding = (!self.ended).then_some((seq, now_ns()));
        Ok(())
    }
}

impl Service for CameraSvc {
    const BINARY: &'static str = "dualcam bench peer-stage";
    const ABOUT: &'static str = "the synthetic pipeline's camera";
    type Ports = CameraPorts;
    type Summary = dualcam_peers::StageReport;

    fn spec(a: &PeerStageArgs) -> ActorSpec {
        spec(a)
    }
    fn start(a: &PeerStageArgs) -> anyhow::Result<Self> {
        Ok(Self {
            a: a.clone(),
            st: Stage::new(0, a.work),
            end_ns: None,
            outstanding: None,
            next_seq: 0,
            ended: false,
        })
    }
    fn opened(&mut self, ports: &CameraPorts, _: &Actor) -> anyhow::Result<()> {
        self.a.mark_ready()?;
        sleep_until(now_ns() + (self.a.settle * 1e9) as u64);
        if self.a.unthrottled() {
            self.send(ports, now_ns())?;
        }
        Ok(())
    }
    fn tick(&self) -> Option<Duration> {
        Some(match self.a.pace {
            Pace::Rate(hz) => Duration::from_secs_f64(1.0 / hz),
            Pace::Unthrottled => Duration::from_millis(100),
        })
    }
    fn handle(
        &mut self,
        event: Event<CameraInput>,
        ports: &CameraPorts,
        ctx: &mut LoopCtx,
    ) -> anyhow::Result<Flow> {
        let now = now_ns();
        match (event, self.a.pace) {
            (Event::Tick, Pace::Rate(_)) => self.send(ports, ctx.tick_due_ns)?,
            // unthrottled, a frame that did not come back within a second is lost: send the next
            (Event::Tick, Pace::Unthrottled)
                if self
                    .outstanding
                    .is_some_and(|(_, at)| now.saturating_sub(at) > 1_000_000_000) =>
            {
                self.st.lost += 1;
                self.send(ports, now)?;
            }
            (Event::Input(CameraInput::Done), _) => {
                let mut back = false;
                if let Some(done) = &ports.done {
                    let want = self.outstanding.map(|(s, _)| s);
                    done.drain(|m| back |= Some(m.head().seq) == want);
                }
                if back {
                    self.send(ports, now)?;
                }
            }
            _ => {}
        }
        Ok(if self.ended {
            Flow::Stop
        } else {
            Flow::Continue
        })
    }
    fn finish(self, _: Exit, _: &CameraPorts, _: &LoopCtx) -> anyhow::Result<Self::Summary> {
        Ok(self.st.report())
    }
}

/// The ports a relaying stage needs of its declaration.
trait RelayPorts: dualcam_runtime::service::Ports<Args = PeerStageArgs> {
    type In: PeerIn;
    fn input(&self) -> &dualcam_runtime::EventSubscriber<Self::In>;
    fn out(&self) -> Option<&dualcam_runtime::EventPublisher<PeerMsg>>;
}

impl RelayPorts for FramePorts {
    type In = PeerFrame;
    fn input(&self) -> &dualcam_runtime::EventSubscriber<PeerFrame> {
        &self.input
    }
    fn out(&self) -> Option<&dualcam_runtime::EventPublisher<PeerMsg>> {
        self.out.as_ref()
    }
}

impl RelayPorts for MsgPorts {
    type In = PeerMsg;
    fn input(&self) -> &dualcam_runtime::EventSubscriber<PeerMsg> {
        &self.input
    }
    fn out(&self) -> Option<&dualcam_runtime::EventPublisher<PeerMsg>> {
        self.out.as_ref()
    }
}

/// A stage between the camera and the end (and the end itself) as a dualcam service.
struct RelaySvc<P> {
    a: PeerStageArgs,
    st: Stage,
    _ports: std::marker::PhantomData<P>,
}

impl<P: RelayPorts> Service for RelaySvc<P> {
    const BINARY: &'static str = "dualcam bench peer-stage";
    const ABOUT: &'static str = "a stage of the synthetic pipeline";
    type Ports = P;
    type Summary = dualcam_peers::StageReport;

    fn spec(a: &PeerStageArgs) -> ActorSpec {
        spec(a)
    }
    fn start(a: &PeerStageArgs) -> anyhow::Result<Self> {
        Ok(Self {
            a: a.clone(),
            st: Stage::new(a.index(), a.work),
            _ports: std::marker::PhantomData,
        })
    }
    fn opened(&mut self, _: &P, _: &Actor) -> anyhow::Result<()> {
        self.a.mark_ready()
    }
    fn handle(
        &mut self,
        event: Event<P::Input>,
        ports: &P,
        _: &mut LoopCtx,
    ) -> anyhow::Result<Flow> {
        if !matches!(event, Event::Input(_)) {
            return Ok(Flow::Continue);
        }
        let mut ended = false;
        let mut failed = None;
        let (st, last, unthrottled) = (&mut self.st, STAGES - 1, self.a.unthrottled());
        ports.input().drain(|m| {
            let head = m.head();
            ended |= head.seq == END;
            let next = st.on_input(head, m.pixels());
            let reply = if st.stage == last {
                (unthrottled && head.seq != END).then_some(head)
            } else {
                next
            };
            if let (Some(h), Some(out)) = (reply, ports.out())
                && let Err(e) = out.send_copy(message(st, h))
            {
                failed = Some(e);
            }
        });
        if let Some(e) = failed {
            bail!("sending on {}: {e}", TOPICS[self.a.index()]);
        }
        Ok(if ended { Flow::Stop } else { Flow::Continue })
    }
    fn finish(self, _: Exit, _: &P, _: &LoopCtx) -> anyhow::Result<Self::Summary> {
        Ok(self.st.report())
    }
}

/// How long a raw stage waits for its input before it gives up on a run.
fn give_up_after(a: &PeerStageArgs) -> u64 {
    now_ns() + ((a.settle + a.duration + 60.0) * 1e9) as u64
}

fn raw(ipc: &IpcArgs, a: &PeerStageArgs) -> anyhow::Result<dualcam_peers::StageReport> {
    let node = node(ipc)?;
    let mut st = Stage::new(a.index(), a.work);
    match a.index() {
        0 => raw_camera(&node, ipc, a, &mut st)?,
        1 => raw_relay::<PeerFrame>(&node, ipc, a, &mut st, Qos::FRAMES)?,
        _ => raw_relay::<PeerMsg>(&node, ipc, a, &mut st, Qos::STREAM)?,
    }
    Ok(st.report())
}

type RawPublisher<T> = iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>;
type RawNotifier = iceoryx2::port::notifier::Notifier<ipc::Service>;
type RawSubscriber<T> = iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>;
type RawListener = iceoryx2::port::listener::Listener<ipc::Service>;

fn raw_out<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    q: Qos,
) -> anyhow::Result<(RawPublisher<T>, RawNotifier)> {
    let publisher = raw_pubsub::<T>(node, name, q)?
        .publisher_builder()
        .create()
        .map_err(|e| anyhow!("publisher of {name}: {e:?}"))?;
    let notifier = event(node, name)?
        .notifier_builder()
        .create()
        .map_err(|e| anyhow!("notifier of {name}: {e:?}"))?;
    Ok((publisher, notifier))
}

fn raw_in<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    q: Qos,
) -> anyhow::Result<(RawSubscriber<T>, RawListener)> {
    let subscriber = raw_pubsub::<T>(node, name, q)?
        .subscriber_builder()
        .buffer_size(q.buffer)
        .create()
        .map_err(|e| anyhow!("subscriber of {name}: {e:?}"))?;
    let listener = event(node, name)?
        .listener_builder()
        .create()
        .map_err(|e| anyhow!("listener of {name}: {e:?}"))?;
    Ok((subscriber, listener))
}

fn raw_camera(
    node: &Node<ipc::Service>,
    ipc: &IpcArgs,
    a: &PeerStageArgs,
    st: &mut Stage,
) -> anyhow::Result<()> {
    let (frames, notifier) = raw_out::<PeerFrame>(node, &full(ipc, TOPICS[0]), Qos::FRAMES)?;
    let done = if a.unthrottled() {
        Some(raw_in::<PeerMsg>(
            node,
            &full(ipc, TOPICS[STAGES - 1]),
            Qos::STREAM,
        )?)
    } else {
        None
    };
    a.mark_ready()?;
    dualcam_peers::precise_timers();
    sleep_until(now_ns() + (a.settle * 1e9) as u64);
    let mut schedule = Schedule::new(a.pace, now_ns(), a.duration);
    let send = |st: &mut Stage, seq: u64, trigger_ns: u64| -> anyhow::Result<()> {
        let head = Head::new(seq, trigger_ns);
        let mut sample = frames
            .loan_uninit()
            .map_err(|e| anyhow!("loaning a frame: {e:?}"))?;
        fill_frame(sample.payload_mut(), st, head);
        // SAFETY: fill_frame wrote the head and, with work, the pixels.
        let sample = unsafe { sample.assume_init() };
        sample
            .send()
            .map_err(|e| anyhow!("sending a frame: {e:?}"))?;
        notifier
            .notify()
            .map_err(|e| anyhow!("notifying a frame: {e:?}"))?;
        Ok(())
    };
    while let Some(due) = schedule.next_due(now_ns()) {
        if !a.unthrottled() {
            sleep_until(due);
        }
        let seq = schedule.take();
        send(st, seq, due)?;
        if let Some((sub, listener)) = &done {
            let give_up = now_ns() + 1_000_000_000;
            let mut back = false;
            while !back && now_ns() < give_up {
                listener
                    .timed_wait(|_| {}, Duration::from_millis(100))
                    .map_err(|e| anyhow!("waiting for done: {e:?}"))?;
                while let Ok(Some(s)) = sub.receive() {
                    back |= s.payload().head().seq == seq;
                }
            }
            if !back {
                st.lost += 1;
            }
        }
    }
    send(st, END, now_ns())
}

fn raw_relay<I: PeerIn>(
    node: &Node<ipc::Service>,
    ipc: &IpcArgs,
    a: &PeerStageArgs,
    st: &mut Stage,
    q: Qos,
) -> anyhow::Result<()> {
    let (sub, listener) = raw_in::<I>(node, &full(ipc, a.input_topic()), q)?;
    let out = if a.publishes() {
        Some(raw_out::<PeerMsg>(
            node,
            &full(ipc, TOPICS[a.index()]),
            Qos::STREAM,
        )?)
    } else {
        None
    };
    a.mark_ready()?;
    let give_up = give_up_after(a);
    let last = a.index() + 1 == STAGES;
    loop {
        listener
            .timed_wait(|_| {}, Duration::from_millis(100))
            .map_err(|e| anyhow!("waiting on {}: {e:?}", a.input_topic()))?;
        while let Some(sample) = sub
            .receive()
            .map_err(|e| anyhow!("receiving {}: {e:?}", a.input_topic()))?
        {
            let head = sample.payload().head();
            let next = st.on_input(head, sample.payload().pixels());
            let reply = if last {
                (a.unthrottled() && head.seq != END).then_some(head)
            } else {
                next
            };
            if let (Some(h), Some((publisher, notifier))) = (reply, &out) {
                publisher
                    .send_copy(message(st, h))
                    .map_err(|e| anyhow!("sending on {}: {e:?}", TOPICS[a.index()]))?;
                notifier
                    .notify()
                    .map_err(|e| anyhow!("notifying {}: {e:?}", TOPICS[a.index()]))?;
            }
            if head.seq == END {
                return Ok(());
            }
        }
        if now_ns() > give_up {
            bail!(
                "no end marker on {} within the run's time: an earlier stage is gone",
                a.input_topic()
            );
        }
    }
}
