//! A two-process frame relay built on the actor harness: a source publishes 640×480 YUYV
//! frames at a fixed rate, a sink is woken by each frame's event, checks order and
//! completeness, and records the hop latency. It is the foundation's end-to-end check of the
//! harness (zero-copy loans, event wake-ups, deadlines, heartbeats, clean shutdown) and the
//! main job until the full service set exists.

use std::time::Duration;

use anyhow::Context;
use dualcam_ipc::{
    CameraId, FRAME_HEIGHT, FRAME_MAX_BYTES, FRAME_WIDTH, Frame, PIXEL_FORMAT_YUYV, Trace, names,
};
use dualcam_runtime::latency::Percentiles;
use dualcam_runtime::{Actor, ActorSpec, Exit, Flow, IpcArgs, Qos, RtArgs, Wake, now_ns};
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// Arguments of the source.
#[derive(Debug, clap::Parser)]
#[command(
    name = "dualcam-relay-source",
    about = "Publishes 640x480 YUYV frames at a fixed rate"
)]
pub struct SourceArgs {
    #[command(flatten)]
    pub ipc: IpcArgs,
    #[command(flatten)]
    pub rt: RtArgs,
    /// Frames per second (1..=1000).
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub rate: u32,
    /// Stop after this many frames (0: until SIGTERM).
    #[arg(long, default_value_t = 0)]
    pub frames: u64,
}

/// Fills a YUYV frame with a pattern that moves with `seq` (so each frame's bytes differ).
/// Writes every byte of `data`: the contract of an in-place send.
pub fn fill_pattern(data: &mut [u8; FRAME_MAX_BYTES], seq: u64) {
    let shift = (seq % 256) as u8;
    for (row, line) in data
        .chunks_exact_mut((FRAME_WIDTH * 2) as usize)
        .enumerate()
    {
        let y = (row as u8).wrapping_add(shift);
        for px in line.chunks_exact_mut(4) {
            px[0] = y;
            px[1] = 128;
            px[2] = y.wrapping_add(1);
            px[3] = 128;
        }
    }
}

/// Publishes frames at `args.rate` until SIGTERM or `args.frames`.
pub fn run_source(args: SourceArgs) -> anyhow::Result<()> {
    let mut actor = Actor::new(
        ActorSpec::new("relay-source", "relay-source"),
        &args.ipc,
        &args.rt,
    )
    .context("starting the relay source")?;
    let out = actor
        .publisher::<Frame>(names::RELAY_FRAMES, Qos::STREAM)
        .context("opening the relay frame service")?;
    let period = Duration::from_secs_f64(1.0 / f64::from(args.rate));
    let mut seq = 0u64;
    let limit = args.frames;
    let mut error = None;
    let exit = actor.run(&[], Some(period), |ctx, wake| {
        if wake != Wake::Tick {
            return Flow::Continue;
        }
        let capture = ctx.tick_due_ns;
        // SAFETY: every field is written below, `data` entirely by fill_pattern.
        let sent = unsafe {
            out.send_in_place(|slot| {
                let p = slot.as_mut_ptr();
                let data = &mut *std::ptr::addr_of_mut!((*p).data);
                fill_pattern(data, seq);
                std::ptr::addr_of_mut!((*p).camera).write(CameraId::Ground as u8);
                std::ptr::addr_of_mut!((*p).pixel_format).write(PIXEL_FORMAT_YUYV);
                std::ptr::addr_of_mut!((*p).width).write(FRAME_WIDTH);
                std::ptr::addr_of_mut!((*p).height).write(FRAME_HEIGHT);
                std::ptr::addr_of_mut!((*p).stride).write(FRAME_WIDTH * 2);
                std::ptr::addr_of_mut!((*p).len).write(FRAME_MAX_BYTES as u32);
                std::ptr::addr_of_mut!((*p).sim_time_ns).write(0);
                let mut trace = Trace::new(seq, capture);
                trace.publish_ns = now_ns();
                std::ptr::addr_of_mut!((*p).trace).write(trace);
            })
        };
        match sent {
            Ok(()) => {
                ctx.produced += 1;
                seq += 1;
            }
            Err(e) => {
                error = Some(e);
                return Flow::Stop;
            }
        }
        if limit > 0 && seq >= limit {
            Flow::Stop
        } else {
            Flow::Continue
        }
    })?;
    if let Some(e) = error {
        return Err(e).context("publishing a frame");
    }
    tracing::info!(?exit, frames = seq, "relay source done");
    Ok(())
}

/// Arguments of the sink.
#[derive(Debug, clap::Parser)]
#[command(
    name = "dualcam-relay-sink",
    about = "Receives relay frames and reports order and latency"
)]
pub struct SinkArgs {
    #[command(flatten)]
    pub ipc: IpcArgs,
    #[command(flatten)]
    pub rt: RtArgs,
    /// Stop after this many frames (0: until SIGTERM).
    #[arg(long, default_value_t = 0)]
    pub frames: u64,
    /// Expected frame rate, for the input deadline (three periods).
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub rate: u32,
}

/// What the sink saw, printed as one JSON line when it ends.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct SinkSummary {
    /// Frames received.
    pub received: u64,
    /// Sequence number of the first frame.
    pub first_seq: Option<u64>,
    /// Sequence number of the last frame.
    pub last_seq: Option<u64>,
    /// Frames skipped (a gap in the sequence).
    pub missing: u64,
    /// Frames seen twice or out of order.
    pub duplicated_or_reordered: u64,
    /// Frames whose payload did not match the pattern of their sequence number.
    pub corrupt: u64,
    /// Input deadlines missed (no frame for three periods).
    pub deadline_misses: u64,
    /// Publish → receive latency percentiles, µs.
    pub hop_us: Percentiles,
    /// Capture (trigger) → receive latency percentiles, µs.
    pub capture_to_receive_us: Percentiles,
    /// How the sink ended.
    pub exit: String,
}

/// Receives frames until SIGTERM or `args.frames`, then prints the summary.
pub fn run_sink(args: SinkArgs) -> anyhow::Result<SinkSummary> {
    let mut actor = Actor::new(
        ActorSpec::new("relay-sink", "relay-sink"),
        &args.ipc,
        &args.rt,
    )
    .context("starting the relay sink")?;
    let deadline = Duration::from_secs_f64(3.0 / f64::from(args.rate));
    let input = actor
        .subscriber::<Frame>(names::RELAY_FRAMES, Qos::STREAM, Some(deadline))
        .context("opening the relay frame service")?;
    let mut hop = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
    let mut c2r = hop.clone();
    let mut s = SinkSummary::default();
    let limit = args.frames;
    let exit = actor.run(&[&input], None, |ctx, wake| {
        if wake != Wake::Input(0) {
            return Flow::Continue;
        }
        input.drain(|frame| {
            let now = now_ns();
            let seq = frame.trace.seq;
            match s.last_seq {
                None => s.first_seq = Some(seq),
                Some(last) if seq == last + 1 => {}
                Some(last) if seq > last => s.missing += seq - last - 1,
                Some(_) => s.duplicated_or_reordered += 1,
            }
            if s.last_seq.is_none_or(|l| seq > l) {
                s.last_seq = Some(seq);
            }
            let expect = (seq % 256) as u8;
            let px = frame.pixels();
            if px.len() != FRAME_MAX_BYTES
                || px[0] != expect
                || px[FRAME_MAX_BYTES - 4] != expect.wrapping_add((FRAME_HEIGHT - 1) as u8)
            {
                s.corrupt += 1;
            }
            if let Some(d) = dualcam_ipc::stage(frame.trace.publish_ns, now) {
                let _ = hop.record(d.max(1));
            }
            if let Some(d) = dualcam_ipc::stage(frame.trace.capture_ns, now) {
                let _ = c2r.record(d.max(1));
            }
            s.received += 1;
            ctx.produced += 1;
        });
        if limit > 0 && s.received >= limit {
            Flow::Stop
        } else {
            Flow::Continue
        }
    })?;
    s.deadline_misses = actor.ctx.deadline_misses;
    s.hop_us = Percentiles::of(&hop);
    s.capture_to_receive_us = Percentiles::of(&c2r);
    s.exit = match exit {
        Exit::Terminated => "terminated",
        Exit::Stopped => "completed",
    }
    .into();
    Ok(s)
}
