//! The camera process: one camera, one source, frames published zero-copy with their
//! capture stamp.
//!
//! - `--source sim --trigger plant` (the live set): woken by each `trigger` the plant
//!   publishes, renders the truth of that instant straight into a loaned sample; both cameras
//!   take the seq and capture stamp of the trigger, so their frames pair exactly.
//! - `--source sim --trigger internal`: its own clock at `--rate`, a fixed `--pose` (for
//!   trying a camera and a tracker without a plant).
//! - `--source v4l2:/dev/videoN` and `--source file:PATH`: read at the source's rate.

use std::time::Duration;

use anyhow::{Context, bail};
use dualcam_ipc::{FRAME_MAX_BYTES, Frame, PIXEL_FORMAT_YUYV, Trace, Trigger, names};
use dualcam_runtime::{
    Actor, ActorSpec, CameraArg, EventPublisher, Exit, Flow, IpcArgs, Qos, RtArgs, Wake, now_ns,
};
use serde::Serialize;

use crate::model::{CameraId, Rig, body_pose};
use crate::render::{RenderConfig, Renderer};
use crate::source::{Capture, SourceSpec};

/// What drives a simulated camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TriggerArg {
    /// The plant's `trigger` topic.
    Plant,
    /// Its own clock at --rate, with a fixed --pose.
    Internal,
}

/// Arguments of `dualcam-camera`.
#[derive(Debug, clap::Parser)]
#[command(
    name = "dualcam-camera",
    about = "One camera: simulated, V4L2 or file; publishes YUYV frames"
)]
pub struct CameraArgs {
    #[command(flatten)]
    pub ipc: IpcArgs,
    #[command(flatten)]
    pub rt: RtArgs,
    /// Which camera this is.
    #[arg(long, value_enum)]
    pub camera: CameraArg,
    /// sim, v4l2:/dev/videoN or file:PATH.
    #[arg(long, default_value = "sim")]
    pub source: SourceSpec,
    /// For sim: the plant's trigger, or an internal clock.
    #[arg(long, value_enum, default_value = "plant")]
    pub trigger: TriggerArg,
    /// Frames per second (internal trigger, V4L2; a file's own rate unless given).
    #[arg(long)]
    pub rate: Option<f64>,
    /// Fixed pose for the internal trigger: x,y,z (m), yaw,pitch,roll (degrees).
    #[arg(long, value_delimiter = ',', default_value = "0.25,0.2,1.2,20,3,-2")]
    pub pose: Vec<f64>,
    /// Sensor noise, code values.
    #[arg(long, default_value_t = 2.0)]
    pub noise: f64,
    /// Edge blur, px.
    #[arg(long, default_value_t = 0.0)]
    pub blur: f64,
    /// Lighting gain.
    #[arg(long, default_value_t = 1.0)]
    pub lighting: f64,
    /// A slow lighting change: AMPLITUDE:PERIOD_S adds amplitude·sin(2πt/period) to the gain.
    #[arg(long)]
    pub lighting_wave: Option<String>,
    /// Seed of the texture and noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Loop a file source.
    #[arg(long = "loop")]
    pub looping: bool,
    /// Stop after this many frames (0: until SIGTERM or the end of a file).
    #[arg(long, default_value_t = 0)]
    pub frames: u64,
}

/// What the camera did, printed as one JSON line at the end.
#[derive(Debug, Default, Serialize)]
pub struct CameraSummary {
    pub camera: String,
    pub exit: String,
    pub published: u64,
    pub last_seq: Option<u64>,
    /// Triggers rendered after a later one had already arrived (a stalled camera catching
    /// up on its queue).
    pub caught_up: u64,
    /// Triggers never seen: overwritten in the trigger queue while the camera was stalled
    /// for more than its length.
    pub triggers_overwritten: u64,
    pub render_us_max: f64,
    /// Wake: from the capture instant (the trigger) to the start of the frame; compute: the
    /// render and copy into the sample, to its publish.
    pub times: dualcam_runtime::latency::StageTimes,
}

fn parse_wave(s: &str) -> anyhow::Result<(f64, f64)> {
    let (a, p) = s
        .split_once(':')
        .with_context(|| format!("--lighting-wave {s:?}: write AMPLITUDE:PERIOD_S, e.g. 0.3:10"))?;
    let (a, p): (f64, f64) = (
        a.parse()
            .with_context(|| format!("--lighting-wave {s:?}: amplitude"))?,
        p.parse()
            .with_context(|| format!("--lighting-wave {s:?}: period"))?,
    );
    if !(a.is_finite() && (0.0..1.0).contains(&a) && p.is_finite() && p > 0.0) {
        bail!("--lighting-wave {s:?}: the amplitude must be in [0, 1) and the period positive");
    }
    Ok((a, p))
}

/// Publishes one frame: `fill` gets the loaned sample's pixel bytes (zeroed first when
/// `zero`, else as the sample holds them from its last use) and the sample's address (a
/// key for what it holds), writes the YUYV bytes and returns (width, height) and the
/// capture stamp, or `None` to send nothing.
fn publish(
    out: &EventPublisher<Frame>,
    camera: CameraId,
    trace: Trace,
    sim_time_ns: u64,
    zero: bool,
    fill: impl FnOnce(&mut [u8], usize) -> Option<(u32, u32, u64)>,
) -> anyhow::Result<bool> {
    // SAFETY: when `fill` accepts, every field is written below. The pixel bytes lie in the
    // publisher's shared-memory segment, which the kernel zero-fills when it is mapped and
    // only this publisher ever writes, so every byte is initialised (zero, or a frame this
    // process wrote) before it is borrowed as a byte slice.
    let sent = unsafe {
        out.send_in_place_if(|slot| {
            let p = slot.as_mut_ptr();
            let data_ptr = std::ptr::addr_of_mut!((*p).data).cast::<u8>();
            if zero {
                std::ptr::write_bytes(data_ptr, 0, FRAME_MAX_BYTES);
            }
            let data: &mut [u8; FRAME_MAX_BYTES] = &mut *data_ptr.cast::<[u8; FRAME_MAX_BYTES]>();
            let Some((w, h, capture_ns)) = fill(&mut data[..], data_ptr as usize) else {
                return false;
            };
            std::ptr::addr_of_mut!((*p).camera).write(camera as u8);
            std::ptr::addr_of_mut!((*p).pixel_format).write(PIXEL_FORMAT_YUYV);
            std::ptr::addr_of_mut!((*p).width).write(w);
            std::ptr::addr_of_mut!((*p).height).write(h);
            std::ptr::addr_of_mut!((*p).stride).write(w * 2);
            std::ptr::addr_of_mut!((*p).len).write(w * h * 2);
            std::ptr::addr_of_mut!((*p).sim_time_ns).write(sim_time_ns);
            let mut t = trace;
            t.capture_ns = capture_ns;
            t.publish_ns = now_ns();
            std::ptr::addr_of_mut!((*p).trace).write(t);
            true
        })?
    };
    Ok(sent)
}

/// Runs the camera until SIGTERM, the frame limit, or the end of a file.
pub fn run(a: CameraArgs) -> anyhow::Result<CameraSummary> {
    let camera: CameraId = a.camera.into();
    if let Some(r) = a.rate
        && !(r.is_finite() && (1.0..=1000.0).contains(&r))
    {
        bail!("--rate {r}: must be between 1 and 1000 frames per second");
    }
    if !(a.noise.is_finite() && (0.0..=50.0).contains(&a.noise)) {
        bail!("--noise {}: must be between 0 and 50 code values", a.noise);
    }
    if !(a.blur.is_finite() && (0.0..=20.0).contains(&a.blur)) {
        bail!("--blur {}: must be between 0 and 20 px", a.blur);
    }
    if !(a.lighting.is_finite() && (0.05..=4.0).contains(&a.lighting)) {
        bail!("--lighting {}: must be between 0.05 and 4", a.lighting);
    }
    let wave = a.lighting_wave.as_deref().map(parse_wave).transpose()?;
    let pose = match a.pose[..] {
        [x, y, z, yaw, pitch, roll] if a.pose.iter().all(|v| v.is_finite()) => body_pose(
            [x, y, z],
            [yaw.to_radians(), pitch.to_radians(), roll.to_radians()],
        ),
        _ => bail!(
            "--pose {:?}: give six numbers x,y,z (m),yaw,pitch,roll (degrees)",
            a.pose
        ),
    };
    // open the source before the node, so a missing device fails fast and leaves nothing
    let mut capture = match &a.source {
        SourceSpec::Sim => None,
        SourceSpec::V4l2(dev) => {
            Some(Capture::v4l2(dev, a.rate.unwrap_or(30.0)).map_err(anyhow::Error::msg)?)
        }
        SourceSpec::File(path) => {
            Some(Capture::file(path, a.rate, a.looping).map_err(anyhow::Error::msg)?)
        }
    };
    let mut renderer = (a.source == SourceSpec::Sim).then(|| {
        Renderer::new(
            camera,
            Rig::default(),
            RenderConfig {
                noise_std: a.noise,
                blur_px: a.blur,
                lighting: a.lighting,
                seed: a.seed.wrapping_add(camera as u64 * 7919),
                ..RenderConfig::default()
            },
        )
    });

    let instance = format!("camera@{}", camera.as_str());
    let plant_driven = a.source == SourceSpec::Sim && a.trigger == TriggerArg::Plant;
    // a camera on its own clock fires on time to the microsecond (its only input is the tick)
    let mut spec = ActorSpec::new("camera", &instance);
    spec.precise_tick = !plant_driven;
    let mut actor = Actor::new(spec, &a.ipc, &a.rt).context("starting the camera")?;
    let out = actor.publisher::<Frame>(names::frames(camera), Qos::FRAMES)?;
    let trigger = if plant_driven {
        Some(actor.subscriber::<Trigger>(
            names::TRIGGER,
            Qos::TRIGGER,
            Some(Duration::from_millis(100)),
        )?)
    } else {
        None
    };
    let rate = capture.as_ref().map_or(a.rate.unwrap_or(30.0), |c| c.rate);
    let tick = (!plant_driven).then(|| Duration::from_secs_f64(1.0 / rate));
    let mut summary = CameraSummary {
        camera: camera.as_str().into(),
        ..CameraSummary::default()
    };
    let mut seq = 0u64;
    let mut last_trigger: Option<u64> = None;
    // the triggers of one wake (reused: nothing allocates per frame)
    let mut pending: Vec<Trigger> = Vec::with_capacity(Qos::TRIGGER.buffer);
    let mut timer = dualcam_runtime::latency::StageTimer::default();
    // what each sample of the publisher's pool holds (by its address)
    let mut canvases: std::collections::HashMap<usize, crate::render::Canvas> =
        std::collections::HashMap::new();
    let mut error: Option<anyhow::Error> = None;
    let start = now_ns();
    let limit = a.frames;
    let inputs: Vec<&dyn dualcam_runtime::Input> = trigger
        .iter()
        .map(|t| t as &dyn dualcam_runtime::Input)
        .collect();
    let exit = actor.run(&inputs, tick, |ctx, wake| {
        let mut publish_one = |trace: Trace,
                               sim_ns: u64,
                               body: Option<crate::model::Rigid>|
         -> anyhow::Result<bool> {
            if let Some(r) = renderer.as_mut() {
                if let Some((amp, period)) = wave {
                    let t = trace.capture_ns.saturating_sub(start) as f64 * 1e-9;
                    r.set_lighting(
                        a.lighting * (1.0 + amp * (std::f64::consts::TAU * t / period).sin()),
                    );
                }
                let t0 = now_ns();
                let body = body.unwrap_or(pose);
                // a sample of the pool that held an earlier frame only has that frame's discs
                // painted over with its background; a new one gets the whole background
                publish(&out, camera, trace, sim_ns, false, |data, key| {
                    let (_, canvas) = r.render_reusing(&body, data, canvases.get(&key));
                    match canvas {
                        Some(c) => canvases.insert(key, c),
                        None => canvases.remove(&key),
                    };
                    Some((640, 480, trace.capture_ns))
                })?;
                let t1 = now_ns();
                timer.record(trace.capture_ns, t0, t1);
                summary.render_us_max = summary.render_us_max.max((t1 - t0) as f64 / 1e3);
                Ok(true)
            } else if let Some(c) = capture.as_mut() {
                let mut err = None;
                let sent = publish(&out, camera, trace, sim_ns, true, |data, _| {
                    match c.read(data, now_ns()) {
                        Ok(Some(f)) => Some((f.width, f.height, f.capture_ns)),
                        Ok(None) => None,
                        Err(e) => {
                            err = Some(e);
                            None
                        }
                    }
                })?;
                match err {
                    Some(e) => Err(anyhow::anyhow!(e)),
                    None => Ok(sent),
                }
            } else {
                Ok(false)
            }
        };
        let outcome = match wake {
            Wake::Input(0) => {
                // every trigger queued is rendered, oldest first: a triggered sensor exposes
                // at each trigger and its frames wait in the driver's queue while the host
                // is stalled (here at most the trigger queue's length; older ones are
                // overwritten, and counted lost by the supervisor)
                pending.clear();
                if let Some(t) = trigger.as_ref() {
                    t.drain(|tr| pending.push(*tr));
                }
                if pending.len() > 1 {
                    summary.caught_up += pending.len() as u64 - 1;
                }
                let mut result = Ok(false);
                let mut published = 0u64;
                for tr in pending.drain(..) {
                    // a gap in the trigger seqs: triggers overwritten in the queue
                    if let Some(prev) = last_trigger {
                        let gap = tr.seq.saturating_sub(prev + 1);
                        ctx.dropped += gap;
                        summary.triggers_overwritten += gap;
                    }
                    last_trigger = Some(tr.seq);
                    let body = body_pose(tr.position, tr.yaw_pitch_roll);
                    seq = tr.seq;
                    result = publish_one(
                        Trace::new(tr.seq, tr.capture_ns),
                        tr.sim_time_ns,
                        Some(body),
                    );
                    match result {
                        Ok(true) => published += 1,
                        _ => break,
                    }
                    if limit > 0 && summary.published + published >= limit {
                        break;
                    }
                }
                // the common path below counts the last frame when it was published
                let extra = if matches!(result, Ok(true)) {
                    published.saturating_sub(1)
                } else {
                    published
                };
                ctx.produced += extra;
                summary.published += extra;
                result
            }
            Wake::Tick => publish_one(Trace::new(seq, ctx.tick_due_ns), 0, None),
            _ => return Flow::Continue,
        };
        match outcome {
            Ok(true) => {
                ctx.produced += 1;
                summary.published += 1;
                summary.last_seq = Some(seq);
                seq += 1;
                if limit > 0 && summary.published >= limit {
                    return Flow::Stop;
                }
                Flow::Continue
            }
            // a file at its end
            Ok(false) if capture.is_some() => Flow::Stop,
            Ok(false) => Flow::Continue,
            Err(e) => {
                error = Some(e);
                Flow::Stop
            }
        }
    })?;
    if let Some(e) = error {
        return Err(e.context(format!("camera {}", camera.as_str())));
    }
    summary.exit = match exit {
        Exit::Terminated => "terminated".into(),
        Exit::Stopped => "stopped".into(),
    };
    // a source that ended without one frame (a file that is no video, an empty directory)
    // is a failure, not a silent success
    if exit == Exit::Stopped && actor.ctx.produced == 0 {
        bail!(
            "camera {}: the source {:?} ended without delivering a frame (is it a video or an image OpenCV can read?)",
            camera.as_str(),
            a.source
        );
    }
    summary.times = timer.times();
    Ok(summary)
}
