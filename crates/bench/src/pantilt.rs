//! `dualcam bench pantilt`: the pan/tilt set flying its mission, with the head following
//! and with the head fixed, in one run of this command.
//!
//! Each flight is a live run of the manifest (`deploy/sim-pantilt.toml`: the 2 m × 2 m
//! square at 1.5 m), ended when the mission is done (the controller idle after its last
//! step), or `--settle-s` after the transmitter's failsafe took over, or at `--timeout-s`.
//! "Fixed" is the same manifest with the head's `--follow` removed: the head stays at home.
//!
//! What it measures, from the run's own topics (joined by seq): the pose error against the
//! plant's truth at each trigger, split by whether the head was moving at that frame (its
//! measured angles, as the frame carries them, changing faster than `--moving-deg-s`) or
//! still; the tracking error (the central blob's distance from the image centre, from the
//! head's summary); the frames' head-angle status; whether and when the failsafe took over.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use dualcam_ipc::{
    BlobList, CameraId, ControllerState, FlightMode, PoseEstimate, TransmitterStatus, Trigger,
    names,
};
use dualcam_runtime::stats::Spread;
use dualcam_runtime::{EventSubscriber, Qos, open_subscriber};
use dualcam_supervisor::manifest::{self, Manifest};
use iceoryx2::prelude::*;
use serde::Serialize;

use dualcam_client::run::RunArg;

/// Which flights.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Heads {
    /// The head following the vehicle.
    Follow,
    /// The head held at home.
    Fixed,
    /// Both, following first.
    Both,
}

/// Arguments of `dualcam bench pantilt`.
#[derive(Debug, Args)]
pub struct BenchPantiltArgs {
    /// The pan/tilt set.
    #[arg(long, default_value = "deploy/sim-pantilt.toml")]
    pub manifest: PathBuf,
    /// Which flights to fly.
    #[arg(long, value_enum, default_value = "both")]
    pub head: Heads,
    /// Longest flight, s.
    #[arg(long, default_value_t = 240.0, value_parser = dualcam_runtime::args::finite_in(10.0, 3600.0))]
    pub timeout_s: f64,
    /// How long a flight goes on after the failsafe took over, s.
    #[arg(long, default_value_t = 4.0, value_parser = dualcam_runtime::args::finite_in(0.0, 600.0))]
    pub settle_s: f64,
    /// A head turning faster than this at a frame counts as moving, °/s.
    #[arg(long, default_value_t = 1.0, value_parser = dualcam_runtime::args::finite_in(0.01, 100.0))]
    pub moving_deg_s: f64,
    /// Parent of the run directories.
    #[arg(long, default_value = "runs")]
    pub runs: PathBuf,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Pose errors of a class of frames.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Errors {
    pub poses: u64,
    /// Of them, estimated from the ground camera alone.
    pub fallback: u64,
    pub position_cm_mean: f64,
    pub position_cm_p95: f64,
    pub position_cm_max: f64,
    pub yaw_deg_mean: f64,
    pub yaw_deg_max: f64,
}

impl Errors {
    fn of(rows: &[(f64, f64, bool)]) -> Self {
        let position = Spread::of(rows.iter().map(|r| r.0).collect());
        let yaw = Spread::of(rows.iter().map(|r| r.1).collect());
        Self {
            poses: rows.len() as u64,
            fallback: rows.iter().filter(|r| r.2).count() as u64,
            position_cm_mean: position.mean,
            position_cm_p95: position.p95,
            position_cm_max: position.max,
            yaw_deg_mean: yaw.mean,
            yaw_deg_max: yaw.max,
        }
    }
}

/// A ground frame's capture (ns) and head angles: pan, tilt (degrees), status.
type Pointing = (u64, f64, f64, u8);

/// What was seen of one flight, joined by seq; no I/O (the run's topics are fed in).
#[derive(Debug, Default)]
pub struct Seen {
    truth: BTreeMap<u64, Trigger>,
    /// seq → the ground list's head angles at its capture.
    head: BTreeMap<u64, Pointing>,
    poses: BTreeMap<u64, PoseEstimate>,
    /// Poses that came without a valid estimate.
    pub invalid: u64,
}

impl Seen {
    pub fn truth(&mut self, t: &Trigger) {
        self.truth.insert(t.seq, *t);
    }
    pub fn ground(&mut self, l: &BlobList) {
        if l.camera == CameraId::Ground as u8 {
            let h = l.head;
            self.head.insert(
                l.trace.seq,
                (l.trace.capture_ns, h.pan_deg, h.tilt_deg, h.status),
            );
        }
    }
    pub fn pose(&mut self, p: &PoseEstimate) {
        if p.valid == 1 {
            self.poses.insert(p.trace.seq, *p);
        } else {
            self.invalid += 1;
        }
    }

    /// The head's rate at each seq from the frames' own angles, °/s (the larger of the
    /// rates into and out of the frame).
    fn head_rate(&self, seq: u64) -> Option<f64> {
        let &(t, p, q, _) = self.head.get(&seq)?;
        let rate = |other: Option<(&u64, &Pointing)>| {
            other.and_then(|(_, &(t2, p2, q2, _))| {
                let dt = (t2 as f64 - t as f64).abs() * 1e-9;
                (dt > 0.0).then(|| (p2 - p).hypot(q2 - q) / dt)
            })
        };
        let before = rate(self.head.range(..seq).next_back());
        let after = rate(self.head.range(seq + 1..).next());
        match (before, after) {
            (None, None) => None,
            (a, b) => Some(a.unwrap_or(0.0).max(b.unwrap_or(0.0))),
        }
    }

    /// The pose errors of the frames with the head still and moving.
    pub fn errors(&self, moving_deg_s: f64) -> (Errors, Errors) {
        let (mut still, mut moving) = (Vec::new(), Vec::new());
        for (seq, p) in &self.poses {
            let Some(t) = self.truth.get(seq) else {
                continue;
            };
            let d: f64 = (0..3)
                .map(|i| (p.position[i] - t.position[i]).powi(2))
                .sum::<f64>()
                .sqrt();
            let yaw = dualcam_model::frames::wrap_angle(p.yaw_pitch_roll[0] - t.yaw_pitch_roll[0])
                .abs()
                .to_degrees();
            let row = (d * 100.0, yaw, p.fallback == 1);
            match self.head_rate(*seq) {
                Some(r) if r > moving_deg_s => moving.push(row),
                _ => still.push(row),
            }
        }
        (Errors::of(&still), Errors::of(&moving))
    }
}

/// One flight.
#[derive(Debug, Clone, Serialize)]
pub struct FlightReport {
    /// `follow` or `fixed`.
    pub head: String,
    pub mission_done: bool,
    /// The mission's step when the flight ended, and its steps.
    pub mission_step: u32,
    pub mission_steps: usize,
    pub seconds: f64,
    /// When the transmitter's failsafe first took over, s into the flight (none: never
    /// while the set flew; the set's own stop is not counted).
    pub failsafe_at_s: Option<f64>,
    pub valid_poses: u64,
    pub invalid_poses: u64,
    pub still: Errors,
    pub moving: Errors,
    /// The head's summary: drives, the tracking error.
    pub head_summary: serde_json::Value,
    /// The ground frames' head-angle status counts (the camera's summary).
    pub head_angles: serde_json::Value,
    /// The frames' head angles against the simulated head's truth, degrees (the camera's
    /// summary): still and moving.
    pub head_pointing_error_deg: serde_json::Value,
    pub run_dir: PathBuf,
}

/// The manifest with the head's `--follow` removed.
fn fixed(m: &mut Manifest) -> anyhow::Result<()> {
    let head = m
        .services
        .iter_mut()
        .find(|s| s.runs("dualcam-head"))
        .with_context(|| format!("{}: no dualcam-head service", m.path.display()))?;
    head.spec.args.retain(|a| a != "--follow");
    Ok(())
}

/// The mission file the manifest's controller flies.
fn mission_of(m: &Manifest) -> anyhow::Result<PathBuf> {
    let c = m
        .services
        .iter()
        .find(|s| s.runs("dualcam-controller"))
        .with_context(|| format!("{}: no controller", m.path.display()))?;
    let i = c
        .spec
        .args
        .iter()
        .position(|a| a == "--mission")
        .with_context(|| format!("{}: the controller has no --mission", m.path.display()))?;
    Ok(PathBuf::from(
        c.spec.args.get(i + 1).context("--mission without a file")?,
    ))
}

struct Feeds {
    truth: EventSubscriber<Trigger>,
    ground: EventSubscriber<BlobList>,
    pose: EventSubscriber<PoseEstimate>,
    controller: EventSubscriber<ControllerState>,
    tx: EventSubscriber<TransmitterStatus>,
}

fn fly(a: &BenchPantiltArgs, follow: bool, earlier: &[PathBuf]) -> anyhow::Result<FlightReport> {
    let bin = manifest::binary_dir().context("locating the service binaries")?;
    let mut m = manifest::load(&a.manifest, &bin)?;
    if !follow {
        fixed(&mut m)?;
    }
    let mission_path = mission_of(&m)?;
    let steps = dualcam_controller::mission::Mission::load(&mission_path)?
        .steps
        .len();
    let ((seen, done, step, seconds, failsafe_at_s), info) = dualcam_client::set::in_process(
        m,
        &a.runs,
        earlier,
        Duration::from_secs_f64(a.timeout_s + 60.0),
        "bench pantilt",
        |info| watch(a, info, steps),
    )?;
    // the directory as the run's `latest` names it (what later flights pass over)
    let dir = info.dir;
    let logs = dir.join("logs");
    let camera = dualcam_client::run::last_json_line(&logs.join("camera-ground.log"));
    let (still, moving) = seen.errors(a.moving_deg_s);
    Ok(FlightReport {
        head: if follow { "follow" } else { "fixed" }.into(),
        mission_done: done,
        mission_step: step,
        mission_steps: steps,
        seconds,
        failsafe_at_s,
        valid_poses: seen.poses.len() as u64,
        invalid_poses: seen.invalid,
        still,
        moving,
        head_summary: dualcam_client::run::last_json_line(&logs.join("head.log")),
        head_angles: camera["head_angles"].clone(),
        head_pointing_error_deg: camera["head_pointing_error_deg"].clone(),
        run_dir: dir,
    })
}

type Watched = (Seen, bool, u32, f64, Option<f64>);

fn watch(
    a: &BenchPantiltArgs,
    info: &dualcam_client::run::RunInfo,
    steps: usize,
) -> anyhow::Result<Watched> {
    let run = RunArg {
        run: Some(info.dir.clone()),
        runs: a.runs.clone(),
    };
    // every service up: the plant (the last) is about to trigger the first frame
    dualcam_client::run::wait_for_set(
        &run,
        Instant::now() + Duration::from_secs(90),
        Duration::from_millis(100),
        "up within 90 s",
        |_| true,
    )?;
    let node = NodeBuilder::new()
        .config(&info.ipc.config()?)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("creating an iceoryx2 node: {e:?}"))?;
    let d = &info.ipc.deployment;
    let open = |what: &str| format!("opening {what} of the run {}", info.dir.display());
    let f = Feeds {
        truth: open_subscriber(&node, d, names::TRIGGER, Qos::TRIGGER, None)
            .with_context(|| open("the trigger"))?,
        ground: open_subscriber(&node, d, names::BLOBS_GROUND, Qos::STREAM, None)
            .with_context(|| open("the ground blobs"))?,
        pose: open_subscriber(&node, d, names::POSE, Qos::STREAM, None)
            .with_context(|| open("the poses"))?,
        controller: open_subscriber(&node, d, names::CONTROLLER_STATE, Qos::LATEST, None)
            .with_context(|| open("the controller's state"))?,
        tx: open_subscriber(&node, d, names::TRANSMITTER_STATUS, Qos::LATEST, None)
            .with_context(|| open("the transmitter's status"))?,
    };
    let flying = Instant::now();
    let mut seen = Seen::default();
    let mut state: Option<ControllerState> = None;
    let mut failsafe_at: Option<f64> = None;
    let mut started = false;
    loop {
        std::thread::sleep(Duration::from_millis(10));
        f.truth.drain(|t| seen.truth(t));
        f.ground.drain(|l| seen.ground(l));
        f.pose.drain(|p| seen.pose(p));
        f.controller.drain(|c| state = Some(*c));
        let t = flying.elapsed().as_secs_f64();
        f.tx.drain(|s| {
            if s.failsafe_entries > 0 && failsafe_at.is_none() {
                failsafe_at = Some(t);
            }
        });
        let (mode, step) = state.map_or((FlightMode::Idle, 0), |c| {
            (
                FlightMode::from_u8(c.mode).unwrap_or(FlightMode::Idle),
                c.mission_step,
            )
        });
        started |= mode != FlightMode::Idle;
        let done = started && mode == FlightMode::Idle && step as usize >= steps;
        let settled = failsafe_at.is_some_and(|at| t - at > a.settle_s);
        if done || settled || t > a.timeout_s {
            return Ok((seen, done, step, t, failsafe_at));
        }
    }
}

/// Runs `dualcam bench pantilt`.
pub fn run(a: BenchPantiltArgs) -> anyhow::Result<()> {
    let modes: &[bool] = match a.head {
        Heads::Follow => &[true],
        Heads::Fixed => &[false],
        Heads::Both => &[true, false],
    };
    let mut flights = Vec::new();
    let mut earlier = Vec::new();
    for &follow in modes {
        let f = fly(&a, follow, &earlier)?;
        earlier.push(f.run_dir.clone());
        flights.push(f);
    }
    if a.json {
        println!("{}", serde_json::to_string(&flights)?);
        return Ok(());
    }
    for r in &flights {
        print_flight(r, a.moving_deg_s);
    }
    Ok(())
}

fn print_flight(r: &FlightReport, moving_deg_s: f64) {
    println!(
        "head {}: mission {} (step {} of {}) after {:.1} s; failsafe {}",
        r.head,
        if r.mission_done { "done" } else { "NOT done" },
        r.mission_step,
        r.mission_steps,
        r.seconds,
        r.failsafe_at_s
            .map_or("never".into(), |t| format!("took over at {t:.1} s")),
    );
    println!(
        "  poses: {} valid, {} invalid; frames' head angles {}",
        r.valid_poses, r.invalid_poses, r.head_angles
    );
    for (name, e) in [
        ("head still", &r.still),
        (&*format!("head moving > {moving_deg_s} °/s"), &r.moving),
    ] {
        if e.poses == 0 {
            println!("  pose error, {name:<22}     0 poses");
            continue;
        }
        println!(
            "  pose error, {name:<22} {:>5} poses ({:>4} ground alone): position mean {:.2} cm p95 {:.2} max {:.2}; yaw mean {:.2}° max {:.2}°",
            e.poses,
            e.fallback,
            e.position_cm_mean,
            e.position_cm_p95,
            e.position_cm_max,
            e.yaw_deg_mean,
            e.yaw_deg_max
        );
    }
    let p = &r.head_pointing_error_deg;
    if p.is_object() {
        for class in ["still", "moving"] {
            let e = &p[class];
            let f = |k: &str| e[k].as_f64().unwrap_or(0.0);
            println!(
                "  frames' head angles against the truth, head {class:<6} {:>5} frames: mean {:.3}° p95 {:.3}° max {:.3}°",
                e["count"],
                f("mean"),
                f("p95"),
                f("max")
            );
        }
    }
    let t = &r.head_summary["tracking"];
    if t.is_object() {
        println!(
            "  tracking error (central blob to image centre) over {} lists ({} without the blob), {} drives:",
            t["lists"], t["missing"], r.head_summary["follow_drives"]
        );
        for (name, o) in [
            ("all", &t["all"]),
            ("head inside its travel", &t["within_travel"]),
        ] {
            let f = |k: &str| o[k].as_f64().unwrap_or(0.0);
            println!(
                "    {name:<24} {:>5} lists: mean {:.1} px p50 {:.1} p95 {:.1} max {:.1}",
                o["count"],
                f("mean"),
                f("p50"),
                f("p95"),
                f("max")
            );
        }
    }
    println!("  run directory: {}", r.run_dir.display());
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualcam_ipc::{HeadAngles, Trace};

    fn list(seq: u64, pan: f64) -> BlobList {
        BlobList {
            camera: CameraId::Ground as u8,
            trace: Trace::new(seq, 1_000_000_000 + seq * 100_000_000),
            head: HeadAngles {
                pan_deg: pan,
                tilt_deg: 0.0,
                status: HeadAngles::EXTRAPOLATED,
            },
            ..BlobList::default()
        }
    }

    #[test]
    fn poses_are_split_by_the_frames_head_rate_and_compared_with_the_truth() {
        let mut s = Seen::default();
        // still for seqs 0–2, then 2° per 100 ms = 20 °/s from 3 on
        for seq in 0..6 {
            let pan = if seq < 3 {
                5.0
            } else {
                5.0 + 2.0 * (seq - 2) as f64
            };
            s.ground(&list(seq, pan));
            s.truth(&Trigger {
                seq,
                position: [0.0, 0.0, 1.5],
                ..Trigger::default()
            });
            let mut p = PoseEstimate {
                valid: 1,
                position: [0.01 * seq as f64, 0.0, 1.5],
                fallback: u8::from(seq == 5),
                ..PoseEstimate::default()
            };
            p.trace.seq = seq;
            s.pose(&p);
        }
        s.pose(&PoseEstimate::default());
        let (still, moving) = s.errors(1.0);
        // seq 2's next frame moves: it counts as moving too
        assert_eq!((still.poses, moving.poses), (2, 4));
        assert!((still.position_cm_mean - 0.5).abs() < 1e-9, "{still:?}");
        assert!((moving.position_cm_max - 5.0).abs() < 1e-9, "{moving:?}");
        assert_eq!((moving.fallback, s.invalid), (1, 1));
        // a threshold above 20 °/s: all still
        assert_eq!(s.errors(25.0).0.poses, 6);
    }
}
