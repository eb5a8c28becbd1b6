//! The tracker process: one camera's frames in, its `BlobList`s out.
//!
//! Each frame is tracked in place in shared memory (no copy). A frame that cannot be tracked
//! (wrong pixel format, size, stride or length: a peer's bug or garbage) still yields a blob
//! list, empty, so the estimator's pairing goes on; it is counted as dropped and logged
//! once per hundred. A frame of the other camera is ignored and counted the same way.

use std::path::PathBuf;
use std::time::Duration;

use dualcam_ipc::{Blob, BlobList, CameraId, Frame, MAX_BLOBS, names};
use dualcam_runtime::args::finite_in;
use dualcam_runtime::latency::{StageTimer, StageTimes};
use dualcam_runtime::{ActorSpec, CameraArg, Event, Exit, Flow, LoopCtx, Qos, Service, now_ns};
use serde::Serialize;

use crate::cmvision::{FrameError, Tracker, TrackerConfig};
use crate::table::ColorTable;
use dualcam_model::rig::RigArg;

/// Arguments of `dualcam-tracker`.
#[derive(Debug, Clone, clap::Args)]
pub struct TrackerArgs {
    /// Which camera's frames to track.
    #[arg(long, value_enum)]
    pub camera: CameraArg,
    /// The rig: its blobs are matched to the table's classes by colour name.
    #[command(flatten)]
    pub rig: RigArg,
    /// The colour table file (see `dualcam colortable`).
    #[arg(long, env = "DUALCAM_COLOR_TABLE")]
    pub table: PathBuf,
    /// Blobs kept per colour class.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=MAX_BLOBS as i64))]
    pub max_per_class: u8,
    /// Shape tolerance of the ellipse test (0 disables the shape tests), below 1.
    #[arg(long, default_value_t = 0.10, value_parser = finite_in(0.0, 0.99))]
    pub shape_tolerance: f64,
    /// Frame rate expected, for the input deadline (three periods).
    #[arg(long, default_value_t = 30.0, value_parser = finite_in(1.0, 1000.0))]
    pub rate: f64,
}

impl TrackerArgs {
    fn camera(&self) -> CameraId {
        self.camera.into()
    }
}

/// What the tracker did, printed as one JSON line at the end.
#[derive(Debug, Default, Serialize)]
pub struct TrackerSummary {
    pub camera: String,
    pub frames: u64,
    pub refused: u64,
    pub blobs: u64,
    pub track_us_max: f64,
    /// Wake: from the frame's publish to the start of tracking; compute: to the blobs'
    /// publish.
    pub times: StageTimes,
}

dualcam_runtime::ports! {
    /// The tracker's ports.
    pub struct TrackerPorts(a: TrackerArgs) {
        inputs TrackerInput {
            /// The camera's frames; a gap of three frame periods is a miss.
            Frames => frames: Frame = names::frames(a.camera()), Qos::FRAMES,
                deadline Duration::from_secs_f64(3.0 / a.rate);
        }
        outputs {
            /// The blobs of every frame (an empty list for a refused one).
            blobs: BlobList = names::blobs(a.camera()), Qos::STREAM;
        }
    }
}

/// The tracker's state between frames.
pub struct TrackerService {
    camera: CameraId,
    lister: Lister,
    timer: StageTimer,
    s: TrackerSummary,
}

/// Why a frame could not be tracked ([`Lister::fill`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameRefused {
    #[error("a frame of camera {camera} on {topic}'s topic")]
    OtherCamera { camera: u8, topic: &'static str },
    #[error(transparent)]
    Frame(#[from] FrameError),
}

/// The pure part of a tracker: a table matched to a rig's blobs, frames to blob lists.
pub struct Lister {
    camera: CameraId,
    /// Per class of the table, its blob's wire index (by name), `None` for a class the rig
    /// does not use.
    wire: Vec<Option<u8>>,
    tracker: Tracker,
}

impl Lister {
    /// The tracker of `camera` for `table` (named `table_name` in errors) and `rig`: the
    /// table's classes matched to the rig's blobs by colour name, the rest left out.
    pub fn new(
        camera: CameraId,
        table: ColorTable,
        table_name: &str,
        rig: &dualcam_model::rig::RigFile,
        cfg: TrackerConfig,
    ) -> anyhow::Result<Self> {
        let matched = |t: &ColorTable| {
            t.layout_classes(&rig.rig.layout).map_err(|e| {
                anyhow::anyhow!("colour table {table_name} and rig {}: {e}", rig.source)
            })
        };
        matched(&table)?;
        // the rig's colours only: a class it does not use would take blob slots
        let table = table.only(|name| rig.rig.layout.by_name(name).is_some());
        let wire = matched(&table)?;
        Ok(Self {
            camera,
            wire,
            tracker: Tracker::new(table, cfg),
        })
    }

    /// The blob list of one frame (`list` carries its trace, time and head angles and is
    /// filled in); an error says why the frame cannot be tracked (the list stays empty).
    pub fn fill(&mut self, f: &Frame, list: &mut BlobList) -> Result<(), FrameRefused> {
        list.count = 0;
        let bytes = &f.data[..(f.len as usize).min(f.data.len())];
        if f.camera != self.camera as u8 {
            return Err(FrameRefused::OtherCamera {
                camera: f.camera,
                topic: self.camera.as_str(),
            });
        }
        Tracker::check_frame(f.pixel_format, f.width, f.height, f.stride, bytes.len())?;
        Ok(self.fill_bytes(bytes, f.width, f.height, f.stride, list)?)
    }

    /// [`Self::fill`] for the bytes of a YUYV frame.
    pub fn fill_bytes(
        &mut self,
        bytes: &[u8],
        width: u32,
        height: u32,
        stride: u32,
        list: &mut BlobList,
    ) -> Result<(), FrameError> {
        list.count = 0;
        let regions = self.tracker.track(bytes, width, height, stride)?;
        let mut n = 0;
        for r in regions {
            let Some(Some(class)) = self.wire.get(usize::from(r.class)) else {
                continue;
            };
            if n == MAX_BLOBS {
                break;
            }
            list.blobs[n] = Blob {
                class: *class,
                ..r.to_blob()
            };
            n += 1;
        }
        list.count = n as u8;
        Ok(())
    }
}

impl Service for TrackerService {
    const BINARY: &'static str = "dualcam-tracker";
    const ABOUT: &'static str = "Tracks colour blobs in one camera's YUYV frames";
    type Ports = TrackerPorts;
    type Summary = TrackerSummary;

    fn spec(a: &TrackerArgs) -> ActorSpec {
        ActorSpec::new("tracker", &format!("tracker@{}", a.camera().as_str()))
    }

    fn check(a: &TrackerArgs) -> anyhow::Result<()> {
        Self::lister(a).map(|_| ())
    }

    fn start(a: &TrackerArgs) -> anyhow::Result<Self> {
        Ok(Self {
            camera: a.camera(),
            lister: Self::lister(a)?,
            timer: StageTimer::default(),
            s: TrackerSummary {
                camera: a.camera().as_str().into(),
                ..TrackerSummary::default()
            },
        })
    }

    fn handle(
        &mut self,
        event: Event<TrackerInput>,
        ports: &TrackerPorts,
        ctx: &mut LoopCtx,
    ) -> anyhow::Result<Flow> {
        if event != Event::Input(TrackerInput::Frames) {
            return Ok(Flow::Continue);
        }
        if dualcam_runtime::standby::muted() {
            // a warm standby: a tracker keeps no state between frames, so it only keeps its
            // queue empty until it is promoted
            ports.frames.drain(|_| {});
            return Ok(Flow::Continue);
        }
        let mut sent = Ok(());
        ports.frames.drain(|f| {
            if sent.is_ok() {
                sent = self.track(f, ports, ctx);
            }
        });
        sent?;
        Ok(Flow::Continue)
    }

    fn finish(self, _: Exit, _: &TrackerPorts, _: &LoopCtx) -> anyhow::Result<TrackerSummary> {
        Ok(TrackerSummary {
            times: self.timer.times(),
            ..self.s
        })
    }
}

impl TrackerService {
    /// The table of `a`, read and matched to the rig's blobs.
    fn lister(a: &TrackerArgs) -> anyhow::Result<Lister> {
        if !a.table.exists() {
            anyhow::bail!(
                "colour table {} does not exist: make it from your cameras' footage with `dualcam colortable --labels LABELS.toml --out {}` (docs/hardware.md: Real cameras)",
                a.table.display(),
                a.table.display()
            );
        }
        let table = ColorTable::load(&a.table).map_err(|e| anyhow::anyhow!("colour table {e}"))?;
        Lister::new(
            a.camera(),
            table,
            &a.table.display().to_string(),
            &a.rig.get(),
            TrackerConfig {
                max_per_class: usize::from(a.max_per_class),
                shape_tolerance: a.shape_tolerance,
                ..TrackerConfig::default()
            },
        )
    }

    /// Tracks one frame in place and publishes its blobs; a frame that cannot be tracked
    /// gives an empty list and is counted as refused.
    fn track(&mut self, f: &Frame, ports: &TrackerPorts, ctx: &mut LoopCtx) -> anyhow::Result<()> {
        let t0 = now_ns();
        let camera = self.camera;
        let mut list = BlobList {
            camera: camera as u8,
            count: 0,
            trace: f.trace,
            sim_time_ns: f.sim_time_ns,
            head: f.head,
            blobs: [Blob::default(); MAX_BLOBS],
        };
        let result = self.lister.fill(f, &mut list);
        if let Err(e) = result {
            self.s.refused += 1;
            ctx.dropped += 1;
            if self.s.refused % 100 == 1 {
                tracing::warn!(
                    seq = f.trace.seq,
                    refused = self.s.refused,
                    "frame refused: {e}"
                );
            }
        }
        list.trace.tracked_ns = now_ns();
        ports.blobs.send_copy(list)?;
        self.s.frames += 1;
        self.s.blobs += u64::from(list.count);
        ctx.produced += 1;
        let t1 = now_ns();
        self.timer.record(f.trace.publish_ns, t0, t1);
        self.s.track_us_max = self.s.track_us_max.max((t1 - t0) as f64 / 1e3);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualcam_ipc::PIXEL_FORMAT_YUYV;
    use dualcam_model::rig::RigFile;

    fn lister(camera: CameraId) -> Lister {
        let text = include_str!("../../../deploy/colors/sim.txt");
        let table = ColorTable::parse(text, "sim").unwrap();
        Lister::new(
            camera,
            table,
            "sim",
            &RigFile::default(),
            TrackerConfig::default(),
        )
        .unwrap()
    }

    #[test]
    fn a_frame_is_refused_by_its_cause_and_the_list_stays_empty() {
        let mut l = lister(CameraId::Ground);
        let mut f = Frame::boxed();
        f.camera = CameraId::Onboard as u8;
        f.pixel_format = PIXEL_FORMAT_YUYV;
        (f.width, f.height, f.stride) = (64, 48, 128);
        f.len = 128 * 48;
        let mut list = BlobList {
            count: 3,
            ..BlobList::default()
        };
        assert_eq!(
            l.fill(&f, &mut list),
            Err(FrameRefused::OtherCamera {
                camera: CameraId::Onboard as u8,
                topic: "ground"
            })
        );
        assert_eq!(list.count, 0);
        f.camera = CameraId::Ground as u8;
        f.len = 128 * 47;
        assert_eq!(
            l.fill(&f, &mut list),
            Err(FrameRefused::Frame(FrameError::Length {
                len: 128 * 47,
                need: 128 * 48
            }))
        );
        f.len = 128 * 48;
        assert_eq!(l.fill(&f, &mut list), Ok(()));
    }
}
