//! The tracker process: one camera's frames in, its `BlobList`s out.
//!
//! Each frame is tracked in place in shared memory (no copy). A frame that cannot be tracked
//! (wrong pixel format, size, stride or length: a peer's bug or garbage) still yields a blob
//! list, empty, so the estimator's pairing goes on; it is counted as dropped and logged
//! once per hundred. A frame of the other camera is ignored and counted the same way.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use dualcam_ipc::{Blob, BlobList, CameraId, Frame, MAX_BLOBS, names};
use dualcam_runtime::{
    Actor, ActorSpec, CameraArg, Exit, Flow, IpcArgs, Qos, RtArgs, Wake, now_ns,
};
use serde::Serialize;

use crate::cmvision::{Tracker, TrackerConfig};
use crate::table::ColorTable;

/// Arguments of `dualcam-tracker`.
#[derive(Debug, clap::Parser)]
#[command(
    name = "dualcam-tracker",
    about = "Tracks colour blobs in one camera's YUYV frames"
)]
pub struct TrackerArgs {
    #[command(flatten)]
    pub ipc: IpcArgs,
    #[command(flatten)]
    pub rt: RtArgs,
    /// Which camera's frames to track.
    #[arg(long, value_enum)]
    pub camera: CameraArg,
    /// The colour table file (see `dualcam colortable`).
    #[arg(long, env = "DUALCAM_COLOR_TABLE")]
    pub table: PathBuf,
    /// Blobs kept per colour class.
    #[arg(long, default_value_t = 1)]
    pub max_per_class: usize,
    /// Shape tolerance of the ellipse test (0 disables the shape tests).
    #[arg(long, default_value_t = 0.10)]
    pub shape_tolerance: f64,
    /// Frame rate expected, for the input deadline (three periods).
    #[arg(long, default_value_t = 30.0)]
    pub rate: f64,
}

/// What the tracker did, printed as one JSON line at the end.
#[derive(Debug, Default, Serialize)]
pub struct TrackerSummary {
    pub camera: String,
    pub exit: String,
    pub frames: u64,
    pub refused: u64,
    pub blobs: u64,
    pub track_us_max: f64,
    /// Wake: from the frame's publish to the start of tracking; compute: to the blobs'
    /// publish.
    pub times: dualcam_runtime::latency::StageTimes,
}

/// Runs the tracker until SIGTERM.
pub fn run(a: TrackerArgs) -> anyhow::Result<TrackerSummary> {
    let camera: CameraId = a.camera.into();
    let table = ColorTable::load(&a.table).map_err(|e| anyhow::anyhow!("colour table {e}"))?;
    table
        .check_blob_layout()
        .map_err(|e| anyhow::anyhow!("colour table {}: {e}", a.table.display()))?;
    if !(a.shape_tolerance.is_finite() && (0.0..1.0).contains(&a.shape_tolerance)) {
        anyhow::bail!("--shape-tolerance {}: must be in [0, 1)", a.shape_tolerance);
    }
    if !(a.rate.is_finite() && (1.0..=1000.0).contains(&a.rate)) {
        anyhow::bail!("--rate {}: must be between 1 and 1000", a.rate);
    }
    if a.max_per_class == 0 || a.max_per_class > MAX_BLOBS {
        anyhow::bail!(
            "--max-per-class {}: must be 1..={MAX_BLOBS}",
            a.max_per_class
        );
    }
    let mut tracker = Tracker::new(
        table,
        TrackerConfig {
            max_per_class: a.max_per_class,
            shape_tolerance: a.shape_tolerance,
            ..TrackerConfig::default()
        },
    );
    let instance = format!("tracker@{}", camera.as_str());
    let mut actor = Actor::new(ActorSpec::new("tracker", &instance), &a.ipc, &a.rt)
        .context("starting the tracker")?;
    let deadline = Duration::from_secs_f64(3.0 / a.rate);
    let frames = actor.subscriber::<Frame>(names::frames(camera), Qos::FRAMES, Some(deadline))?;
    let out = actor.publisher::<BlobList>(names::blobs(camera), Qos::STREAM)?;
    let mut s = TrackerSummary {
        camera: camera.as_str().into(),
        ..TrackerSummary::default()
    };
    let mut error = None;
    let mut timer = dualcam_runtime::latency::StageTimer::default();
    let exit = actor.run(&[&frames], None, |ctx, wake| {
        if wake != Wake::Input(0) {
            return Flow::Continue;
        }
        frames.drain(|f| {
            let t0 = now_ns();
            let mut list = BlobList {
                camera: camera as u8,
                count: 0,
                trace: f.trace,
                sim_time_ns: f.sim_time_ns,
                blobs: [Blob::default(); MAX_BLOBS],
            };
            let bytes = &f.data[..(f.len as usize).min(f.data.len())];
            let result = if f.camera != camera as u8 {
                Err(format!(
                    "a frame of camera {} on {}'s topic",
                    f.camera,
                    camera.as_str()
                ))
            } else {
                Tracker::check_frame(f.pixel_format, f.width, f.height, f.stride, bytes.len())
                    .map_err(|e| e.to_string())
                    .and_then(|()| {
                        tracker
                            .track(bytes, f.width, f.height, f.stride)
                            .map_err(|e| e.to_string())
                    })
                    .map(|regions| {
                        for (slot, r) in list.blobs.iter_mut().zip(regions) {
                            *slot = r.to_blob();
                        }
                        list.count = regions.len().min(MAX_BLOBS) as u8;
                    })
            };
            if let Err(e) = result {
                s.refused += 1;
                ctx.dropped += 1;
                if s.refused % 100 == 1 {
                    tracing::warn!(seq = f.trace.seq, refused = s.refused, "frame refused: {e}");
                }
            }
            list.trace.tracked_ns = now_ns();
            if let Err(e) = out.send_copy(list) {
                error = Some(e);
            }
            s.frames += 1;
            s.blobs += u64::from(list.count);
            ctx.produced += 1;
            let t1 = now_ns();
            timer.record(f.trace.publish_ns, t0, t1);
            s.track_us_max = s.track_us_max.max((t1 - t0) as f64 / 1e3);
        });
        if error.is_some() {
            Flow::Stop
        } else {
            Flow::Continue
        }
    })?;
    if let Some(e) = error {
        return Err(anyhow::Error::from(e).context("publishing blobs"));
    }
    s.exit = match exit {
        Exit::Terminated => "terminated".into(),
        Exit::Stopped => "stopped".into(),
    };
    s.times = timer.times();
    Ok(s)
}
