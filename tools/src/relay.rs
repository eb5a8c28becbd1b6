//! `dualcam relay`: starts the frame-relay source and sink as two processes on an isolated
//! iceoryx2 deployment, lets them run, stops them, and prints what the sink measured.

use std::io::Read;
use std::process::{Command, Stdio};
use std::time::Duration;

use anyhow::{Context, bail};
use dualcam_relay::SinkSummary;
use dualcam_runtime::child::ChildGuard;
use dualcam_runtime::cleanup;

use dualcam_bench::util::{isolated_ipc, sibling_binary};

/// Arguments of `dualcam relay`.
#[derive(Debug, clap::Args)]
pub struct RelayArgs {
    /// Frames to relay.
    #[arg(long, default_value_t = 300, value_parser = clap::value_parser!(u64).range(1..))]
    pub frames: u64,
    /// Frames per second.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub rate: u32,
    /// Core for both processes (same-core hops are the cheapest on this kind of VM).
    #[arg(long)]
    pub core: Option<usize>,
    /// SCHED_FIFO priority for both processes (1..=99).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=99))]
    pub priority: Option<u8>,
}

pub fn run(a: RelayArgs) -> anyhow::Result<()> {
    let ipc = isolated_ipc("relay");
    let rt = dualcam_runtime::RtArgs {
        core: a.core,
        priority: a.priority,
    };
    rt.validate()?;
    let sink_bin = sibling_binary("dualcam-relay-sink")?;
    let source_bin = sibling_binary("dualcam-relay-source")?;
    let common: Vec<String> = ipc
        .to_args()
        .into_iter()
        .chain(rt.to_args())
        .chain(["--rate".into(), a.rate.to_string()])
        .collect();

    println!(
        "relay: {} frames of 640x480 YUYV at {} Hz, deployment {} (prefix {}, root {})",
        a.frames,
        a.rate,
        ipc.deployment,
        ipc.prefix(),
        ipc.root_path()
    );
    let mut sink = ChildGuard::spawn(
        "relay sink",
        Command::new(&sink_bin)
            .args(&common)
            .args(["--frames", &a.frames.to_string()])
            .stdout(Stdio::piped()),
    )?;
    // take the pipe now: reaping the child drops its handles
    let mut sink_out = sink.inner().and_then(|c| c.stdout.take());
    let mut source = ChildGuard::spawn("relay source", Command::new(&source_bin).args(&common))?;

    let expected = Duration::from_secs_f64(a.frames as f64 / f64::from(a.rate));
    let status = sink.wait_timeout(expected + Duration::from_secs(10));
    let source_status = source.stop(Duration::from_secs(3));
    let Some(status) = status else {
        sink.stop(Duration::from_secs(2));
        cleanup::remove_deployment_files(&ipc);
        bail!("the relay sink did not finish {} frames in time", a.frames);
    };
    let mut out = String::new();
    if let Some(stdout) = sink_out.as_mut() {
        stdout.read_to_string(&mut out).ok();
    }
    let left = cleanup::remove_deployment_files(&ipc);
    if !status.success() {
        bail!("the relay sink failed ({status})");
    }
    if let Some((s, killed)) = source_status
        && (killed || !s.success())
    {
        bail!("the relay source did not end cleanly on SIGTERM ({s}, killed: {killed})");
    }
    let summary: SinkSummary = serde_json::from_str(out.trim())
        .with_context(|| format!("reading the sink's summary {out:?}"))?;
    println!(
        "received {} frames (seq {}..={}), missing {}, duplicated/reordered {}, corrupt {}, deadline misses {}",
        summary.received,
        summary.first_seq.unwrap_or(0),
        summary.last_seq.unwrap_or(0),
        summary.missing,
        summary.duplicated_or_reordered,
        summary.corrupt,
        summary.deadline_misses
    );
    println!(
        "publish -> receive   p50 {:>8.1} us   p99 {:>8.1} us   max {:>8.1} us",
        summary.hop_us.p50, summary.hop_us.p99, summary.hop_us.max
    );
    println!(
        "trigger -> receive   p50 {:>8.1} us   p99 {:>8.1} us   max {:>8.1} us",
        summary.capture_to_receive_us.p50,
        summary.capture_to_receive_us.p99,
        summary.capture_to_receive_us.max
    );
    println!(
        "cleaned up: {} shared-memory files (the per-prefix management segment), {} root files",
        left.removed_shm.len(),
        left.removed_root.len()
    );
    Ok(())
}
