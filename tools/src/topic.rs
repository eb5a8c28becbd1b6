//! `dualcam topic list | hz NAME | echo NAME`: what the running set's topics carry and how
//! fast, from outside the set (like `ros2 topic`).
//!
//! The set is found as `dualcam status` finds it (`<runs>/latest`, or `--run DIR`); its
//! topics are the process graph of its manifest, each binary asked for its ports from the
//! directory `dualcam up` ran in. `hz` and `echo` open one more subscriber on the topic, with
//! the queue sizes its ports declare, and never publish.

use std::fmt::Debug;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use dualcam_ipc::{
    Actuation, BlobList, ControlCommand, ControllerState, FcStatus, Frame, HeadCommand, HeadState,
    Heartbeat, PlantState, PoseEstimate, TransmitterControl, TransmitterStatus, Trigger,
};
use dualcam_runtime::{EventSubscriber, Input, IpcArgs, PortDecl, open_subscriber};
use dualcam_supervisor::manifest;
use iceoryx2::prelude::*;

use dualcam_client::run::RunArg;

/// Arguments of `dualcam topic`.
#[derive(Debug, Args)]
pub struct TopicArgs {
    #[command(subcommand)]
    pub cmd: TopicCmd,
}

/// What to ask.
#[derive(Debug, Subcommand)]
pub enum TopicCmd {
    /// Every topic of the running set: message type, publishers, subscribers, service name.
    List(RunArg),
    /// The rate of a topic: samples per second and the spread of their periods.
    Hz(HzArgs),
    /// The messages of a topic, decoded (a frame as its header and image statistics).
    Echo(EchoArgs),
}

/// `dualcam topic hz`.
#[derive(Debug, Args)]
pub struct HzArgs {
    /// The topic (`pose`, `frames/ground`, …; see `dualcam topic list`).
    pub name: String,
    /// Measure this long, s (default: until Ctrl-C).
    #[arg(long, value_parser = dualcam_runtime::args::parse_seconds)]
    pub duration: Option<f64>,
    #[command(flatten)]
    pub run: RunArg,
}

/// `dualcam topic echo`.
#[derive(Debug, Args)]
pub struct EchoArgs {
    /// The topic.
    pub name: String,
    /// Stop after this many messages.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    pub count: u64,
    /// Give up when nothing comes for this long, s.
    #[arg(long, default_value_t = 5.0, value_parser = dualcam_runtime::args::parse_seconds)]
    pub timeout: f64,
    /// One JSON object a line (the message's fields; a frame's header, trace and luma
    /// statistics), for `jq` and scripts.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub run: RunArg,
}

/// The running set: its iceoryx2 world and its ports.
struct Set {
    info: dualcam_client::run::RunInfo,
    ipc: IpcArgs,
    graph: dualcam_supervisor::graph::Graph,
    ports: Vec<PortDecl>,
}

fn open_set(run: &RunArg) -> anyhow::Result<Set> {
    let info = dualcam_client::run::run_info(run)?;
    info.require_running()?;
    let dir = &info.dir;
    let workdir = info.workdir.clone().with_context(|| {
        format!(
            "{}: no workdir (a run of an older dualcam?)",
            dir.join("ipc.json").display()
        )
    })?;
    let mpath = dir.join("manifest.toml");
    let text =
        std::fs::read_to_string(&mpath).with_context(|| format!("reading {}", mpath.display()))?;
    let bin = manifest::binary_dir()
        .ok_or_else(|| anyhow::anyhow!("cannot locate the dualcam executable"))?;
    let m = manifest::parse(&mpath, &text, &bin)?;
    let (graph, nodes) = dualcam_client::set::process_graph(&m, &workdir)?;
    let mut ports: Vec<PortDecl> = nodes.into_iter().flat_map(|n| n.ports).collect();
    ports.extend(dualcam_supervisor::graph::supervisor_node(false).ports);
    Ok(Set {
        ipc: info.ipc.clone(),
        info,
        graph,
        ports,
    })
}

/// Runs `dualcam topic`.
pub fn run(a: TopicArgs) -> anyhow::Result<()> {
    match a.cmd {
        TopicCmd::List(run) => {
            let set = open_set(&run)?;
            println!(
                "deployment {} (iceoryx2 root {}, prefix {}): topic, message, publishers -> subscribers",
                set.ipc.deployment,
                set.ipc.root_path(),
                set.ipc.prefix()
            );
            print!("{}", set.graph.describe());
            println!(
                "iceoryx2 service names: dualcam/{}/<topic>",
                set.ipc.deployment
            );
            Ok(())
        }
        TopicCmd::Hz(h) => {
            let set = open_set(&h.run)?;
            let d = h.duration.map(Duration::from_secs_f64);
            let r = with_subscriber(&set, &h.name, Mode::Hz(d));
            set.info.tidy_after();
            r
        }
        TopicCmd::Echo(e) => {
            let set = open_set(&e.run)?;
            let r = with_subscriber(
                &set,
                &e.name,
                Mode::Echo(e.count, Duration::from_secs_f64(e.timeout), e.json),
            );
            set.info.tidy_after();
            r
        }
    }
}

#[derive(Debug, Clone, Copy)]
enum Mode {
    Hz(Option<Duration>),
    Echo(u64, Duration, bool),
}

fn with_subscriber(set: &Set, topic: &str, mode: Mode) -> anyhow::Result<()> {
    let Some(port) = set.ports.iter().find(|p| p.topic == topic) else {
        let known: Vec<&String> = set.graph.topics.keys().collect();
        bail!(
            "no topic {topic:?} in this set; its topics: {}",
            known
                .iter()
                .map(|s| s.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    };
    let node = NodeBuilder::new()
        .config(&set.ipc.config()?)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("joining the set's iceoryx2 world: {e:?}"))?;
    let json = matches!(mode, Mode::Echo(_, _, true));
    macro_rules! go {
        ($t:ty) => {
            go!($t, as_json::<$t>)
        };
        ($t:ty, $json:expr) => {{
            let sub: EventSubscriber<$t> =
                open_subscriber(&node, &set.ipc.deployment, topic, port.qos, None)
                    .with_context(|| format!("subscribing to {topic}"))?;
            let show: fn(&$t) -> String = if json { $json } else { describe::<$t> };
            listen(&node, &sub, mode, topic, show, &|| set.info.running())
        }};
    }
    match port.message.as_str() {
        "Frame" => go!(Frame, frame_json),
        "BlobList" => go!(BlobList),
        "PoseEstimate" => go!(PoseEstimate),
        "ControlCommand" => go!(ControlCommand),
        "ControllerState" => go!(ControllerState),
        "PlantState" => go!(PlantState),
        "Trigger" => go!(Trigger),
        "Heartbeat" => go!(Heartbeat),
        "Actuation" => go!(Actuation),
        "TransmitterControl" => go!(TransmitterControl),
        "TransmitterStatus" => go!(TransmitterStatus),
        "HeadState" => go!(HeadState),
        "HeadCommand" => go!(HeadCommand),
        "FcStatus" => go!(FcStatus),
        other => bail!("topic {topic} carries {other}, which dualcam topic cannot decode"),
    }
}

/// One line per message: a frame as its header and image statistics, anything else as its
/// fields.
fn describe<T: Debug + 'static>(m: &T) -> String {
    if let Some(f) = (m as &dyn std::any::Any).downcast_ref::<Frame>() {
        return frame_line(f);
    }
    format!("{m:?}")
}

/// A message as one JSON line (a NaN is written as null).
fn as_json<T: serde::Serialize>(m: &T) -> String {
    serde_json::to_string(m).unwrap_or_else(|e| format!("{{\"error\":{:?}}}", e.to_string()))
}

/// A frame as one JSON line: its header and trace, and the luma statistics, not its bytes.
fn frame_json(f: &Frame) -> String {
    let (lo, mean, hi) = luma(f);
    let h = dualcam_record::topics::FrameHeader::of(f, false);
    let mut v = serde_json::to_value(h).unwrap_or_default();
    v["luma"] = serde_json::json!({"min": lo, "mean": mean, "max": hi});
    v.to_string()
}

/// Min, mean and max luma of a YUYV frame (every second byte).
fn luma(f: &Frame) -> (u8, f64, u8) {
    let px = f.pixels();
    let (mut lo, mut hi, mut sum, mut n) = (u8::MAX, 0u8, 0u64, 0u64);
    for y in px.iter().step_by(2) {
        lo = lo.min(*y);
        hi = hi.max(*y);
        sum += u64::from(*y);
        n += 1;
    }
    if n == 0 {
        return (0, 0.0, 0);
    }
    (lo, sum as f64 / n as f64, hi)
}

fn frame_line(f: &Frame) -> String {
    let (lo, mean, hi) = luma(f);
    format!(
        "Frame {{ camera: {}, seq: {}, {}x{} stride {} len {} format {:#x}, luma min {} mean {:.1} max {}, capture_ns: {} }}",
        f.camera,
        f.trace.seq,
        f.width,
        f.height,
        f.stride,
        f.len,
        f.pixel_format,
        lo,
        mean,
        hi,
        f.trace.capture_ns
    )
}

/// Waits on the subscriber's event and counts (`hz`) or prints (`echo`) what comes, until
/// the mode's end or SIGINT/SIGTERM.
fn listen<T: Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    sub: &EventSubscriber<T>,
    mode: Mode,
    topic: &str,
    show: fn(&T) -> String,
    running: &dyn Fn() -> bool,
) -> anyhow::Result<()> {
    let start = Instant::now();
    let mut last_print = start;
    let mut stamps: Vec<Instant> = Vec::new();
    let mut echoed = 0u64;
    let mut last_message = start;
    loop {
        // a bounded wait, so a termination request and the end of the mode are seen
        let _ = sub
            .listener()
            .timed_wait(|_| {}, Duration::from_millis(100));
        let now = Instant::now();
        let mut stop = false;
        sub.drain(|m| {
            last_message = now;
            match mode {
                Mode::Hz(_) => stamps.push(Instant::now()),
                Mode::Echo(count, _, _) => {
                    if echoed < count {
                        println!("{}", show(m));
                        echoed += 1;
                    }
                    stop |= echoed >= count;
                }
            }
        });
        match mode {
            Mode::Hz(d) => {
                if now - last_print >= Duration::from_secs(1) {
                    println!("{}", rate_line(topic, &stamps));
                    last_print = now;
                }
                if d.is_some_and(|d| now - start >= d) {
                    println!("{}", rate_line(topic, &stamps));
                    return Ok(());
                }
            }
            Mode::Echo(_, timeout, _) => {
                if stop {
                    return Ok(());
                }
                if now - last_message >= timeout {
                    bail!(
                        "nothing on {topic} for {:.1} s (is its publisher running?)",
                        timeout.as_secs_f64()
                    );
                }
            }
        }
        if !running() {
            // the set ended under the observer: said once, not left to iceoryx2's warnings
            // about a world whose files are gone
            if let Mode::Hz(_) = mode {
                println!("{}", rate_line(topic, &stamps));
            }
            eprintln!("dualcam topic: the set stopped (its supervisor ended)");
            // the world's files are gone: dropping the port and the node would only warn so
            iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
            return Ok(());
        }
        if matches!(
            node.wait(Duration::ZERO),
            Err(iceoryx2::node::NodeWaitFailure::TerminationRequest)
        ) {
            if let Mode::Hz(_) = mode {
                println!("{}", rate_line(topic, &stamps));
            }
            return Ok(());
        }
    }
}

/// `ros2 topic hz`'s line: average rate, min and max period, their standard deviation, the
/// window.
fn rate_line(topic: &str, stamps: &[Instant]) -> String {
    let s = period_stats(stamps);
    match s {
        None => format!("{topic}: no messages yet"),
        Some(p) => format!(
            "{topic}: average rate {:.2} Hz  min {:.4} s  max {:.4} s  std dev {:.5} s  window {}",
            1.0 / p.mean,
            p.min,
            p.max,
            p.std,
            stamps.len()
        ),
    }
}

/// The periods between consecutive stamps, s.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Periods {
    mean: f64,
    min: f64,
    max: f64,
    std: f64,
}

fn period_stats(stamps: &[Instant]) -> Option<Periods> {
    let d: Vec<f64> = stamps
        .windows(2)
        .map(|w| (w[1] - w[0]).as_secs_f64())
        .collect();
    if d.is_empty() {
        return None;
    }
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    let var = d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / d.len() as f64;
    if mean.is_nan() || mean <= 0.0 {
        return None;
    }
    Some(Periods {
        mean,
        min: d.iter().copied().fold(f64::INFINITY, f64::min),
        max: d.iter().copied().fold(0.0, f64::max),
        std: var.sqrt(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn periods_are_the_gaps_between_stamps() {
        let t0 = Instant::now();
        let stamps: Vec<Instant> = [0u64, 100, 200, 400]
            .iter()
            .map(|ms| t0 + Duration::from_millis(*ms))
            .collect();
        let p = period_stats(&stamps).unwrap();
        assert!((p.mean - 0.4 / 3.0).abs() < 1e-9);
        assert!((p.min - 0.1).abs() < 1e-9 && (p.max - 0.2).abs() < 1e-9);
        assert!(p.std > 0.04 && p.std < 0.05, "{p:?}");
        assert_eq!(period_stats(&stamps[..1]), None);
    }

    #[test]
    fn a_frame_line_has_its_header_and_luma_not_its_bytes() {
        let mut f = Frame::boxed();
        f.camera = 1;
        f.width = 4;
        f.height = 1;
        f.stride = 8;
        f.len = 8;
        f.data[..8].copy_from_slice(&[10, 128, 20, 128, 30, 128, 40, 128]);
        let line = frame_line(&f);
        assert!(
            line.contains("4x1") && line.contains("min 10 mean 25.0 max 40"),
            "{line}"
        );
    }
}
