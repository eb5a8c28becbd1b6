//! The actor harness every dualcam service runs on.
//!
//! A service is one process with one loop: build from its arguments, open its ports, then
//! *wait → process → publish* until termination is requested. This crate gives that loop its
//! shape:
//!
//! - [`IpcArgs`]: the iceoryx2 deployment, prefix and root from the command line or the
//!   environment, so that runs and tests are isolated from each other;
//! - [`RtArgs`] and [`realtime`]: pinning to a core and SCHED_FIFO priority, with a refusal
//!   logged once and carried in the heartbeat, never hidden;
//! - [`Actor`]: the node, the heartbeat, and [`Actor::run`], a WaitSet-driven loop over
//!   inputs (event + deadline), a periodic tick and the heartbeat, that ends cleanly on
//!   SIGINT/SIGTERM;
//! - [`EventPublisher`] / [`EventSubscriber`]: a publish-subscribe service paired with its event
//!   service, so that a subscriber is woken by the publisher instead of polling;
//! - [`now_ns`]: the CLOCK_MONOTONIC stamp every `Trace` uses.
//!
//! ```no_run
//! use dualcam_runtime::{Actor, ActorSpec, Flow, Wake, IpcArgs, RtArgs, Qos};
//! # fn main() -> anyhow::Result<()> {
//! let ipc = IpcArgs::default();
//! let mut actor = Actor::new(ActorSpec::new("sink", "sink@demo"), &ipc, &RtArgs::default())?;
//! let input = actor.subscriber::<u64>("demo/numbers", Qos::STREAM, None)?;
//! actor.run(&[&input], None, |ctx, wake| {
//!     if let Wake::Input(0) = wake {
//!         input.drain(|n| { ctx.produced += *n; });
//!     }
//!     Flow::Continue
//! })?;
//! # Ok(()) }
//! ```

use std::fmt::Debug;
use std::mem::MaybeUninit;
use std::time::Duration;

use dualcam_ipc::{Heartbeat, fixed_name, names};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;

pub mod args;
pub mod child;
pub mod cleanup;
pub mod clocksync;
pub mod fault;
pub mod huge;
pub mod latency;
pub mod link;
pub mod proc;
pub mod realtime;
pub mod service;
pub mod standby;
pub mod stats;
pub mod supervision;
pub mod warm;

pub use args::{CameraArg, IpcArgs, RtArgs, validate_name};
pub use realtime::RtApplied;
pub use service::{CommonArgs, Direction, Event, PortDecl, Ports, Service};

/// Errors of the harness. Each says what was being done and with which input.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    /// An argument is outside what is allowed.
    #[error("{0}")]
    InvalidArgument(String),
    /// iceoryx2 refused an operation.
    #[error("iceoryx2: {what}: {detail}")]
    Ipc {
        /// What was being done.
        what: String,
        /// iceoryx2's error.
        detail: String,
    },
}

fn ipc_err(what: impl Into<String>, e: impl Debug) -> RuntimeError {
    RuntimeError::Ipc {
        what: what.into(),
        detail: format!("{e:?}"),
    }
}

/// The CLOCK_MONOTONIC time in nanoseconds: the clock of every `Trace` stamp.
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own; CLOCK_MONOTONIC always exists.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// One line of a run's `events.log`: the object `v` (with its `event`) stamped with `t`
/// (CLOCK_MONOTONIC seconds, the clock of every `Trace` stamp) and `unix` (wall-clock
/// seconds), newline-terminated, to be appended in one write (the supervisor and the
/// recorder's ring both append to the log).
pub fn event_line(mut v: serde_json::Value) -> String {
    if let Some(o) = v.as_object_mut() {
        o.insert("t".into(), serde_json::json!(now_ns() as f64 * 1e-9));
        let unix = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        o.insert("unix".into(), serde_json::json!(unix));
    }
    let mut line = v.to_string();
    line.push('\n');
    line
}

/// Starts structured logging (tracing) to stderr; the filter comes from `RUST_LOG`
/// (default `info`). Safe to call more than once.
pub fn init_logging() {
    init_logging_with(tracing_subscriber::layer::Identity::new());
}

/// [`init_logging`] with one more layer beside the log, which sees what its own filter lets
/// through (give it one: unfiltered, it would enable every event of every crate).
pub fn init_logging_with<L>(extra: L)
where
    L: tracing_subscriber::Layer<tracing_subscriber::Registry> + Send + Sync + 'static,
{
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let log = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_target(false);
    let _ = tracing_subscriber::registry()
        .with(extra)
        .with(tracing_subscriber::Layer::with_filter(log, filter))
        .try_init();
    // iceoryx2 logs its own failures; keep it to warnings so ours stay readable.
    iceoryx2::prelude::set_log_level(LogLevel::Warn);
}

/// The end of a service's `main`: on success prints `summary` as one JSON line on stdout and
/// exits 0; on failure prints `<binary>: <error chain>` on stderr and exits 1.
pub fn finish<T: serde::Serialize>(
    binary: &str,
    result: anyhow::Result<T>,
) -> std::process::ExitCode {
    match result {
        Ok(summary) => {
            match serde_json::to_string(&summary) {
                Ok(line) => println!("{line}"),
                Err(e) => eprintln!("{binary}: the summary does not serialise: {e}"),
            }
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("{binary}: {}", error_text(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

/// An error and its causes on one line, `outer: cause: cause`, leaving out a cause whose text
/// the line already holds (the project's errors say their cause in their own message, and
/// also give it as their `source()`; printed as anyhow's `{:#}` it would be said twice).
pub fn error_text(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if line.is_empty() {
            line = text;
        } else if !line.contains(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
    }
    line
}

/// Queue and port sizes of a publish-subscribe service. Every opener of a service must ask
/// for the same values, so services use these named constants.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct Qos {
    /// Samples a subscriber can hold before the oldest is overwritten.
    pub buffer: usize,
    /// Samples a late subscriber receives on connection.
    pub history: usize,
    /// Publishers the service admits (room for a restarted process beside a dying one).
    pub max_publishers: usize,
    /// Subscribers the service admits.
    pub max_subscribers: usize,
    /// Whether the set may have several publishers on the topic at once (two controller
    /// generations, every service's heartbeat); otherwise the process graph allows one
    /// publisher (the room for a second in `max_publishers` is for a replacement).
    pub shared: bool,
}

impl Qos {
    /// Per-frame streams (frames, blobs, poses): a short queue, newest wins.
    pub const STREAM: Qos = Qos {
        buffer: 4,
        history: 0,
        max_publishers: 4,
        max_subscribers: 8,
        shared: false,
    };
    /// Frames: a camera catching up on its queued triggers (see [`Qos::TRIGGER`]) publishes
    /// them in a burst, which its tracker must be able to hold.
    pub const FRAMES: Qos = Qos {
        buffer: 16,
        history: 0,
        max_publishers: 2,
        max_subscribers: 6,
        shared: false,
    };
    /// The cameras' trigger: as deep as a triggered camera's driver queue needs to be for a
    /// camera stalled 40 ms at 400 Hz (half a second at 30 Hz) to still render every
    /// trigger when it runs again.
    pub const TRIGGER: Qos = Qos {
        buffer: 16,
        history: 0,
        max_publishers: 2,
        max_subscribers: 8,
        shared: false,
    };
    /// Streams with several publishers at once (commands of two controller generations).
    pub const MULTI: Qos = Qos {
        buffer: 8,
        history: 0,
        max_publishers: 6,
        max_subscribers: 8,
        shared: true,
    };
    /// Heartbeats: every service publishes.
    pub const HEARTBEAT: Qos = Qos {
        buffer: 64,
        history: 0,
        max_publishers: 32,
        max_subscribers: 8,
        shared: true,
    };
    /// The IMU's samples: a burst per plant tick (4 at 1 kHz and 240 Hz), a subscriber
    /// that wakes late holds 64 ms of them.
    pub const IMU: Qos = Qos {
        buffer: 64,
        history: 0,
        max_publishers: 2,
        max_subscribers: 8,
        shared: false,
    };
    /// State a late joiner needs (the latest controller state).
    pub const LATEST: Qos = Qos {
        buffer: 2,
        history: 1,
        max_publishers: 6,
        max_subscribers: 8,
        shared: false,
    };
}

/// A publish-subscribe publisher paired with a notifier on the event service of the same
/// name: every send wakes the subscribers' WaitSets.
///
/// `S` is the iceoryx2 service type: `ipc::Service` for a service's loop; a thread that is
/// not the one that opened it (a callback of another library's threads) uses
/// `ipc_threadsafe::Service`, whose ports are `Send + Sync` and meet the others in the same
/// shared memory.
pub struct EventPublisher<
    T: Debug + ZeroCopySend + 'static,
    S: iceoryx2::service::Service = ipc::Service,
> {
    publisher: Publisher<S, T, ()>,
    notifier: Notifier<S>,
    name: String,
    /// Sends even from a standby (the heartbeat).
    exempt: bool,
    /// The chaos command's fault shim ([`fault`]), `None` unless it is on.
    faults: Option<std::sync::Arc<fault::Shim>>,
}

impl<T: Debug + ZeroCopySend + 'static, S: iceoryx2::service::Service> EventPublisher<T, S> {
    /// This publisher sends even while the process is a standby ([`standby`]): the heartbeat.
    pub fn exempt_from_standby(mut self) -> Self {
        self.exempt = true;
        self.faults = None;
        self
    }

    /// This publisher's messages go through `shim` (`dualcam bench ipc` measures the shim
    /// on; a service gets the process's own from [`fault::shim`]).
    pub fn with_faults(mut self, shim: Option<std::sync::Arc<fault::Shim>>) -> Self {
        self.faults = shim;
        self
    }

    /// The fault shim's verdict on this send: pass when it is off. A delay is served here.
    fn verdict(&self) -> fault::Verdict {
        let Some(shim) = &self.faults else {
            return fault::Verdict::Pass;
        };
        let v = shim.verdict(&self.name);
        if let fault::Verdict::Delay(d) = v {
            std::thread::sleep(d);
        }
        v
    }

    /// Sends a byte copy of `payload` (the shim's duplicate). A duplicate that cannot be
    /// loaned is skipped: the fault is the shim's, the loop's own send must not fail on it.
    fn send_twin(&self, payload: &T) {
        let Ok(mut twin) = self.publisher.loan_uninit() else {
            return;
        };
        // SAFETY: a ZeroCopySend payload is self-contained (no pointers, no drop glue), so
        // its bytes copied are a valid value; the two samples are distinct chunks.
        let twin = unsafe {
            std::ptr::copy_nonoverlapping(payload as *const T, twin.payload_mut().as_mut_ptr(), 1);
            twin.assume_init()
        };
        let _ = twin.send();
    }

    /// The process is a standby and this publisher is silent: the send is suppressed.
    fn silenced(&self) -> bool {
        if !self.exempt && standby::muted() {
            standby::suppressed_one();
            return true;
        }
        false
    }

    /// Publishes a copy of `value` and notifies. Use for small messages.
    pub fn send_copy(&self, value: T) -> Result<(), RuntimeError> {
        if self.silenced() {
            return Ok(());
        }
        let verdict = self.verdict();
        if verdict == fault::Verdict::Drop {
            return Ok(());
        }
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| ipc_err(format!("loaning a sample on {}", self.name), e))?;
        let sample = sample.write_payload(value);
        if verdict == fault::Verdict::Dup {
            self.send_twin(sample.payload());
        }
        sample
            .send()
            .map_err(|e| ipc_err(format!("sending on {}", self.name), e))?;
        self.notify()
    }

    /// Publishes a copy of each of `values` in order and notifies once (a burst of small
    /// samples, the IMU's, wakes its subscribers once).
    pub fn send_all(&self, values: &[T]) -> Result<(), RuntimeError>
    where
        T: Copy,
    {
        if values.is_empty() || self.silenced() {
            return Ok(());
        }
        let verdict = self.verdict();
        if verdict == fault::Verdict::Drop {
            return Ok(());
        }
        for v in values {
            if verdict == fault::Verdict::Dup {
                self.send_twin(v);
            }
            let sample = self
                .publisher
                .loan_uninit()
                .map_err(|e| ipc_err(format!("loaning a sample on {}", self.name), e))?;
            sample
                .write_payload(*v)
                .send()
                .map_err(|e| ipc_err(format!("sending on {}", self.name), e))?;
        }
        self.notify()
    }

    /// Loans a sample, lets `fill` write it in place, publishes it and notifies. Use for
    /// large messages (frames) that must never be built on the stack.
    ///
    /// # Safety
    /// `fill` must initialise every field of the payload. (Shared-memory chunks are zeroed by
    /// the OS on first mapping and otherwise hold a previous sample's bytes, so a byte array
    /// that `fill` only partly writes is stale, not undefined, in practice; the types in
    /// `dualcam_ipc` make `fill` write the used part and record its length.)
    pub unsafe fn send_in_place(
        &self,
        fill: impl FnOnce(&mut MaybeUninit<T>),
    ) -> Result<(), RuntimeError> {
        if self.silenced() {
            return Ok(());
        }
        let verdict = self.verdict();
        let mut sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| ipc_err(format!("loaning a sample on {}", self.name), e))?;
        fill(sample.payload_mut());
        // SAFETY: the caller guarantees `fill` initialised the payload.
        let sample = unsafe { sample.assume_init() };
        match verdict {
            // produced and lost: the loan goes back unsent
            fault::Verdict::Drop => return Ok(()),
            fault::Verdict::Dup => self.send_twin(sample.payload()),
            _ => {}
        }
        sample
            .send()
            .map_err(|e| ipc_err(format!("sending on {}", self.name), e))?;
        self.notify()
    }

    /// Like [`Self::send_in_place`], but `fill` may decline (return false): the loan is then
    /// returned unsent, and the result is `Ok(false)`.
    ///
    /// # Safety
    /// When `fill` returns true it must have initialised every field of the payload.
    pub unsafe fn send_in_place_if(
        &self,
        fill: impl FnOnce(&mut MaybeUninit<T>) -> bool,
    ) -> Result<bool, RuntimeError> {
        if self.silenced() {
            return Ok(false);
        }
        let verdict = self.verdict();
        let mut sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| ipc_err(format!("loaning a sample on {}", self.name), e))?;
        if !fill(sample.payload_mut()) {
            return Ok(false);
        }
        // SAFETY: the caller guarantees `fill` initialised the payload when it said true.
        let sample = unsafe { sample.assume_init() };
        match verdict {
            // produced and lost: sent as far as the producer knows
            fault::Verdict::Drop => return Ok(true),
            fault::Verdict::Dup => self.send_twin(sample.payload()),
            _ => {}
        }
        sample
            .send()
            .map_err(|e| ipc_err(format!("sending on {}", self.name), e))?;
        self.notify().map(|()| true)
    }

    fn notify(&self) -> Result<(), RuntimeError> {
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(|e| ipc_err(format!("notifying on {}", self.name), e))
    }

    /// The full service name.
    pub fn name(&self) -> &str {
        &self.name
    }
}

/// Where a sample came from: its publisher's system-wide id and the pid of the process that
/// created the publisher's node (as iceoryx2 records it in the sample's header).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Origin {
    pub publisher: u128,
    pub pid: Option<u32>,
}

/// Something the WaitSet of [`Actor::run`] can wait on.
pub trait Input {
    /// The listener whose events wake the loop.
    fn listener(&self) -> &Listener<ipc::Service>;
    /// The longest gap between events before a deadline miss is counted.
    fn deadline(&self) -> Option<Duration>;
}

/// A publish-subscribe subscriber paired with a listener on the event service of the same
/// name, optionally with a deadline.
pub struct EventSubscriber<T: Debug + ZeroCopySend + 'static> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    listener: Listener<ipc::Service>,
    deadline: Option<Duration>,
    name: String,
}

impl<T: Debug + ZeroCopySend + 'static> EventSubscriber<T> {
    /// Calls `f` on every sample waiting, oldest first, and returns how many there were.
    /// Receive errors (a publisher gone mid-read) end the drain; they are not fatal.
    pub fn drain(&self, mut f: impl FnMut(&T)) -> usize {
        let mut n = 0;
        while let Ok(Some(sample)) = self.subscriber.receive() {
            f(sample.payload());
            n += 1;
        }
        n
    }

    /// Like [`Self::drain`], with each sample's [`Origin`]: which publisher sent it, from
    /// which process.
    pub fn drain_from(&self, mut f: impl FnMut(Origin, &T)) -> usize {
        use iceoryx2::service::header::publish_subscribe::Header;
        let mut n = 0;
        while let Ok(Some(sample)) = self.subscriber.receive() {
            let header: &Header = sample.header();
            let origin = Origin {
                publisher: sample.origin().value(),
                pid: header
                    .node_id()
                    .pid::<ipc::Service>()
                    .ok()
                    .and_then(|p| u32::try_from(p.value()).ok()),
            };
            f(origin, sample.payload());
            n += 1;
        }
        n
    }

    /// The newest waiting sample, dropping older ones; `None` if nothing waits.
    pub fn latest(&self) -> Option<T>
    where
        T: Copy,
    {
        let mut last = None;
        self.drain(|s| last = Some(*s));
        last
    }

    /// The full service name.
    pub fn name(&self) -> &str {
        &self.name
    }
}

impl<T: Debug + ZeroCopySend + 'static> Input for EventSubscriber<T> {
    fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }
    fn deadline(&self) -> Option<Duration> {
        self.deadline
    }
}

/// Why the loop of [`Actor::run`] woke the handler.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// The input at this index of the `inputs` slice has new data.
    Input(usize),
    /// The input at this index missed its deadline (the miss is already counted).
    Missed(usize),
    /// The periodic tick is due.
    Tick,
}

/// What the handler asks the loop to do next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Keep running.
    Continue,
    /// Leave the loop (the service is done).
    Stop,
}

/// Why [`Actor::run`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// A termination request: SIGTERM or SIGINT (iceoryx2 reports both alike).
    Terminated,
    /// The handler returned [`Flow::Stop`].
    Stopped,
}

/// Counters the handler updates; they travel in the heartbeat.
#[derive(Debug, Default, Clone, Copy)]
pub struct LoopCtx {
    /// Loop iterations that did work.
    pub cycles: u64,
    /// Deadlines missed: input deadlines and ticks that came late.
    pub deadline_misses: u64,
    /// Service-specific production counter.
    pub produced: u64,
    /// Service-specific loss counter.
    pub dropped: u64,
    /// CLOCK_MONOTONIC time the tick was due (for a `Wake::Tick`), so producers can stamp the
    /// trigger instant rather than the wake-up.
    pub tick_due_ns: u64,
}

/// Identity of an actor.
#[derive(Debug, Clone)]
pub struct ActorSpec {
    /// Service kind ("camera", "tracker", …).
    pub service: String,
    /// Instance name, unique in a deployment ("camera@ground").
    pub instance: String,
    /// Generation (controllers; 0 otherwise).
    pub generation: u32,
    /// Heartbeat period.
    pub heartbeat: Duration,
    /// Wake for the tick on time to the microsecond: the WaitSet rounds its timeout up to a
    /// whole millisecond, so the loop waits on it until less than 2 ms remain and sleeps the
    /// rest (with a 1 ns timer slack). Inputs arriving in that last stretch are served right
    /// after the tick: for a tick-driven source (the plant's camera trigger), not for a
    /// service whose inputs are on the latency path.
    pub precise_tick: bool,
    /// A late tick is a deadline miss (false for a background service, the recorder, whose
    /// ticks come when the CPU is free and miss nothing of the loop's).
    pub tick_deadline: bool,
}

impl ActorSpec {
    /// A spec with generation 0, a 100 ms heartbeat and the WaitSet's tick precision.
    pub fn new(service: &str, instance: &str) -> Self {
        Self {
            service: service.into(),
            instance: instance.into(),
            generation: 0,
            heartbeat: Duration::from_millis(100),
            precise_tick: false,
            tick_deadline: true,
        }
    }
}

/// The environment variable in which the supervisor gives every service its run directory.
pub const RUN_DIR_ENV: &str = "DUALCAM_RUN_DIR";

/// Consumes the event notifications of a polled subscriber (nobody waits on them; left to
/// pile up they would fill its listener's queue).
pub fn quiet<T: Debug + ZeroCopySend + 'static>(port: &EventSubscriber<T>) {
    let _ = port.listener().try_wait(|_| {});
}

/// One service process: its iceoryx2 node, its heartbeat, and its loop.
pub struct Actor {
    node: Node<ipc::Service>,
    deployment: String,
    ipc: IpcArgs,
    spec: ActorSpec,
    rt: RtApplied,
    heartbeat: EventPublisher<Heartbeat>,
    /// Heartbeats published (the next one's seq is one more).
    beats: std::sync::atomic::AtomicU64,
    /// Counters of the loop (also readable after [`Actor::run`] returns).
    pub ctx: LoopCtx,
}

impl Actor {
    /// Creates the node from `ipc`, applies pinning and priority from `rt` (a refusal is
    /// logged and recorded, not fatal), removes the resources of dead nodes, opens the
    /// heartbeat, and installs iceoryx2's SIGINT/SIGTERM handling.
    pub fn new(spec: ActorSpec, ipc: &IpcArgs, rt: &RtArgs) -> Result<Self, RuntimeError> {
        rt.validate()?;
        if spec.precise_tick {
            // SAFETY: prctl(PR_SET_TIMERSLACK) takes a plain integer and changes only this
            // thread's timer slack.
            if unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) } != 0 {
                tracing::warn!(
                    "cannot set the timer slack: ticks may come up to 50 µs late ({})",
                    std::io::Error::last_os_error()
                );
            }
        }
        let config = ipc.config()?;
        let node_name = NodeName::new(&spec.instance)
            .map_err(|e| ipc_err(format!("node name {:?}", spec.instance), e))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .create::<ipc::Service>()
            .map_err(|e| {
                ipc_err(
                    format!(
                        "creating node {} (root {}, prefix {})",
                        spec.instance,
                        ipc.root_path(),
                        ipc.prefix()
                    ),
                    e,
                )
            })?;
        for f in cleanup::restrict_to_owner(ipc.prefix()) {
            tracing::warn!(file = %f, "cannot make this iceoryx2 file owner-only (another user's?)");
        }
        let cleaned = node.try_cleanup_dead_nodes();
        if cleaned.cleanups > 0 || cleaned.failed_cleanups > 0 {
            tracing::info!(
                cleaned = cleaned.cleanups,
                failed = cleaned.failed_cleanups,
                "removed resources of dead iceoryx2 nodes"
            );
        }
        // The first wait registers iceoryx2's signal handler: from here SIGTERM/SIGINT
        // become termination requests that the loop acts on, instead of killing the process
        // with its shared memory in place.
        let _ = node.wait(Duration::ZERO);
        let applied = realtime::apply_core(rt);
        let deployment = ipc.deployment.clone();
        let heartbeat = open_publisher(&node, &deployment, names::HEARTBEAT, Qos::HEARTBEAT)?
            .exempt_from_standby();
        tracing::info!(
            instance = %spec.instance,
            pid = std::process::id(),
            core = ?applied.core_applied,
            priority = ?rt.priority,
            "actor ready (its priority is taken when its loop starts)"
        );
        Ok(Self {
            node,
            deployment,
            ipc: ipc.clone(),
            spec,
            rt: applied,
            heartbeat,
            beats: std::sync::atomic::AtomicU64::new(0),
            ctx: LoopCtx::default(),
        })
    }

    /// The deployment this actor belongs to.
    pub fn deployment(&self) -> &str {
        &self.deployment
    }

    /// The iceoryx2 world this actor lives in (for a thread of the service that needs a node
    /// of its own: iceoryx2's ports stay on the thread that made them).
    pub fn ipc(&self) -> &IpcArgs {
        &self.ipc
    }

    /// What pinning and priority were actually applied.
    pub fn rt(&self) -> &RtApplied {
        &self.rt
    }

    /// The iceoryx2 node, for services that need more than pub-sub with events.
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// Opens a publisher on `topic` of this deployment, paired with its event service.
    pub fn publisher<T: Debug + ZeroCopySend + 'static>(
        &self,
        topic: &str,
        qos: Qos,
    ) -> Result<EventPublisher<T>, RuntimeError> {
        open_publisher(&self.node, &self.deployment, topic, qos)
    }

    /// Opens a subscriber on `topic` of this deployment, paired with a listener; with a
    /// `deadline`, a gap longer than it is counted as a miss.
    pub fn subscriber<T: Debug + ZeroCopySend + 'static>(
        &self,
        topic: &str,
        qos: Qos,
        deadline: Option<Duration>,
    ) -> Result<EventSubscriber<T>, RuntimeError> {
        open_subscriber(&self.node, &self.deployment, topic, qos, deadline)
    }

    /// Publishes one heartbeat now.
    pub fn beat(&self) {
        let seq = 1 + self
            .beats
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let hb = Heartbeat {
            service: fixed_name(&self.spec.service),
            instance: fixed_name(&self.spec.instance),
            pid: std::process::id(),
            generation: self.spec.generation,
            cycles: self.ctx.cycles,
            deadline_misses: self.ctx.deadline_misses,
            core_requested: self.rt.core_requested.map_or(-1, |c| c as i32),
            core_applied: self.rt.core_applied.map_or(-1, |c| c as i32),
            priority_requested: self.rt.priority_requested.map_or(0, i32::from),
            priority_applied: self.rt.priority_applied,
            stamp_ns: now_ns(),
            produced: self.ctx.produced,
            dropped: self.ctx.dropped,
            seq,
        };
        if let Err(e) = self.heartbeat.send_copy(hb) {
            tracing::warn!("heartbeat not sent: {e}");
        }
    }

    /// Calls `poll` every 2 ms until it gives a value or `timeout` passes (then `Ok(None)`);
    /// a termination request (SIGTERM/SIGINT) ends the wait with `Err(Exit::Terminated)`.
    /// For a start-up that waits on a peer before the loop runs.
    pub fn poll_until<T>(
        &self,
        timeout: Duration,
        mut poll: impl FnMut() -> Option<T>,
    ) -> Result<Option<T>, Exit> {
        use iceoryx2::node::NodeWaitFailure;
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(v) = poll() {
                return Ok(Some(v));
            }
            if std::time::Instant::now() >= deadline {
                return Ok(None);
            }
            match self.node.wait(Duration::from_millis(2)) {
                Err(NodeWaitFailure::TerminationRequest) => return Err(Exit::Terminated),
                Err(NodeWaitFailure::Interrupt) if self.termination_requested() => {
                    return Err(Exit::Terminated);
                }
                _ => {}
            }
        }
    }

    /// After a wait was interrupted by a signal: true when it was a termination request
    /// (SIGTERM or SIGINT). Any other signal (SIGCHLD, SIGWINCH, …) also interrupts the wait,
    /// and the loop must go on then; a zero-length wait on the node tells the two apart.
    fn termination_requested(&self) -> bool {
        matches!(
            self.node.wait(Duration::ZERO),
            Err(iceoryx2::node::NodeWaitFailure::TerminationRequest)
        )
    }

    /// Runs the loop until SIGTERM/SIGINT or until `handler` returns [`Flow::Stop`].
    ///
    /// The loop blocks in a WaitSet on every input's listener (with its deadline), wakes at
    /// the periodic `tick` if one is given, and publishes the heartbeat on its period. The
    /// harness consumes each input's events before calling `handler`, so a handler that
    /// reads nothing cannot cause a busy loop. A tick that comes more than half a period
    /// late, or is skipped, counts as a deadline miss.
    pub fn run<F>(
        &mut self,
        inputs: &[&dyn Input],
        tick: Option<Duration>,
        mut handler: F,
    ) -> Result<Exit, RuntimeError>
    where
        F: FnMut(&mut LoopCtx, Wake) -> Flow,
    {
        // start-up is done: from here the service runs at its priority
        if self.rt.priority_requested.is_some() && self.rt.priority_applied == 0 {
            realtime::apply_priority(&mut self.rt);
            tracing::info!(priority = self.rt.priority_applied, "loop starts");
        }
        let waitset = WaitSetBuilder::new()
            .create::<ipc::Service>()
            .map_err(|e| ipc_err("creating the WaitSet", e))?;
        let mut guards = Vec::with_capacity(inputs.len());
        for input in inputs {
            let guard = match input.deadline() {
                Some(d) => waitset.attach_deadline(input.listener(), d),
                None => waitset.attach_notification(input.listener()),
            }
            .map_err(|e| ipc_err("attaching an input to the WaitSet", e))?;
            guards.push(guard);
        }

        let hb_period = self.spec.heartbeat.as_nanos() as u64;
        let mut next_beat = now_ns();
        let tick_period = tick.map(|t| (t.as_nanos() as u64).max(1));
        let mut next_tick = now_ns() + tick_period.unwrap_or(0);
        let mut stop = false;
        let mut ctx = self.ctx;
        // a deadline is the longest gap between events: it is armed by an input's first event,
        // so the wait for a publisher that has not started yet is not counted as a miss
        let mut armed = vec![false; inputs.len()];

        let exit = loop {
            let now = now_ns();
            if now >= next_beat {
                self.ctx = ctx;
                self.beat();
                next_beat = now + hb_period;
            }
            if let Some(period) = tick_period
                && now >= next_tick
            {
                let late = now - next_tick;
                if late > period / 2 && self.spec.tick_deadline {
                    ctx.deadline_misses += 1 + late / period;
                }
                ctx.tick_due_ns = next_tick;
                ctx.cycles += 1;
                if handler(&mut ctx, Wake::Tick) == Flow::Stop {
                    break Exit::Stopped;
                }
                // stay on the original schedule; skip the ticks already counted as missed
                next_tick += period * (1 + late / period);
                continue;
            }
            let wake_at = tick_period.map_or(next_beat, |_| next_beat.min(next_tick));
            let mut timeout = Duration::from_nanos(wake_at.saturating_sub(now_ns()));
            // a precise tick: the wait's timeout has millisecond steps, so the last stretch
            // before the tick is slept (timer slack 1 µs); the inputs' pending events are
            // handled first, without blocking (a tick faster than 500 Hz is always close)
            let mut sleep_to: Option<u64> = None;
            if self.spec.precise_tick && tick_period.is_some() {
                const CLOSE: Duration = Duration::from_millis(2);
                if timeout < CLOSE {
                    sleep_to = Some(wake_at);
                    timeout = Duration::ZERO;
                } else {
                    // whole milliseconds, ending before the last stretch
                    timeout = Duration::from_millis((timeout - CLOSE).as_millis() as u64 + 1);
                }
            }

            if inputs.is_empty() {
                // a WaitSet refuses to wait with nothing attached; sleep on the node instead,
                // which acts on termination requests the same way
                use iceoryx2::node::NodeWaitFailure;
                match self.node.wait(timeout) {
                    Ok(()) => {
                        if let Some(at) = sleep_to {
                            std::thread::sleep(Duration::from_nanos(at.saturating_sub(now_ns())));
                        }
                        continue;
                    }
                    Err(NodeWaitFailure::TerminationRequest) => break Exit::Terminated,
                    // any signal interrupts the sleep; a second, zero-length wait tells a
                    // pending SIGTERM from another signal
                    Err(NodeWaitFailure::Interrupt) if self.termination_requested() => {
                        break Exit::Terminated;
                    }
                    Err(NodeWaitFailure::Interrupt) => continue,
                }
            }
            let result = waitset.wait_and_process_once_with_timeout(
                |id: WaitSetAttachmentId<ipc::Service>| {
                    for (i, guard) in guards.iter().enumerate() {
                        let wake = if id.has_event_from(guard) {
                            // consume the notifications so the WaitSet does not wake again
                            let _ = inputs[i].listener().try_wait(|_| {});
                            armed[i] = true;
                            Wake::Input(i)
                        } else if id.has_missed_deadline(guard) {
                            if !armed[i] {
                                continue;
                            }
                            ctx.deadline_misses += 1;
                            Wake::Missed(i)
                        } else {
                            continue;
                        };
                        ctx.cycles += 1;
                        if handler(&mut ctx, wake) == Flow::Stop {
                            stop = true;
                            return CallbackProgression::Stop;
                        }
                    }
                    CallbackProgression::Continue
                },
                timeout,
            );
            match result {
                Ok(WaitSetRunResult::TerminationRequest) => break Exit::Terminated,
                Ok(WaitSetRunResult::Interrupt) if self.termination_requested() => {
                    break Exit::Terminated;
                }
                Ok(WaitSetRunResult::Interrupt) => {}
                Ok(WaitSetRunResult::StopRequest) if stop => break Exit::Stopped,
                Ok(_) => {}
                Err(e) => return Err(ipc_err("waiting on the WaitSet", e)),
            }
            if let Some(at) = sleep_to {
                std::thread::sleep(Duration::from_nanos(at.saturating_sub(now_ns())));
            }
        };
        self.ctx = ctx;
        // a last heartbeat so the supervisor sees the final counters
        self.beat();
        tracing::info!(
            instance = %self.spec.instance,
            ?exit,
            cycles = ctx.cycles,
            misses = ctx.deadline_misses,
            "actor loop ended"
        );
        Ok(exit)
    }
}

/// Opens (or creates) `topic` of `deployment` as pub-sub plus event and returns a publisher.
pub fn open_publisher<T: Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    deployment: &str,
    topic: &str,
    qos: Qos,
) -> Result<EventPublisher<T>, RuntimeError> {
    open_publisher_on(node, deployment, topic, qos)
}

/// [`open_publisher`] on a node of any iceoryx2 service type (`ipc_threadsafe::Service` for
/// a publisher that other threads use).
pub fn open_publisher_on<T: Debug + ZeroCopySend + 'static, S: iceoryx2::service::Service>(
    node: &Node<S>,
    deployment: &str,
    topic: &str,
    qos: Qos,
) -> Result<EventPublisher<T, S>, RuntimeError> {
    let name = names::service(deployment, topic);
    let (pubsub, event) = open_pair::<T, _>(node, &name, qos)?;
    let publisher = pubsub
        .publisher_builder()
        .create()
        .map_err(|e| ipc_err(format!("creating a publisher on {name}"), e))?;
    let notifier = event
        .notifier_builder()
        .create()
        .map_err(|e| ipc_err(format!("creating a notifier on {name}"), e))?;
    Ok(EventPublisher {
        publisher,
        notifier,
        name,
        exempt: false,
        faults: fault::shim(),
    })
}

/// Opens (or creates) `topic` of `deployment` as pub-sub plus event and returns a subscriber.
pub fn open_subscriber<T: Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    deployment: &str,
    topic: &str,
    qos: Qos,
    deadline: Option<Duration>,
) -> Result<EventSubscriber<T>, RuntimeError> {
    let name = names::service(deployment, topic);
    let (pubsub, event) = open_pair::<T, _>(node, &name, qos)?;
    let subscriber = pubsub
        .subscriber_builder()
        .buffer_size(qos.buffer)
        .create()
        .map_err(|e| ipc_err(format!("creating a subscriber on {name}"), e))?;
    let listener = event
        .listener_builder()
        .create()
        .map_err(|e| ipc_err(format!("creating a listener on {name}"), e))?;
    Ok(EventSubscriber {
        subscriber,
        listener,
        deadline,
        name,
    })
}

type PubSubFactory<T, S> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, T, ()>;
type EventFactory<S> = iceoryx2::service::port_factory::event::PortFactory<S>;

fn open_pair<T: Debug + ZeroCopySend + 'static, S: iceoryx2::service::Service>(
    node: &Node<S>,
    name: &str,
    qos: Qos,
) -> Result<(PubSubFactory<T, S>, EventFactory<S>), RuntimeError> {
    let service_name =
        ServiceName::new(name).map_err(|e| ipc_err(format!("service name {name:?}"), e))?;
    let pubsub = node
        .service_builder(&service_name)
        .publish_subscribe::<T>()
        .subscriber_max_buffer_size(qos.buffer)
        .history_size(qos.history)
        .max_publishers(qos.max_publishers)
        .max_subscribers(qos.max_subscribers)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| ipc_err(format!("opening pub-sub service {name}"), e))?;
    let event = node
        .service_builder(&service_name)
        .event()
        .max_notifiers(qos.max_publishers + 2)
        .max_listeners(qos.max_subscribers + 2)
        .open_or_create()
        .map_err(|e| ipc_err(format!("opening event service {name}"), e))?;
    Ok((pubsub, event))
}

#[cfg(test)]
mod tests {
    #[test]
    fn an_error_line_says_each_cause_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let e = anyhow::Error::new(crate::latency::LatencyLogError::Create {
            path: "/x/latency.hlog".into(),
            source: io,
        })
        .context("starting the set");
        assert_eq!(
            error_text(&e),
            "starting the set: creating latency log /x/latency.hlog: no such file"
        );
        // a cause the message does not hold is kept
        let e = anyhow::anyhow!("inner").context("outer");
        assert_eq!(error_text(&e), "outer: inner");
    }

    use super::*;

    #[test]
    fn a_service_starts_up_under_normal_scheduling_and_loops_at_its_priority() {
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            eprintln!("skipped: SCHED_FIFO needs root here");
            return;
        }
        let name = format!("rtstart{}", std::process::id());
        let ipc = IpcArgs::isolated(&name, std::env::temp_dir().join(format!("dualcam-{name}/")));
        let policy = || {
            // SAFETY: reads the calling thread's policy only.
            unsafe { libc::sched_getscheduler(0) }
        };
        let (during_start_up, in_loop, reported) = std::thread::spawn(move || {
            let rt = RtArgs {
                core: None,
                priority: Some(3),
            };
            let mut actor = Actor::new(ActorSpec::new("test", "test@rt"), &ipc, &rt).unwrap();
            let during_start_up = policy();
            let mut in_loop = -1;
            actor
                .run(&[], Some(Duration::from_millis(1)), |_, _| {
                    in_loop = policy();
                    Flow::Stop
                })
                .unwrap();
            let reported = actor.rt().priority_applied;
            drop(actor);
            cleanup::remove_deployment_files(&ipc);
            (during_start_up, in_loop, reported)
        })
        .join()
        .unwrap();
        assert_eq!(
            during_start_up,
            libc::SCHED_OTHER,
            "start-up under normal scheduling"
        );
        assert_eq!(in_loop, libc::SCHED_FIFO, "the loop at its priority");
        assert_eq!(reported, 3);
    }

    #[test]
    fn a_precise_tick_faster_than_500_hz_still_handles_its_inputs() {
        // a 960 Hz precise tick is always within the last stretch before the next tick: the
        // loop slept there and never waited on its inputs (the plant of the firmware set
        // never saw a rotor command)
        let name = format!("precise{}", std::process::id());
        let ipc = IpcArgs::isolated(&name, std::env::temp_dir().join(format!("dualcam-{name}/")));
        let rt = RtArgs {
            core: None,
            priority: None,
        };
        let mut spec = ActorSpec::new("test", "test@precise");
        spec.precise_tick = true;
        let ipc2 = ipc.clone();
        let (inputs, ticks) = std::thread::spawn(move || {
            let mut actor = Actor::new(spec, &ipc2, &rt).unwrap();
            let sub = actor
                .subscriber::<Heartbeat>("probe", Qos::STREAM, None)
                .unwrap();
            let publisher = actor.publisher::<Heartbeat>("probe", Qos::STREAM).unwrap();
            let (mut inputs, mut ticks) = (0u32, 0u32);
            actor
                .run(
                    &[&sub],
                    Some(Duration::from_secs_f64(1.0 / 960.0)),
                    |_, wake| {
                        match wake {
                            Wake::Input(0) => {
                                sub.drain(|_| inputs += 1);
                            }
                            Wake::Tick => {
                                ticks += 1;
                                if ticks % 10 == 0 {
                                    publisher.send_copy(Heartbeat::default()).unwrap();
                                }
                            }
                            _ => {}
                        }
                        if inputs >= 5 || ticks >= 5000 {
                            Flow::Stop
                        } else {
                            Flow::Continue
                        }
                    },
                )
                .unwrap();
            drop(actor);
            (inputs, ticks)
        })
        .join()
        .unwrap();
        cleanup::remove_deployment_files(&ipc);
        assert!(inputs >= 5, "{inputs} inputs handled in {ticks} ticks");
    }

    #[test]
    fn monotonic_clock_advances() {
        let a = now_ns();
        let b = now_ns();
        assert!(a > 0 && b >= a);
    }
}
