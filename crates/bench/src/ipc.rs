//! `dualcam bench ipc`: the cost of one hop — publish, the subscriber woken by its event,
//! receive — for a 614 KB frame and a 256-byte message, through the actor harness and through
//! raw iceoryx2, measured in the same run and interleaved round by round so that machine
//! noise hits every path alike.
//!
//! Paths:
//! - `raw-listener`: iceoryx2 publisher + notifier; the receiver blocks on its listener and
//!   receives (the floor).
//! - `raw-waitset`: the same, but the receiver blocks in a WaitSet (what an event-driven
//!   service with deadlines needs).
//! - `harness`: `EventPublisher::send_in_place` and `Actor::run` with an `EventSubscriber`.
//! - `service`: the same through the one service shape every dualcam service runs on
//!   (`dualcam_runtime::service::run`: declared ports, named inputs, handlers returning
//!   `Result`).
//! - `harness-shim`: `harness` with `dualcam chaos`'s fault shim on (a live rule for another
//!   topic): what the shim costs when it is on. Off (every other path, and every set but a
//!   chaos campaign's) it is one branch on an empty `Option`, inside `harness`.
//!
//! The sender stamps CLOCK_MONOTONIC just before `send`, the receiver just after `receive`;
//! a hop is their difference. The sender waits for an acknowledgement (a raw event) before
//! the next send, so hops never queue. Only the header of the frame is written: filling the
//! pixels is the producer's work, not the hop's.

use std::fmt::Debug;
use std::mem::MaybeUninit;
use std::sync::{Arc, Barrier};
use std::time::Duration;

use anyhow::{Context, anyhow};
use dualcam_ipc::{Frame, Trace};
use dualcam_runtime::{
    Actor, ActorSpec, CommonArgs, Direction, Event, EventSubscriber, Exit, Flow, Input, IpcArgs,
    LoopCtx, PortDecl, Ports, Qos, RtArgs, Service, Wake, cleanup, now_ns,
};
use hdrhistogram::Histogram;
use iceoryx2::prelude::*;

/// Arguments of `dualcam bench ipc`.
#[derive(Debug, clap::Args)]
pub struct BenchIpcArgs {
    /// Hops per path per round.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(10..))]
    pub iterations: u64,
    /// Rounds; the paths alternate within each round.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..=100))]
    pub rounds: u64,
    /// Pause between hops in µs (a 30 Hz pipeline is idle between frames).
    #[arg(long, default_value_t = 200)]
    pub gap_us: u64,
    /// Pin sender and receiver to this core (both on the same one).
    #[arg(long)]
    pub core: Option<usize>,
}

/// A 256-byte message.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("dualcam::bench::Small@1")]
#[repr(C)]
pub struct Small {
    stamp_ns: u64,
    seq: u64,
    pad: [u8; 240],
}

/// A payload the bench can stamp in place.
trait Stamped: Debug + ZeroCopySend + Sized + 'static {
    const LABEL: &'static str;
    /// Writes the stamp (and whatever header the type needs) into an uninitialised slot.
    fn stamp_into(slot: &mut MaybeUninit<Self>, seq: u64);
    fn stamp(&self) -> u64;
}

impl Stamped for Frame {
    const LABEL: &'static str = "frame 614 KB";
    fn stamp_into(slot: &mut MaybeUninit<Self>, seq: u64) {
        // the header only: the pixel array is deliberately left as the chunk holds it (see
        // the module docs)
        let mut t = Trace::new(seq, 0);
        t.publish_ns = now_ns();
        dualcam_ipc::FrameHeader {
            len: 0,
            ..dualcam_ipc::FrameHeader::yuyv(dualcam_ipc::CameraId::Ground, 640, 480, t)
        }
        .write(slot);
    }
    fn stamp(&self) -> u64 {
        self.trace.publish_ns
    }
}

impl Stamped for Small {
    const LABEL: &'static str = "message 256 B";
    fn stamp_into(slot: &mut MaybeUninit<Self>, seq: u64) {
        slot.write(Small {
            stamp_ns: now_ns(),
            seq,
            pad: [0; 240],
        });
    }
    fn stamp(&self) -> u64 {
        self.stamp_ns
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Path {
    RawListener,
    RawWaitSet,
    Harness,
    Service,
    HarnessShim,
}

impl Path {
    const ALL: [Path; 5] = [
        Path::RawListener,
        Path::RawWaitSet,
        Path::Harness,
        Path::Service,
        Path::HarnessShim,
    ];
    fn label(self) -> &'static str {
        match self {
            Path::RawListener => "raw-listener",
            Path::RawWaitSet => "raw-waitset",
            Path::Harness => "harness",
            Path::Service => "service",
            Path::HarnessShim => "harness-shim",
        }
    }
}

pub fn run(a: BenchIpcArgs) -> anyhow::Result<()> {
    RtArgs {
        core: a.core,
        priority: None,
    }
    .validate()?;
    let ipc = crate::util::isolated_ipc("bench-ipc");
    let result = run_all(&a, &ipc);
    cleanup::remove_deployment_files(&ipc);
    let _ = std::fs::remove_file(shim_rules());
    result
}

fn run_all(a: &BenchIpcArgs, ipc: &IpcArgs) -> anyhow::Result<()> {
    println!(
        "bench ipc: {} rounds x {} hops per path, gap {} us, core {}",
        a.rounds,
        a.iterations,
        a.gap_us,
        a.core
            .map_or("unpinned".to_string(), |c| format!("{c} (both ends)"))
    );
    dualcam_runtime::fault::write(
        &shim_rules(),
        &[dualcam_runtime::fault::Rule {
            topic: "bench/elsewhere".into(),
            action: dualcam_runtime::fault::Action::Drop(1.0),
            until_ns: u64::MAX,
        }],
    )
    .context("writing the harness-shim path's rules file")?;
    bench_payload::<Frame>(a, ipc)?;
    bench_payload::<Small>(a, ipc)?;
    Ok(())
}

/// The `harness-shim` path's rules file: one live rule, for a topic no path uses.
fn shim_rules() -> std::path::PathBuf {
    std::env::temp_dir().join(format!("dualcam-bench-faults-{}", std::process::id()))
}

fn bench_payload<T: Stamped>(a: &BenchIpcArgs, ipc: &IpcArgs) -> anyhow::Result<()> {
    let mut hists: Vec<Histogram<u64>> = Path::ALL
        .iter()
        .map(|_| Histogram::new_with_bounds(1, 10_000_000_000, 3))
        .collect::<Result<_, _>>()?;
    for round in 0..a.rounds {
        // rotate the order each round so that no path always runs first or last
        for k in 0..Path::ALL.len() {
            let i = (k + round as usize) % Path::ALL.len();
            let path = &Path::ALL[i];
            let h = one_run::<T>(*path, a, ipc, round)
                .with_context(|| format!("{} over {}", T::LABEL, path.label()))?;
            hists[i].add(&h)?;
        }
    }
    println!("\n{}", T::LABEL);
    println!(
        "  {:<14} {:>10} {:>10} {:>10} {:>10}",
        "path", "p50 us", "p99 us", "max us", "samples"
    );
    for (path, h) in Path::ALL.iter().zip(&hists) {
        println!(
            "  {:<14} {:>10.2} {:>10.2} {:>10.2} {:>10}",
            path.label(),
            h.value_at_quantile(0.5) as f64 / 1e3,
            h.value_at_quantile(0.99) as f64 / 1e3,
            h.max() as f64 / 1e3,
            h.len()
        );
    }
    let p50 = |i: usize| hists[i].value_at_quantile(0.5) as f64;
    let vs_listener = p50(2) / p50(0);
    let vs_waitset = p50(2) / p50(1);
    println!(
        "  harness / raw-waitset p50 = {vs_waitset:.3}   harness / raw-listener p50 = {vs_listener:.3}   (goal: harness adds <= 10%: {})",
        if vs_waitset <= 1.10 { "met" } else { "NOT met" }
    );
    let shape = p50(3) / p50(1);
    println!(
        "  service / raw-waitset p50 = {shape:.3}   service / harness p50 = {:.3}   (the service shape over the bare harness)",
        p50(3) / p50(2)
    );
    println!(
        "  harness-shim / harness p50 = {:.3}   (the fault shim on, no rule for the topic; off it is inside harness)",
        p50(4) / p50(2)
    );
    Ok(())
}

/// Raw iceoryx2 hop medians (publish → WaitSet wake → receive), µs, for a frame and for a
/// small message: `iterations` hops each, the ends pinned to `core` when given, in a world
/// of their own. The lower bound of `dualcam bench pipeline` is built from these.
pub fn raw_hop_medians(iterations: u64, core: Option<usize>) -> anyhow::Result<(f64, f64)> {
    let a = BenchIpcArgs {
        iterations,
        rounds: 1,
        gap_us: 200,
        core,
    };
    let ipc = crate::util::isolated_ipc("bench-hop");
    let result = (|| -> anyhow::Result<(f64, f64)> {
        let frame = one_run::<Frame>(Path::RawWaitSet, &a, &ipc, 0)?;
        let small = one_run::<Small>(Path::RawWaitSet, &a, &ipc, 0)?;
        Ok((
            frame.value_at_quantile(0.5) as f64 / 1e3,
            small.value_at_quantile(0.5) as f64 / 1e3,
        ))
    })();
    cleanup::remove_deployment_files(&ipc);
    result
}

fn one_run<T: Stamped>(
    path: Path,
    a: &BenchIpcArgs,
    ipc: &IpcArgs,
    round: u64,
) -> anyhow::Result<Histogram<u64>> {
    let topic = format!("bench/{}/{}/{round}", path.label(), T::LABEL.len());
    let ack_topic = format!("{topic}/ack");
    let n = a.iterations;
    let warmup = (n / 10).max(5);
    let ready = Arc::new(Barrier::new(2));
    let (ipc_r, topic_r, ack_r, ready_r, core) = (
        ipc.clone(),
        topic.clone(),
        ack_topic.clone(),
        ready.clone(),
        a.core,
    );
    let receiver = std::thread::spawn(move || -> anyhow::Result<Histogram<u64>> {
        pin(core);
        receive::<T>(path, &ipc_r, &topic_r, &ack_r, n + warmup, warmup, &ready_r)
    });
    pin(a.core);
    let sent = send::<T>(path, ipc, &topic, &ack_topic, n + warmup, a.gap_us, &ready);
    let received = receiver
        .join()
        .map_err(|_| anyhow!("the receiver thread panicked"))?;
    sent?;
    received
}

fn pin(core: Option<usize>) {
    if let Some(id) = core {
        core_pin(id);
    }
}

fn core_pin(id: usize) {
    let rt = RtArgs {
        core: Some(id),
        priority: None,
    };
    let applied = dualcam_runtime::realtime::apply(&rt);
    if applied.core_applied != Some(id) {
        eprintln!("bench ipc: pinning to core {id} was refused");
    }
}

pub(crate) fn node(ipc: &IpcArgs) -> anyhow::Result<Node<ipc::Service>> {
    NodeBuilder::new()
        .config(&ipc.config()?)
        .create::<ipc::Service>()
        .map_err(|e| anyhow!("creating a node: {e:?}"))
}

pub(crate) fn event(
    node: &Node<ipc::Service>,
    name: &str,
) -> anyhow::Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>> {
    let sn = ServiceName::new(name).map_err(|e| anyhow!("{e:?}"))?;
    node.service_builder(&sn)
        .event()
        .open_or_create()
        .map_err(|e| anyhow!("opening event {name}: {e:?}"))
}

/// Opens `name` as pub-sub with the queue sizes of `q` (what the harness's ports ask).
pub(crate) fn raw_pubsub<T: Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    q: Qos,
) -> anyhow::Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
> {
    let sn = ServiceName::new(name).map_err(|e| anyhow!("{e:?}"))?;
    node.service_builder(&sn)
        .publish_subscribe::<T>()
        .subscriber_max_buffer_size(q.buffer)
        .history_size(q.history)
        .max_publishers(q.max_publishers)
        .max_subscribers(q.max_subscribers)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| anyhow!("opening {name}: {e:?}"))
}

pub(crate) fn full(ipc: &IpcArgs, topic: &str) -> String {
    dualcam_ipc::names::service(&ipc.deployment, topic)
}

fn send<T: Stamped>(
    path: Path,
    ipc: &IpcArgs,
    topic: &str,
    ack_topic: &str,
    n: u64,
    gap_us: u64,
    ready: &Barrier,
) -> anyhow::Result<()> {
    let node = node(ipc)?;
    let ack = event(&node, &full(ipc, ack_topic))?
        .listener_builder()
        .create()
        .map_err(|e| anyhow!("{e:?}"))?;
    let wait_ack = || -> anyhow::Result<()> {
        let got = ack
            .timed_wait(|_| {}, Duration::from_secs(2))
            .map_err(|e| anyhow!("{e:?}"))?;
        if got == 0 {
            return Err(anyhow!("no acknowledgement from the receiver within 2 s"));
        }
        Ok(())
    };
    let gap = Duration::from_micros(gap_us);
    match path {
        Path::Harness | Path::Service | Path::HarnessShim => {
            let actor = Actor::new(
                ActorSpec::new("bench", "bench-sender"),
                ipc,
                &RtArgs::default(),
            )?;
            let mut publisher = actor.publisher::<T>(topic, Qos::STREAM)?;
            if path == Path::HarnessShim {
                publisher = publisher.with_faults(Some(Arc::new(
                    dualcam_runtime::fault::Shim::new(shim_rules()),
                )));
            }
            ready.wait();
            for seq in 0..n {
                // SAFETY: stamp_into writes what the receiver reads (see module docs).
                unsafe { publisher.send_in_place(|slot| T::stamp_into(slot, seq))? };
                wait_ack()?;
                std::thread::sleep(gap);
            }
        }
        Path::RawListener | Path::RawWaitSet => {
            let name = full(ipc, topic);
            let publisher = raw_pubsub::<T>(&node, &name, Qos::STREAM)?
                .publisher_builder()
                .create()
                .map_err(|e| anyhow!("{e:?}"))?;
            let notifier = event(&node, &name)?
                .notifier_builder()
                .create()
                .map_err(|e| anyhow!("{e:?}"))?;
            ready.wait();
            for seq in 0..n {
                let mut sample = publisher.loan_uninit().map_err(|e| anyhow!("{e:?}"))?;
                T::stamp_into(sample.payload_mut(), seq);
                // SAFETY: as in the harness path.
                let sample = unsafe { sample.assume_init() };
                sample.send().map_err(|e| anyhow!("{e:?}"))?;
                notifier.notify().map_err(|e| anyhow!("{e:?}"))?;
                wait_ack()?;
                std::thread::sleep(gap);
            }
        }
    }
    Ok(())
}

/// The receiving end of the `service` path, in the shape of every dualcam service.
#[derive(Debug, Clone, clap::Args)]
struct SinkArgs {
    #[arg(skip)]
    topic: String,
    #[arg(skip)]
    ack_topic: String,
    #[arg(skip)]
    n: u64,
    #[arg(skip)]
    ready: Option<Arc<Barrier>>,
}

/// Its one input (a hand-written [`Ports`], as `ports!` writes it, but generic over the
/// payload).
struct SinkPorts<T: Stamped> {
    input: EventSubscriber<T>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum SinkInput {
    Samples,
}

impl<T: Stamped> Ports for SinkPorts<T> {
    type Args = SinkArgs;
    type Input = SinkInput;
    fn declare(a: &SinkArgs) -> Vec<PortDecl> {
        vec![PortDecl::new::<T>(
            "input",
            Direction::Subscribe,
            a.topic.clone(),
            Qos::STREAM,
        )]
    }
    fn open(a: &SinkArgs, actor: &Actor) -> Result<Self, dualcam_runtime::RuntimeError> {
        Ok(Self {
            input: actor.subscriber::<T>(&a.topic, Qos::STREAM, None)?,
        })
    }
    fn inputs(&self) -> Vec<(&dyn Input, SinkInput)> {
        vec![(&self.input, SinkInput::Samples)]
    }
}

struct Sink<T: Stamped> {
    args: SinkArgs,
    ack: Option<iceoryx2::port::notifier::Notifier<ipc::Service>>,
    /// Each hop, ns.
    hops: Vec<u64>,
    _payload: std::marker::PhantomData<T>,
}

impl<T: Stamped> Service for Sink<T> {
    const BINARY: &'static str = "bench-ipc";
    const ABOUT: &'static str = "the receiving end of a hop";
    type Ports = SinkPorts<T>;
    type Summary = Vec<u64>;

    fn spec(_: &SinkArgs) -> ActorSpec {
        ActorSpec::new("bench", "bench-receiver")
    }

    fn start(a: &SinkArgs) -> anyhow::Result<Self> {
        Ok(Self {
            args: a.clone(),
            ack: None,
            hops: Vec::with_capacity(a.n as usize),
            _payload: std::marker::PhantomData,
        })
    }

    fn opened(&mut self, _: &SinkPorts<T>, actor: &Actor) -> anyhow::Result<()> {
        let d = actor.deployment().to_string();
        let name = dualcam_ipc::names::service(&d, &self.args.ack_topic);
        self.ack = Some(
            event(actor.node(), &name)?
                .notifier_builder()
                .create()
                .map_err(|e| anyhow!("{e:?}"))?,
        );
        if let Some(r) = &self.args.ready {
            r.wait();
        }
        Ok(())
    }

    fn handle(
        &mut self,
        event: Event<SinkInput>,
        ports: &SinkPorts<T>,
        _: &mut LoopCtx,
    ) -> anyhow::Result<Flow> {
        if event != Event::Input(SinkInput::Samples) {
            return Ok(Flow::Continue);
        }
        let (hops, ack) = (&mut self.hops, &self.ack);
        ports.input.drain(|s| {
            hops.push(now_ns().saturating_sub(s.stamp()));
            if let Some(a) = ack {
                let _ = a.notify();
            }
        });
        Ok(if self.hops.len() as u64 >= self.args.n {
            Flow::Stop
        } else {
            Flow::Continue
        })
    }

    fn finish(self, _: Exit, _: &SinkPorts<T>, _: &LoopCtx) -> anyhow::Result<Vec<u64>> {
        Ok(self.hops)
    }
}

fn receive<T: Stamped>(
    path: Path,
    ipc: &IpcArgs,
    topic: &str,
    ack_topic: &str,
    n: u64,
    warmup: u64,
    ready: &Arc<Barrier>,
) -> anyhow::Result<Histogram<u64>> {
    let mut h = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3)?;
    let node = node(ipc)?;
    let ack = event(&node, &full(ipc, ack_topic))?
        .notifier_builder()
        .create()
        .map_err(|e| anyhow!("{e:?}"))?;
    let mut count = 0u64;
    let mut on_sample = |s: &T, now: u64, h: &mut Histogram<u64>| {
        if count >= warmup {
            let _ = h.record(now.saturating_sub(s.stamp()).max(1));
        }
        count += 1;
        let _ = ack.notify();
    };
    match path {
        Path::Service => {
            let common = CommonArgs {
                ipc: ipc.clone(),
                rt: RtArgs::default(),
                ports: false,
                standby: false,
            };
            let args = SinkArgs {
                topic: topic.into(),
                ack_topic: ack_topic.into(),
                n,
                ready: Some(ready.clone()),
            };
            let report = dualcam_runtime::service::run::<Sink<T>>(&common, args)?;
            for (i, d) in report.summary.into_iter().enumerate() {
                if i as u64 >= warmup {
                    let _ = h.record(d.max(1));
                }
            }
        }
        Path::Harness | Path::HarnessShim => {
            let mut actor = Actor::new(
                ActorSpec::new("bench", "bench-receiver"),
                ipc,
                &RtArgs::default(),
            )?;
            let input = actor.subscriber::<T>(topic, Qos::STREAM, None)?;
            ready.wait();
            let mut done = 0u64;
            actor.run(&[&input], None, |_, wake| {
                if wake == Wake::Input(0) {
                    input.drain(|s| {
                        on_sample(s, now_ns(), &mut h);
                        done += 1;
                    });
                }
                if done >= n {
                    Flow::Stop
                } else {
                    Flow::Continue
                }
            })?;
        }
        Path::RawListener | Path::RawWaitSet => {
            let name = full(ipc, topic);
            let subscriber = raw_pubsub::<T>(&node, &name, Qos::STREAM)?
                .subscriber_builder()
                .buffer_size(Qos::STREAM.buffer)
                .create()
                .map_err(|e| anyhow!("{e:?}"))?;
            let listener = event(&node, &name)?
                .listener_builder()
                .create()
                .map_err(|e| anyhow!("{e:?}"))?;
            ready.wait();
            let mut done = 0u64;
            let mut drain = |h: &mut Histogram<u64>| {
                while let Ok(Some(s)) = subscriber.receive() {
                    on_sample(s.payload(), now_ns(), h);
                    done += 1;
                }
                done
            };
            if path == Path::RawListener {
                while drain(&mut h) < n {
                    listener
                        .timed_wait(|_| {}, Duration::from_secs(2))
                        .map_err(|e| anyhow!("{e:?}"))?;
                }
            } else {
                let waitset = WaitSetBuilder::new()
                    .create::<ipc::Service>()
                    .map_err(|e| anyhow!("{e:?}"))?;
                let guard = waitset
                    .attach_notification(&listener)
                    .map_err(|e| anyhow!("{e:?}"))?;
                let mut finished = false;
                while !finished {
                    waitset
                        .wait_and_process_once_with_timeout(
                            |id| {
                                if id.has_event_from(&guard) {
                                    let _ = listener.try_wait(|_| {});
                                    finished = drain(&mut h) >= n;
                                }
                                CallbackProgression::Continue
                            },
                            Duration::from_secs(2),
                        )
                        .map_err(|e| anyhow!("{e:?}"))?;
                }
            }
        }
    }
    Ok(h)
}
