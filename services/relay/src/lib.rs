//! A two-process frame relay built on the actor harness: a source publishes 640×480 YUYV
//! frames at a fixed rate, a sink is woken by each frame's event, checks order and
//! completeness, and records the hop latency. It is the foundation's end-to-end check of the
//! harness (zero-copy loans, event wake-ups, deadlines, heartbeats, clean shutdown) and the
//! main job until the full service set exists.

use std::time::Duration;

use dualcam_ipc::{
    CameraId, FRAME_HEIGHT, FRAME_MAX_BYTES, FRAME_WIDTH, Frame, FrameHeader, Trace, names,
};
use dualcam_runtime::latency::Percentiles;
use dualcam_runtime::{ActorSpec, Event, Exit, Flow, LoopCtx, Qos, Service, now_ns};
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// Arguments of the source.
#[derive(Debug, Clone, clap::Args)]
pub struct SourceArgs {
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

dualcam_runtime::ports! {
    /// The source's ports.
    pub struct SourcePorts(a: SourceArgs) {
        inputs SourceInput {}
        outputs {
            /// The frames.
            frames: Frame = names::RELAY_FRAMES, Qos::STREAM;
        }
    }
}

/// What the source did.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct SourceSummary {
    /// Frames published.
    pub published: u64,
}

/// The source: publishes frames at `--rate` until SIGTERM or `--frames`.
pub struct Source {
    period: Duration,
    limit: u64,
    seq: u64,
}

impl Service for Source {
    const BINARY: &'static str = "dualcam-relay-source";
    const ABOUT: &'static str = "Publishes 640x480 YUYV frames at a fixed rate";
    type Ports = SourcePorts;
    type Summary = SourceSummary;

    fn spec(_: &SourceArgs) -> ActorSpec {
        ActorSpec::new("relay-source", "relay-source")
    }

    fn start(a: &SourceArgs) -> anyhow::Result<Self> {
        Ok(Self {
            period: Duration::from_secs_f64(1.0 / f64::from(a.rate)),
            limit: a.frames,
            seq: 0,
        })
    }

    fn tick(&self) -> Option<Duration> {
        Some(self.period)
    }

    fn handle(
        &mut self,
        event: Event<SourceInput>,
        ports: &SourcePorts,
        ctx: &mut LoopCtx,
    ) -> anyhow::Result<Flow> {
        if event != Event::Tick {
            return Ok(Flow::Continue);
        }
        let capture = ctx.tick_due_ns;
        let seq = self.seq;
        // SAFETY: every field is written below, `data` entirely by fill_pattern.
        unsafe {
            ports.frames.send_in_place(|slot| {
                let data = &mut *Frame::pixels_of(slot);
                fill_pattern(data, seq);
                let mut trace = Trace::new(seq, capture);
                trace.publish_ns = now_ns();
                FrameHeader::yuyv(CameraId::Ground, FRAME_WIDTH, FRAME_HEIGHT, trace).write(slot);
            })?
        };
        ctx.produced += 1;
        self.seq += 1;
        Ok(if self.limit > 0 && self.seq >= self.limit {
            Flow::Stop
        } else {
            Flow::Continue
        })
    }

    fn finish(self, _: Exit, _: &SourcePorts, _: &LoopCtx) -> anyhow::Result<SourceSummary> {
        Ok(SourceSummary {
            published: self.seq,
        })
    }
}

/// Arguments of the sink.
#[derive(Debug, Clone, clap::Args)]
pub struct SinkArgs {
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
}

dualcam_runtime::ports! {
    /// The sink's ports.
    pub struct SinkPorts(a: SinkArgs) {
        inputs SinkInput {
            /// The frames; a gap of three periods is a miss.
            Frames => frames: Frame = names::RELAY_FRAMES, Qos::STREAM,
                deadline Duration::from_secs_f64(3.0 / f64::from(a.rate));
        }
        outputs {}
    }
}

/// The sink: receives frames until SIGTERM or `--frames`, then prints the summary.
pub struct Sink {
    limit: u64,
    hop: Histogram<u64>,
    c2r: Histogram<u64>,
    s: SinkSummary,
}

impl Service for Sink {
    const BINARY: &'static str = "dualcam-relay-sink";
    const ABOUT: &'static str = "Receives relay frames and reports order and latency";
    type Ports = SinkPorts;
    type Summary = SinkSummary;

    fn spec(_: &SinkArgs) -> ActorSpec {
        ActorSpec::new("relay-sink", "relay-sink")
    }

    fn start(a: &SinkArgs) -> anyhow::Result<Self> {
        let hop = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
        Ok(Self {
            limit: a.frames,
            c2r: hop.clone(),
            hop,
            s: SinkSummary::default(),
        })
    }

    fn handle(
        &mut self,
        event: Event<SinkInput>,
        ports: &SinkPorts,
        ctx: &mut LoopCtx,
    ) -> anyhow::Result<Flow> {
        if event != Event::Input(SinkInput::Frames) {
            return Ok(Flow::Continue);
        }
        let (s, hop, c2r) = (&mut self.s, &mut self.hop, &mut self.c2r);
        ports.frames.drain(|frame| {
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
        Ok(if self.limit > 0 && self.s.received >= self.limit {
            Flow::Stop
        } else {
            Flow::Continue
        })
    }

    fn exit_label(&self, exit: Exit) -> &'static str {
        match exit {
            Exit::Terminated => "terminated",
            Exit::Stopped => "completed",
        }
    }

    fn finish(self, _: Exit, _: &SinkPorts, ctx: &LoopCtx) -> anyhow::Result<SinkSummary> {
        Ok(SinkSummary {
            deadline_misses: ctx.deadline_misses,
            hop_us: Percentiles::of(&self.hop),
            capture_to_receive_us: Percentiles::of(&self.c2r),
            ..self.s
        })
    }
}
