//! `dualcam bench pipeline`: the whole simulated set, as `dualcam up` runs it, measured.
//!
//! For each mode (unpinned, and pinned to cores with SCHED_FIFO priorities rising along the
//! pipeline), the set flies the hover mission:
//! - at 30 Hz for `--duration` (default 10 minutes): end-to-end p50, p99, p99.9 and max,
//!   deadline misses, frames dropped and lost, CPU per service;
//! - then with the cameras unthrottled (the plant triggers them at `--unthrottled-rate`,
//!   default 400 Hz) for `--unthrottled-duration`: frames per second per camera and drops.
//!
//! The lower bound is measured in the same run: the compute medians of each stage (the
//! services' own `StageTimer`s, from their summary lines: render, track, estimate, control,
//! transmit), along the slower camera branch, plus the raw iceoryx2 hop medians (one frame
//! hop and four message hops, publish → WaitSet wake → receive, measured by this command
//! before the sets run). Reported: each mode's p50 against it, where each stage's time goes
//! (its wake and its compute), and pinned against unpinned.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, bail};
use dualcam_runtime::latency::Percentiles;
use dualcam_supervisor::manifest::{self, Manifest};
use dualcam_supervisor::run::{Summary, UpOptions, up};
use serde::Serialize;

/// Arguments of `dualcam bench pipeline`.
#[derive(Debug, clap::Args)]
pub struct BenchPipelineArgs {
    /// The manifest of the set (run as it is, flying the hover mission).
    #[arg(long, default_value = "deploy/sim.toml")]
    pub manifest: PathBuf,
    /// Seconds of each 30 Hz run.
    #[arg(long, default_value_t = 600.0, value_parser = dualcam_runtime::args::parse_seconds)]
    pub duration: f64,
    /// Seconds of each unthrottled run (0 skips it).
    #[arg(long, default_value_t = 30.0, value_parser = parse_seconds_or_zero)]
    pub unthrottled_duration: f64,
    /// Camera rate of the unthrottled runs, Hz (the simulated cameras render on the plant's
    /// trigger; the plant ticks at this rate, its physics keeps its own step).
    #[arg(long, default_value_t = 400, value_parser = clap::value_parser!(u32).range(31..=2000))]
    pub unthrottled_rate: u32,
    /// The modes to run, in order.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "unpinned,pinned"
    )]
    pub modes: Vec<Mode>,
    /// Hops per payload for the raw iceoryx2 hop medians.
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u64).range(10..))]
    pub hops: u64,
    /// Where the report (report.md, report.json) and the run directories go.
    #[arg(long, default_value = "runs/bench-pipeline")]
    pub out: PathBuf,
    /// Measure the recorder's cost: each mode's 30 Hz run once without and once with every
    /// topic recorded (`--record-frames`, `--record-compress`), back to back, and their
    /// ratios (the unthrottled runs are not recorded).
    #[arg(long)]
    pub record: bool,
    /// With --record: which frames' images the recorded runs keep.
    #[arg(long, default_value = "all", requires = "record")]
    pub record_frames: dualcam_record::policy::FramePolicy,
    /// With --record: the chunk compression of the recorded runs.
    #[arg(long, value_enum, default_value_t = dualcam_record::policy::Compress::Zstd, requires = "record")]
    pub record_compress: dualcam_record::policy::Compress,
}

/// Seconds, or 0 to skip.
fn parse_seconds_or_zero(s: &str) -> Result<f64, String> {
    if s.trim().parse::<f64>() == Ok(0.0) {
        return Ok(0.0);
    }
    dualcam_runtime::args::parse_seconds(s)
}

/// How the services are scheduled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// No pinning, normal scheduling: the manifest's cores and priorities removed (the
    /// baseline).
    Unpinned,
    /// Every service pinned to a core and run SCHED_FIFO, priorities rising downstream (the
    /// plan of the shipped `deploy/sim-rt.toml`).
    Pinned,
    /// Unpinned, with `dualcam-warm` keeping every core awake from 1 ms before each trigger
    /// to 4 ms after it (idle-class spinning; the set of `deploy/sim-warm.toml`).
    Warm,
}

/// The keep-warm service the warm mode adds.
fn warm_service() -> toml::Value {
    let mut t = toml::Table::new();
    t.insert("name".into(), toml::Value::String("warm".into()));
    t.insert("binary".into(), toml::Value::String("dualcam-warm".into()));
    // its own defaults are the window: 1 ms lead, 4 ms hold
    toml::Value::Table(t)
}

/// Core and SCHED_FIFO priority of a service in pinned mode: the two camera branches on
/// their own cores, the estimator, controller and transmitter after them, and priorities
/// rising along the pipeline so a frame in flight is never preempted by the next one's
/// upstream work. The plant, the trigger of both cameras, is highest: its work is a few
/// µs, and a camera on its core that preempted it in the middle of its notify would hold
/// the other camera's wake-up for a whole render.
fn placement(name: &str, binary: &str, cores: usize) -> (usize, u8) {
    let second = 1.min(cores.saturating_sub(1));
    let onboard = name.contains("onboard");
    match binary {
        "dualcam-plant" => (0, 70),
        "dualcam-camera" => (if onboard { second } else { 0 }, 20),
        "dualcam-tracker" => (if onboard { second } else { 0 }, 30),
        "dualcam-estimator" => (second, 40),
        "dualcam-controller" => (0, 50),
        "dualcam-transmitter" => (second, 60),
        _ => (0, 5),
    }
}

/// The manifest text for a run: the controller flies the hover mission; pinned mode adds
/// cores and priorities; `camera_rate` sets the plant's tick and trigger.
fn variant(
    text: &str,
    mode: Mode,
    camera_rate: Option<u32>,
    cores: usize,
) -> anyhow::Result<String> {
    let mut doc: toml::Table = toml::from_str(text).context("the manifest is not TOML")?;
    if let Some(toml::Value::Table(d)) = doc.get_mut("deployment") {
        d.insert("name".into(), toml::Value::String("bench".into()));
    }
    let Some(toml::Value::Array(services)) = doc.get_mut("service") else {
        bail!("the manifest has no [[service]]");
    };
    for s in services.iter_mut() {
        let toml::Value::Table(t) = s else { continue };
        let name = t
            .get("name")
            .and_then(|v| v.as_str())
            .unwrap_or("")
            .to_string();
        let binary = t
            .get("binary")
            .and_then(|v| v.as_str())
            .and_then(|b| Path::new(b).file_name().and_then(|f| f.to_str()))
            .unwrap_or("")
            .to_string();
        let args: Vec<String> = t
            .get("args")
            .and_then(|v| v.as_array())
            .map(|a| {
                a.iter()
                    .filter_map(|x| x.as_str().map(String::from))
                    .collect()
            })
            .unwrap_or_default();
        let set: Vec<(&str, String)> = match binary.as_str() {
            "dualcam-controller" => vec![("--mission", "deploy/missions/hover.toml".into())],
            "dualcam-plant" => camera_rate.map_or_else(Vec::new, |r| {
                vec![("--rate", r.to_string()), ("--trigger-rate", r.to_string())]
            }),
            _ => Vec::new(),
        };
        if !set.is_empty() {
            let args = dualcam_supervisor::swap::successor_args(&args, &set);
            t.insert(
                "args".into(),
                toml::Value::Array(args.into_iter().map(toml::Value::String).collect()),
            );
        }
        match mode {
            Mode::Pinned => {
                let (core, prio) = placement(&name, &binary, cores);
                t.insert("core".into(), toml::Value::Integer(core as i64));
                t.insert("priority".into(), toml::Value::Integer(i64::from(prio)));
            }
            Mode::Unpinned | Mode::Warm => {
                t.remove("core");
                t.remove("priority");
            }
        }
    }
    if mode == Mode::Warm {
        let has_warm = services
            .iter()
            .any(|s| s.get("binary").and_then(|b| b.as_str()) == Some("dualcam-warm"));
        if !has_warm {
            services.push(warm_service());
        }
    }
    Ok(toml::to_string(&doc)?)
}

/// A service's `times` from its summary line (the last JSON line of its log).
fn stage_times(run_dir: &Path, service: &str) -> Option<dualcam_runtime::latency::StageTimes> {
    let v =
        dualcam_client::run::last_json_line(&run_dir.join("logs").join(format!("{service}.log")));
    serde_json::from_value(v.get("times")?.clone()).ok()
}

/// One service in a run's report.
#[derive(Debug, Clone, Serialize)]
struct ServiceRow {
    name: String,
    cpu_share: f64,
    produced_per_s: f64,
    dropped: u64,
    deadline_misses: u64,
    core: i32,
    priority: i32,
    wake_p50_us: Option<f64>,
    compute_p50_us: Option<f64>,
}

/// One run's report.
#[derive(Debug, Clone, Serialize)]
struct RunReport {
    mode: Mode,
    camera_hz: u32,
    seconds: f64,
    run_dir: PathBuf,
    latency_us: BTreeMap<String, Percentiles>,
    deadline_misses: u64,
    frames_dropped: u64,
    frames_lost: u64,
    /// Frames the cameras dropped (a trigger skipped or overwritten in its queue).
    camera_dropped: u64,
    /// The estimator's single-camera poses: a ground list whose partner was lost, or came
    /// later than the pair timeout (and is then discarded).
    pairing_fallbacks: u64,
    camera_fps: Vec<(String, f64)>,
    services: Vec<ServiceRow>,
    /// The lower bound from this run's compute medians and the raw hops, µs.
    lower_bound_us: f64,
    p50_over_bound: f64,
    failed: Option<String>,
    /// The recorder's summary, for a recorded run.
    recording: Option<serde_json::Value>,
}

#[derive(Debug, Serialize)]
struct Report {
    /// The command line that made it.
    command: String,
    /// The machine: kernel, CPU model, cpuidle driver.
    machine: String,
    raw_hop_frame_us: f64,
    raw_hop_message_us: f64,
    cores: usize,
    runs: Vec<RunReport>,
}

/// What the lower bound and the placement need of this machine.
#[derive(Debug, Clone, Copy)]
struct Machine {
    /// Raw iceoryx2 hop medians (frame, message), µs.
    hops: (f64, f64),
    cores: usize,
}

fn run_one(
    a: &BenchPipelineArgs,
    base: &str,
    mode: Mode,
    camera_rate: Option<u32>,
    seconds: f64,
    machine: Machine,
    record: Option<manifest::Record>,
) -> anyhow::Result<RunReport> {
    let Machine { hops, cores } = machine;
    let text = variant(base, mode, camera_rate, cores)?;
    let tag = format!(
        "{}-{}hz{}",
        match mode {
            Mode::Unpinned => "unpinned",
            Mode::Pinned => "pinned",
            Mode::Warm => "warm",
        },
        camera_rate.unwrap_or(30),
        if record.is_some() { "-recorded" } else { "" }
    );
    let path = a.out.join(format!("{tag}.toml"));
    std::fs::write(&path, &text).with_context(|| format!("writing {}", path.display()))?;
    let bin_dir = manifest::binary_dir().context("locating the service binaries")?;
    let mut m: Manifest = manifest::load(&path, &bin_dir)?;
    let workdir = std::env::current_dir()?;
    dualcam_client::set::with_recorder(&mut m, record, &[], &workdir, &bin_dir)?;
    println!(
        "-- {tag}: {} services for {seconds:.0} s ({})",
        m.services.len(),
        path.display()
    );
    let opt = UpOptions {
        duration: Some(Duration::from_secs_f64(seconds)),
        runs: a.out.join("runs"),
        workdir,
        status_lines: false,
    };
    let s: Summary = up(&m, &opt)?;
    if s.stopped_by == "signal" {
        bail!("interrupted; the runs so far are in {}", a.out.display());
    }
    let mut services = Vec::new();
    let mut camera_fps = Vec::new();
    let mut compute: BTreeMap<String, f64> = BTreeMap::new();
    let (mut camera_dropped, mut pairing_fallbacks) = (0, 0);
    for (r, svc) in s.services.iter().zip(&m.services) {
        if svc.runs("dualcam-camera") {
            camera_dropped += r.dropped;
        }
        if svc.runs("dualcam-estimator") {
            pairing_fallbacks += r.dropped;
        }
        let times = stage_times(&s.run_dir, &r.name);
        if let Some(t) = times {
            compute.insert(r.name.clone(), t.compute_us.p50);
        }
        let per_s = r.produced_total as f64 / s.seconds.max(1e-9);
        if svc.runs("dualcam-camera") {
            camera_fps.push((r.name.clone(), per_s));
        }
        services.push(ServiceRow {
            name: r.name.clone(),
            cpu_share: r.cpu_share,
            produced_per_s: per_s,
            dropped: r.dropped,
            deadline_misses: r.deadline_misses,
            core: r.core_applied,
            priority: r.priority_applied,
            wake_p50_us: times.map(|t| t.wake_us.p50),
            compute_p50_us: times.map(|t| t.compute_us.p50),
        });
    }
    let c = |n: &str| compute.get(n).copied().unwrap_or(0.0);
    let branch =
        (c("camera-ground") + c("tracker-ground")).max(c("camera-onboard") + c("tracker-onboard"));
    let bound =
        branch + c("estimator") + c("controller") + c("transmitter") + hops.0 + 4.0 * hops.1;
    let p50 = s.latency_us.get("end-to-end").map_or(0.0, |p| p.p50);
    Ok(RunReport {
        mode,
        camera_hz: camera_rate.unwrap_or(30),
        seconds: s.seconds,
        run_dir: s.run_dir.clone(),
        latency_us: s.latency_us.clone(),
        deadline_misses: s.deadline_misses,
        frames_dropped: s.frames_dropped,
        frames_lost: s.frames_lost,
        camera_dropped,
        pairing_fallbacks,
        camera_fps,
        services,
        lower_bound_us: bound,
        p50_over_bound: if bound > 0.0 { p50 / bound } else { f64::NAN },
        failed: s.failed.clone(),
        recording: record.and_then(|_| {
            let f = dualcam_record::service::summary_path(&s.run_dir.join("recording.mcap"));
            serde_json::from_str(&std::fs::read_to_string(f).ok()?).ok()
        }),
    })
}

/// The end-to-end percentiles of `run` over those of `base`, as the report prints them.
fn ratios(run: &Percentiles, base: &Percentiles) -> String {
    format!(
        "p50 {:.2}×, p99 {:.2}×, p99.9 {:.2}×, max {:.2}×",
        run.p50 / base.p50,
        run.p99 / base.p99,
        run.p999 / base.p999,
        run.max / base.max
    )
}

fn markdown(r: &Report) -> String {
    use std::fmt::Write;
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# dualcam bench pipeline\n\nMade by `{}` ({}) on {}.\n\n{} cores; raw iceoryx2 hop medians: frame {:.1} µs, message {:.1} µs\n",
        r.command,
        crate::util::versions(),
        r.machine,
        r.cores,
        r.raw_hop_frame_us,
        r.raw_hop_message_us
    );
    for run in &r.runs {
        let e = run
            .latency_us
            .get("end-to-end")
            .copied()
            .unwrap_or_default();
        let _ = writeln!(
            md,
            "## {:?} at {} Hz ({:.0} s, {})\n",
            run.mode,
            run.camera_hz,
            run.seconds,
            run.run_dir.display()
        );
        let _ = writeln!(
            md,
            "end to end: p50 {:.0} µs, p99 {:.0} µs, p99.9 {:.0} µs, max {:.0} µs over {} frames; \
             lower bound {:.0} µs, p50 / bound = {:.2}",
            e.p50, e.p99, e.p999, e.max, e.count, run.lower_bound_us, run.p50_over_bound
        );
        let fps: Vec<String> = run
            .camera_fps
            .iter()
            .map(|(n, f)| format!("{n} {f:.1}/s"))
            .collect();
        let _ = writeln!(
            md,
            "deadline misses {}, frames dropped {}, frames lost {}; cameras {}\n",
            run.deadline_misses,
            run.frames_dropped,
            run.frames_lost,
            fps.join(", ")
        );
        if run.camera_hz == 30 {
            let goal_p99 = e.p99 <= 3000.0;
            let goal_p50 = run.p50_over_bound <= 1.5;
            let _ = writeln!(
                md,
                "goals: p99 ≤ 3 ms {}; p50 ≤ 1.5 × bound {}\n",
                if goal_p99 { "met" } else { "NOT met" },
                if goal_p50 { "met" } else { "NOT met" }
            );
        } else {
            let slowest = run
                .camera_fps
                .iter()
                .map(|x| x.1)
                .fold(f64::INFINITY, f64::min);
            let camera_drops = run.frames_lost + run.camera_dropped;
            let _ = writeln!(
                md,
                "goal: ≥ 300 frames/s per camera without drops: cameras {} (slowest {slowest:.1}/s; \
                 {} triggers not turned into frames, {} dropped by the cameras); pairing {} \
                 ({} of the estimator's poses from one camera: a partner lost, or later than the pair \
                 timeout)\n",
                if slowest >= 300.0 && camera_drops == 0 {
                    "met"
                } else {
                    "NOT met"
                },
                run.frames_lost,
                run.camera_dropped,
                if run.pairing_fallbacks == 0 {
                    "met"
                } else {
                    "NOT met"
                },
                run.pairing_fallbacks
            );
        }
        let _ = writeln!(
            md,
            "| stage | p50 µs | p99 µs | p99.9 µs | max µs |\n|---|---:|---:|---:|---:|"
        );
        for stage in dualcam_runtime::latency::STAGES {
            if let Some(p) = run.latency_us.get(stage) {
                let _ = writeln!(
                    md,
                    "| {stage} | {:.0} | {:.0} | {:.0} | {:.0} |",
                    p.p50, p.p99, p.p999, p.max
                );
            }
        }
        let _ = writeln!(
            md,
            "\n| service | core | prio | CPU % | per s | wake p50 µs | compute p50 µs | dropped | misses |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|"
        );
        for s in &run.services {
            let opt = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.0}"));
            let _ = writeln!(
                md,
                "| {} | {} | {} | {:.1} | {:.1} | {} | {} | {} | {} |",
                s.name,
                if s.core < 0 {
                    "-".into()
                } else {
                    s.core.to_string()
                },
                s.priority,
                s.cpu_share * 100.0,
                s.produced_per_s,
                opt(s.wake_p50_us),
                opt(s.compute_p50_us),
                s.dropped,
                s.deadline_misses
            );
        }
        if let Some(f) = &run.failed {
            let _ = writeln!(md, "\nthe run failed: {f}");
        }
        md.push('\n');
    }
    let at = |mode: Mode| {
        r.runs
            .iter()
            .find(|x| x.mode == mode && x.camera_hz == 30 && x.recording.is_none())
            .and_then(|x| x.latency_us.get("end-to-end").copied())
    };
    for mode in [Mode::Unpinned, Mode::Pinned] {
        let rec = r
            .runs
            .iter()
            .find(|x| x.mode == mode && x.camera_hz == 30 && x.recording.is_some());
        if let (Some(base), Some(rec)) = (at(mode), rec)
            && let Some(e) = rec.latency_us.get("end-to-end")
        {
            let v = rec.recording.as_ref().cloned().unwrap_or_default();
            let (p50, p99) = (e.p50 / base.p50, e.p99 / base.p99);
            let _ = writeln!(
                md,
                "## recording every topic against none, {mode:?}, 30 Hz (same run)\n\n\
                 frames {} compress {}: end to end p50 {:.0} against {:.0} µs = {p50:.3}× (goal ≤ 1.05 {}), \
                 p99 {:.0} against {:.0} µs = {p99:.3}× (goal ≤ 1.10 {}); written {:.2} MB/s ({:.1} MB per minute), \
                 {} messages missed; the recorder's CPU {:.1} %\n",
                v["frames"].as_str().unwrap_or("?"),
                v["compress"].as_str().unwrap_or("?"),
                e.p50,
                base.p50,
                if p50 <= 1.05 { "met" } else { "NOT met" },
                e.p99,
                base.p99,
                if p99 <= 1.10 { "met" } else { "NOT met" },
                v["mb_per_s"].as_f64().unwrap_or(0.0),
                v["mb_per_s"].as_f64().unwrap_or(0.0) * 60.0,
                v["missed_total"].as_u64().unwrap_or(0),
                rec.services
                    .iter()
                    .find(|s| s.name == manifest::RECORDER)
                    .map_or(0.0, |s| s.cpu_share * 100.0)
            );
        }
    }
    if let (Some(u), Some(w)) = (at(Mode::Unpinned), at(Mode::Warm)) {
        let cpu: f64 = r
            .runs
            .iter()
            .find(|x| x.mode == Mode::Warm && x.camera_hz == 30 && x.recording.is_none())
            .and_then(|x| x.services.iter().find(|s| s.name == "warm"))
            .map_or(0.0, |s| s.cpu_share * 100.0);
        let _ = writeln!(
            md,
            "## keep-warm against unpinned (30 Hz)\n\n{} (below 1: keeping the cores awake is faster); the keep-warm threads' CPU {cpu:.1} % of a core\n",
            ratios(&w, &u)
        );
    }
    if let (Some(u), Some(p)) = (at(Mode::Unpinned), at(Mode::Pinned)) {
        let _ = writeln!(
            md,
            "## pinned + SCHED_FIFO against unpinned (30 Hz)\n\n{} (below 1: pinned is faster)",
            ratios(&p, &u)
        );
    }
    md
}

/// Runs `dualcam bench pipeline`.
pub fn run(a: BenchPipelineArgs) -> anyhow::Result<()> {
    for (what, v) in [
        ("--duration", a.duration),
        ("--unthrottled-duration", a.unthrottled_duration),
    ] {
        if !v.is_finite() || v < 0.0 || (what == "--duration" && v < 1.0) {
            bail!("{what} {v}: give a number of seconds (at least 1 for --duration)");
        }
    }
    if a.modes.is_empty() {
        bail!("--modes: name at least one of unpinned, pinned");
    }
    let base = std::fs::read_to_string(&a.manifest)
        .with_context(|| format!("reading the manifest {}", a.manifest.display()))?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let cores = core_affinity::get_core_ids().map_or(1, |c| c.len());
    println!("raw iceoryx2 hops: {} per payload …", a.hops);
    let hops = crate::ipc::raw_hop_medians(a.hops, None)?;
    println!(
        "raw hop medians: frame {:.1} µs, message {:.1} µs",
        hops.0, hops.1
    );
    let mut report = Report {
        command: crate::util::command_line(),
        machine: crate::util::machine_description(),
        raw_hop_frame_us: hops.0,
        raw_hop_message_us: hops.1,
        cores,
        runs: Vec::new(),
    };
    let machine = Machine { hops, cores };
    let record = manifest::Record {
        frames: a.record_frames,
        compress: a.record_compress,
    };
    let per_mode = 1 + u64::from(a.record) + u64::from(a.unthrottled_duration > 0.0);
    let pb = crate::util::progress(per_mode * a.modes.len() as u64, "bench pipeline");
    for &mode in &a.modes {
        report
            .runs
            .push(run_one(&a, &base, mode, None, a.duration, machine, None)?);
        pb.inc(1);
        if a.record {
            report.runs.push(run_one(
                &a,
                &base,
                mode,
                None,
                a.duration,
                machine,
                Some(record),
            )?);
            pb.inc(1);
        }
        if a.unthrottled_duration > 0.0 {
            report.runs.push(run_one(
                &a,
                &base,
                mode,
                Some(a.unthrottled_rate),
                a.unthrottled_duration,
                machine,
                None,
            )?);
            pb.inc(1);
        }
    }
    pb.finish_and_clear();
    let md = markdown(&report);
    print!("\n{md}");
    std::fs::write(a.out.join("report.md"), &md)?;
    std::fs::write(
        a.out.join("report.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    println!(
        "wrote {} and report.json",
        a.out.join("report.md").display()
    );
    if let Some(f) = report.runs.iter().find_map(|r| r.failed.clone()) {
        bail!("a run failed: {f}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_variants_pin_every_service_and_speed_up_the_trigger() {
        let base = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/sim.toml"),
        )
        .unwrap();
        let t = variant(&base, Mode::Pinned, Some(400), 2).unwrap();
        let doc: toml::Table = toml::from_str(&t).unwrap();
        let services = doc["service"].as_array().unwrap();
        assert_eq!(services.len(), 8);
        let mut prio = BTreeMap::new();
        for s in services {
            let name = s["name"].as_str().unwrap();
            assert!(
                s.get("core").is_some() && s.get("priority").is_some(),
                "{name}"
            );
            prio.insert(name.to_string(), s["priority"].as_integer().unwrap());
            let args: Vec<&str> = s["args"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_str().unwrap())
                .collect();
            if name == "plant" {
                let at = |f: &str| args[args.iter().position(|a| *a == f).unwrap() + 1];
                assert_eq!((at("--rate"), at("--trigger-rate")), ("400", "400"));
            }
            if name == "controller" {
                assert!(args.contains(&"deploy/missions/hover.toml"), "{args:?}");
            }
        }
        // the trigger first, then priorities rise downstream
        assert!(prio.values().all(|p| *p <= prio["plant"]));
        let order = [
            "camera-ground",
            "tracker-ground",
            "estimator",
            "controller",
            "transmitter",
        ];
        for w in order.windows(2) {
            assert!(prio[w[0]] < prio[w[1]], "{w:?}: {prio:?}");
        }
        // unpinned is the baseline: no core, no priority
        let u = variant(&base, Mode::Unpinned, None, 2).unwrap();
        assert!(!u.contains("priority") && !u.contains("core"), "{u}");
        // warm: unpinned, with the keep-warm service added once (and not twice to a set
        // that already has it)
        let w = variant(&base, Mode::Warm, None, 2).unwrap();
        assert!(!w.contains("priority") && !w.contains("core"), "{w}");
        assert_eq!(w.matches("dualcam-warm").count(), 1, "{w}");
        assert_eq!(
            variant(&w, Mode::Warm, None, 2)
                .unwrap()
                .matches("dualcam-warm")
                .count(),
            1
        );
        assert!(!u.contains("dualcam-warm"));
    }

    #[test]
    fn the_shipped_rt_manifest_is_the_sim_set_on_the_pinned_plan() {
        let read = |f: &str| -> toml::Table {
            let p = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../deploy")
                .join(f);
            toml::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
        };
        let (sim, rt) = (read("sim.toml"), read("sim-rt.toml"));
        let (a, b) = (
            sim["service"].as_array().unwrap(),
            rt["service"].as_array().unwrap(),
        );
        assert_eq!(a.len(), b.len());
        for (s, r) in a.iter().zip(b) {
            let name = r["name"].as_str().unwrap();
            let (core, prio) = placement(name, r["binary"].as_str().unwrap(), 2);
            assert_eq!(
                (
                    r.get("core").and_then(|v| v.as_integer()),
                    r.get("priority").and_then(|v| v.as_integer())
                ),
                (Some(core as i64), Some(i64::from(prio))),
                "{name}: deploy/sim-rt.toml and bench pipeline's pinned plan differ"
            );
            // otherwise the same service as the default set's
            let mut r = r.as_table().unwrap().clone();
            r.remove("core");
            r.remove("priority");
            assert_eq!(
                s.as_table().unwrap(),
                &r,
                "{name} differs between the manifests"
            );
            assert!(
                s.get("core").is_none() && s.get("priority").is_none(),
                "{name}"
            );
        }
        let mut d = rt["deployment"].as_table().unwrap().clone();
        d.insert("name".into(), sim["deployment"]["name"].clone());
        assert_eq!(&d, sim["deployment"].as_table().unwrap());
    }
}
