//! `dualcam bench peers`: one synthetic five-stage pipeline (a 640×480 YUYV frame → blob
//! list → pose → command → actuation) run on three runtimes in the same run, on the same
//! cores: dualcam's (the one service shape over iceoryx2), raw iceoryx2 (a listener per
//! input), and dora-rs 1.1 (`dora run`, nodes with `dora-node-api`, the frame through dora's
//! shared memory). Every stage is its own process and does the same fixed work, or none
//! (the runtimes' cost alone), with the same code (the `dualcam-peers` crate).
//!
//! The runs are interleaved: each round runs every runtime at the trigger rate and then
//! unthrottled (the camera sends the next frame when the last stage has answered), in an
//! order that rotates from round to round, so that the machine's drift hits every runtime
//! alike. Per hop and end to end: p50/p99/p99.9/max; CPU per process over the measured
//! window (and dora's own `dora run` process: its daemon); the ratios to dualcam; the spread
//! of each round's p99.
//!
//! The dora side is built only when asked: `deploy/peers.sh` installs the `dora` CLI
//! (PyPI `dora-rs-cli`) and builds `tools/peers-dora`, which is outside the workspace.

mod stages;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow, bail};
use dualcam_peers::{
    Pace, SAMPLE_CHECK, SAMPLE_E2E, SAMPLE_SEQ, STAGE_NAMES, STAGES, StageReport, Work, WorkCheck,
    ready_path, report_path,
};
use dualcam_runtime::child::ChildGuard;
use dualcam_runtime::latency::Percentiles;
use dualcam_runtime::{IpcArgs, cleanup};
use hdrhistogram::Histogram;
use serde::Serialize;

pub use stages::{PeerStageArgs, run as run_stage};

/// Arguments of `dualcam bench peers`.
#[derive(Debug, clap::Args)]
pub struct BenchPeersArgs {
    /// Seconds at the trigger rate, per runtime per round.
    #[arg(long, default_value_t = 20.0, value_parser = positive_seconds)]
    pub duration: f64,
    /// Seconds unthrottled, per runtime per round (0: none).
    #[arg(long, default_value_t = 5.0, value_parser = seconds_or_zero)]
    pub unthrottled_duration: f64,
    /// Rounds; the runtimes' order rotates from round to round.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=50))]
    pub rounds: u32,
    /// The camera's trigger rate, Hz.
    #[arg(long, default_value_t = 30.0, value_parser = rate)]
    pub rate: f64,
    /// The stages' work, comma-separated: `fixed` (each stage's fixed work), `none` (the
    /// runtimes' cost alone); each is a section of the report.
    #[arg(long, value_delimiter = ',', default_value = "fixed,none", value_parser = Work::parse)]
    pub work: Vec<Work>,
    /// The runtimes to run, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "dualcam,raw,dora")]
    pub runtimes: Vec<PeerRuntime>,
    /// Pin stage k to the k-th core of this list (the list repeats); unpinned when absent.
    #[arg(long, value_delimiter = ',')]
    pub cores: Vec<usize>,
    /// Seconds every stage is given to connect before the first frame.
    #[arg(long, default_value_t = 1.0, value_parser = seconds_or_zero)]
    pub settle: f64,
    /// Messages left out at the start of every run (warm-up).
    #[arg(long, default_value_t = 10)]
    pub warmup: u64,
    /// The dora CLI [default: target/dora-pyenv/bin/dora beside this binary's target
    /// directory, else `dora` on PATH].
    #[arg(long)]
    pub dora: Option<PathBuf>,
    /// The dora node binary [default: dualcam-peers-dora beside this binary].
    #[arg(long)]
    pub dora_node: Option<PathBuf>,
    /// Write report.md and report.json into this directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Keep the run directory (stage logs, dataflow, reports) and print where it is.
    #[arg(long)]
    pub keep: bool,
}

fn positive_seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v <= 3600.0 => Ok(v),
        _ => Err(format!("`{s}`: expected seconds, 0 < s <= 3600")),
    }
}

fn seconds_or_zero(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(0.0) => Ok(0.0),
        _ => positive_seconds(s),
    }
}

fn rate(s: &str) -> Result<f64, String> {
    match Pace::parse(s)? {
        Pace::Rate(hz) => Ok(hz),
        Pace::Unthrottled => Err("the rate is in Hz (unthrottled runs are separate)".into()),
    }
}

/// A runtime the pipeline runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PeerRuntime {
    /// dualcam's service shape.
    Dualcam,
    /// Raw iceoryx2, a listener per input.
    Raw,
    /// dora-rs 1.1.
    Dora,
}

impl PeerRuntime {
    fn label(self) -> &'static str {
        match self {
            PeerRuntime::Dualcam => "dualcam",
            PeerRuntime::Raw => "raw iceoryx2",
            PeerRuntime::Dora => "dora-rs",
        }
    }
}

/// Where the dora side is, once found.
#[derive(Debug, Clone)]
struct Dora {
    cli: PathBuf,
    node: PathBuf,
    version: String,
}

/// Finds the dora CLI and the node binary, or says how to get them.
fn find_dora(a: &BenchPeersArgs) -> anyhow::Result<Dora> {
    let exe = std::env::current_exe().context("finding this binary")?;
    let bin_dir = exe.parent().map(Path::to_path_buf).unwrap_or_default();
    let how = "dora-rs is installed for this bench by `deploy/peers.sh` (the dora CLI from \
               PyPI `dora-rs-cli` 1.1.0 into target/dora-pyenv, and the nodes in \
               tools/peers-dora); or leave it out with `--runtimes dualcam,raw`";
    let cli = match &a.dora {
        Some(p) => p.clone(),
        None => {
            let beside = bin_dir
                .parent()
                .map(|t| t.join("dora-pyenv/bin/dora"))
                .filter(|p| p.is_file());
            beside.unwrap_or_else(|| PathBuf::from("dora"))
        }
    };
    let out = Command::new(&cli)
        .arg("--version")
        .output()
        .with_context(|| format!("running `{} --version`: {how}", cli.display()))?;
    let version = String::from_utf8_lossy(&out.stdout).trim().to_string();
    if !out.status.success() || !version.contains("1.1") {
        bail!(
            "`{} --version` said `{version}`, not dora 1.1: {how}",
            cli.display()
        );
    }
    let node = a
        .dora_node
        .clone()
        .unwrap_or_else(|| bin_dir.join("dualcam-peers-dora"));
    if !node.is_file() {
        bail!("the dora node binary {} is missing: {how}", node.display());
    }
    Ok(Dora { cli, node, version })
}

/// What one run (a runtime at a pace, one round) left.
#[derive(Debug)]
struct RunResult {
    reports: Vec<StageReport>,
    /// CPU seconds of `dora run` (its daemon) over the camera's window.
    daemon_cpu_s: Option<f64>,
}

/// Waits until every child of a run (its stages, or the one `dora run`) has ended, at most
/// `timeout`; `on_poll` is called every 10 ms meanwhile. The error names the child that
/// failed and the tail of its log; the caller's guards stop and reap whatever still runs.
fn wait_all(
    procs: &mut [ChildGuard],
    timeout: Duration,
    dir: &Path,
    mut on_poll: impl FnMut(),
) -> anyhow::Result<()> {
    let until = Instant::now() + timeout;
    let mut done = vec![false; procs.len()];
    while done.iter().any(|d| !d) {
        for (i, c) in procs.iter_mut().enumerate() {
            if done[i] {
                continue;
            }
            if let Some(status) = c.try_wait() {
                done[i] = true;
                if !status.success() {
                    let log = log_tail(&dir.join(format!("{}.log", c.name())));
                    bail!("{} failed ({status}):\n{log}", c.name());
                }
            }
        }
        if Instant::now() > until {
            bail!(
                "the run did not end within {:.0} s (its logs: {})",
                timeout.as_secs_f64(),
                dir.display()
            );
        }
        on_poll();
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(())
}

fn log_tail(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(15)..].join("\n")
}

fn log_file(dir: &Path, name: &str) -> anyhow::Result<(Stdio, Stdio)> {
    let path = dir.join(format!("{name}.log"));
    let f = std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?;
    Ok((f.try_clone()?.into(), f.into()))
}

/// The settings of one run.
#[derive(Debug, Clone)]
struct RunPlan {
    runtime: PeerRuntime,
    work: Work,
    pace: Pace,
    duration: f64,
    dir: PathBuf,
}

impl BenchPeersArgs {
    fn core_of(&self, stage: usize) -> Option<usize> {
        (!self.cores.is_empty()).then(|| self.cores[stage % self.cores.len()])
    }

    fn timeout(&self, p: &RunPlan) -> Duration {
        Duration::from_secs_f64(self.settle + p.duration + 60.0)
    }
}

/// One run on dualcam's runtime or raw iceoryx2: the stages start from the last, each once
/// the one after it is ready, so no frame is sent before its whole path is connected.
fn run_iceoryx2(a: &BenchPeersArgs, p: &RunPlan, ipc: &IpcArgs) -> anyhow::Result<RunResult> {
    let exe = std::env::current_exe().context("finding this binary")?;
    let runtime = match p.runtime {
        PeerRuntime::Dualcam => "dualcam",
        _ => "raw",
    };
    let mut children: Vec<ChildGuard> = Vec::new();
    for stage in (0..STAGES).rev() {
        let name = format!("stage-{stage}");
        let (out, err) = log_file(&p.dir, &name)?;
        let mut cmd = Command::new(&exe);
        cmd.args(["bench", "peer-stage", "--runtime", runtime])
            .args(["--stage", &stage.to_string()])
            .args(["--work", p.work.as_str()])
            .args(["--pace", &p.pace.as_string()])
            .args(["--duration", &p.duration.to_string()])
            .args(["--settle", &a.settle.to_string()])
            .arg("--dir")
            .arg(&p.dir)
            .args(ipc.to_args())
            .stdout(out)
            .stderr(err);
        if let Some(c) = a.core_of(stage) {
            cmd.args(["--core", &c.to_string()]);
        }
        let child = ChildGuard::spawn(&name, &mut cmd)
            .with_context(|| format!("starting {name} of {runtime}"))?;
        children.push(child);
        wait_ready(children.last_mut().expect("just pushed"), &p.dir, stage)?;
    }
    wait_all(&mut children, a.timeout(p), &p.dir, || {})?;
    Ok(RunResult {
        reports: read_reports(&p.dir)?,
        daemon_cpu_s: None,
    })
}

/// Waits for stage `stage` (its process `child`) to mark its ports open.
fn wait_ready(child: &mut ChildGuard, dir: &Path, stage: usize) -> anyhow::Result<()> {
    let until = Instant::now() + Duration::from_secs(60);
    let mark = ready_path(dir, stage);
    while !mark.exists() {
        let name = child.name().to_string();
        if let Some(status) = child.try_wait() {
            let log = log_tail(&dir.join(format!("{name}.log")));
            bail!("{name} ended before it was ready ({status}):\n{log}");
        }
        if Instant::now() > until {
            bail!(
                "stage {stage} was not ready within 60 s (its log: {name}.log in {})",
                dir.display()
            );
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(())
}

/// The dataflow of one dora run: the five nodes, each told its stage by its environment.
fn dataflow(a: &BenchPeersArgs, p: &RunPlan, node: &Path) -> String {
    use std::fmt::Write;
    const OUTPUTS: [&str; STAGES] = ["frame", "blobs", "pose", "command", "done"];
    let mut y = String::from("nodes:\n");
    for stage in 0..STAGES {
        let spec = dualcam_peers::RunSpec {
            stage,
            work: p.work,
            pace: p.pace,
            duration_s: p.duration,
            settle_s: a.settle,
            core: a.core_of(stage),
            dir: p.dir.clone(),
        };
        let _ = writeln!(y, "  - id: {}", STAGE_NAMES[stage]);
        let _ = writeln!(y, "    path: {}", yaml_str(&node.display().to_string()));
        let input = match stage {
            0 if p.pace == Pace::Unthrottled => Some(("done", STAGES - 1)),
            0 => None,
            s => Some((OUTPUTS[s - 1], s - 1)),
        };
        if let Some((id, from)) = input {
            let _ = writeln!(
                y,
                "    inputs:\n      {id}: {}/{}",
                STAGE_NAMES[from], OUTPUTS[from]
            );
        }
        let _ = writeln!(y, "    outputs:\n      - {}", OUTPUTS[stage]);
        let _ = writeln!(y, "    env:");
        for (k, v) in spec.to_env() {
            let _ = writeln!(y, "      {k}: {}", yaml_str(&v));
        }
    }
    y
}

/// A YAML double-quoted string.
fn yaml_str(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}

/// One run on dora: `dora run` of the dataflow; the CPU of `dora run` itself (the daemon
/// that routes every message) is read over the camera's window.
fn run_dora(a: &BenchPeersArgs, p: &RunPlan, dora: &Dora) -> anyhow::Result<RunResult> {
    let flow = p.dir.join("dataflow.yml");
    std::fs::write(&flow, dataflow(a, p, &dora.node))
        .with_context(|| format!("writing {}", flow.display()))?;
    let (out, err) = log_file(&p.dir, "dora")?;
    let segments_before = zenoh_segments();
    let child = ChildGuard::spawn(
        "dora",
        Command::new(&dora.cli)
            .arg("run")
            .arg(&flow)
            .current_dir(&p.dir)
            .stdout(out)
            .stderr(err),
    )
    .with_context(|| format!("starting `{} run`", dora.cli.display()))?;
    let pid = child.pid();
    let mut children = [child];
    // the window: from the camera's first frame (its ready mark comes just before its
    // settle time ends) to its report
    let (mut first, mut last) = (None::<f64>, None::<f64>);
    let started = ready_path(&p.dir, 0);
    let camera_report = report_path(&p.dir, 0);
    let settle_ns = (a.settle * 1e9) as u64;
    let mut ready_at = None;
    wait_all(&mut children, a.timeout(p), &p.dir, || {
        if ready_at.is_none() && started.exists() {
            ready_at = Some(dualcam_peers::now_ns());
        }
        if first.is_none() && ready_at.is_some_and(|t| dualcam_peers::now_ns() >= t + settle_ns) {
            first = dualcam_runtime::proc::cpu_seconds(pid);
        }
        if last.is_none() && camera_report.exists() {
            last = dualcam_runtime::proc::cpu_seconds(pid);
        }
    })?;
    // dora's Zenoh leaves its shared-memory segments behind when its nodes end
    remove_orphan_segments(&segments_before);
    Ok(RunResult {
        reports: read_reports(&p.dir)?,
        daemon_cpu_s: first.zip(last).map(|(f, l)| (l - f).max(0.0)),
    })
}

/// Zenoh's shared-memory segments in /dev/shm (`<id>.zenoh`).
fn zenoh_segments() -> std::collections::BTreeSet<String> {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.ends_with(".zenoh"))
                .collect()
        })
        .unwrap_or_default()
}

/// Removes the Zenoh segments made since `before` that no process maps any more (a segment
/// another Zenoh process still uses is left alone).
fn remove_orphan_segments(before: &std::collections::BTreeSet<String>) {
    let new: Vec<String> = zenoh_segments().difference(before).cloned().collect();
    if new.is_empty() {
        return;
    }
    let mut mapped = String::new();
    if let Ok(procs) = std::fs::read_dir("/proc") {
        for p in procs.flatten() {
            if let Ok(m) = std::fs::read_to_string(p.path().join("maps")) {
                mapped.push_str(&m);
            }
        }
    }
    for name in new {
        let path = format!("/dev/shm/{name}");
        if !mapped.contains(&path) {
            let _ = std::fs::remove_file(&path);
        }
    }
}

fn read_reports(dir: &Path) -> anyhow::Result<Vec<StageReport>> {
    (0..STAGES)
        .map(|s| {
            let path = report_path(dir, s);
            let text = std::fs::read_to_string(&path).with_context(|| {
                format!(
                    "stage {s} ({}) left no report {} (its log is beside it)",
                    STAGE_NAMES[s],
                    path.display()
                )
            })?;
            serde_json::from_str(&text).with_context(|| format!("reading {}", path.display()))
        })
        .collect()
}

/// Everything measured of one runtime at one pace, over the rounds.
#[derive(Debug)]
struct Tally {
    /// Per [`HOP_NAMES`] (ns).
    hists: Vec<Histogram<u64>>,
    /// Each round's end-to-end p99 (µs).
    round_p99_us: Vec<f64>,
    cpu_s: [f64; STAGES],
    active_s: [f64; STAGES],
    /// None when a run's window was not seen (the camera's marks).
    daemon_cpu_s: Option<f64>,
    sent: u64,
    received: u64,
    lost: u64,
    /// Messages whose work checksum was recomputed and matched, and those where it did not.
    work: WorkCheck,
    work_checked: u64,
    work_wrong: u64,
}

impl Tally {
    fn new(work: Work) -> anyhow::Result<Self> {
        Ok(Self {
            hists: (0..HOP_NAMES.len())
                .map(|_| Histogram::new_with_bounds(1, 60_000_000_000, 3))
                .collect::<Result<_, _>>()?,
            round_p99_us: Vec::new(),
            cpu_s: [0.0; STAGES],
            active_s: [0.0; STAGES],
            daemon_cpu_s: Some(0.0),
            sent: 0,
            received: 0,
            lost: 0,
            work: WorkCheck::new(work),
            work_checked: 0,
            work_wrong: 0,
        })
    }

    fn add(&mut self, r: &RunResult, warmup: u64) -> anyhow::Result<()> {
        let mut e2e = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
        let last = &r.reports[STAGES - 1];
        for s in last.samples.iter().filter(|s| s[SAMPLE_SEQ] >= warmup) {
            for (h, v) in self.hists.iter_mut().zip(s.iter()) {
                h.record((*v).max(1))?;
            }
            e2e.record(s[SAMPLE_E2E].max(1))?;
        }
        // every message, warm-up included, had its stages' work done on it
        for s in &last.samples {
            if s[SAMPLE_CHECK] == self.work.expected(s[SAMPLE_SEQ]) {
                self.work_checked += 1;
            } else {
                self.work_wrong += 1;
            }
        }
        self.round_p99_us
            .push(e2e.value_at_quantile(0.99) as f64 / 1e3);
        for (i, rep) in r.reports.iter().enumerate() {
            self.cpu_s[i] += rep.cpu_s;
            self.active_s[i] += rep.active_s;
            self.lost += rep.lost;
        }
        self.daemon_cpu_s = self.daemon_cpu_s.zip(r.daemon_cpu_s).map(|(a, b)| a + b);
        self.sent += r.reports[0].handled;
        self.received += last.handled;
        Ok(())
    }
}

/// The report's figures of one runtime at one pace.
#[derive(Debug, Serialize)]
struct Row {
    runtime: PeerRuntime,
    /// `hop 0→1` … `end to end`, µs.
    latency_us: BTreeMap<String, Percentiles>,
    /// CPU per process over the measured window, % of one core (`dora run` included for
    /// dora: the daemon).
    cpu_percent: BTreeMap<String, f64>,
    cpu_total_percent: f64,
    /// Each round's end-to-end p99, µs.
    round_p99_us: Vec<f64>,
    sent: u64,
    received: u64,
    lost: u64,
    /// Messages whose checksum of the stages' work was recomputed after the run and
    /// matched (every received one, when every stage did its work on every message), and
    /// those where it did not.
    work_checked: u64,
    work_wrong: u64,
    /// Messages per second through the whole pipeline (unthrottled: its throughput).
    rate_hz: f64,
}

/// What a [`dualcam_peers::Sample`] holds, in its order (the sequence number aside).
const HOP_NAMES: [&str; STAGES + 1] = [
    "trigger→camera sent",
    "camera→tracker",
    "tracker→pose",
    "pose→control",
    "control→actuate",
    "end to end",
];

fn row(runtime: PeerRuntime, t: &Tally) -> Row {
    let latency_us = HOP_NAMES
        .iter()
        .zip(&t.hists)
        .map(|(n, h)| (n.to_string(), Percentiles::of(h)))
        .collect();
    let window = t.active_s[0].max(1e-9);
    let mut cpu_percent: BTreeMap<String, f64> = STAGE_NAMES
        .iter()
        .zip(t.cpu_s)
        .map(|(n, c)| (n.to_string(), 100.0 * c / window))
        .collect();
    if runtime == PeerRuntime::Dora
        && let Some(d) = t.daemon_cpu_s
    {
        cpu_percent.insert("dora daemon".into(), 100.0 * d / window);
    }
    Row {
        runtime,
        latency_us,
        cpu_total_percent: cpu_percent.values().sum(),
        cpu_percent,
        round_p99_us: t.round_p99_us.clone(),
        sent: t.sent,
        received: t.received,
        lost: t.lost,
        work_checked: t.work_checked,
        work_wrong: t.work_wrong,
        rate_hz: t.received as f64 / window,
    }
}

/// The whole report.
#[derive(Debug, Serialize)]
struct Report {
    command: String,
    machine: String,
    versions: String,
    rounds: u32,
    cores: String,
    /// Each work at each pace, with a row per runtime.
    sections: Vec<Section>,
}

/// One work at one pace.
#[derive(Debug, Serialize)]
struct Section {
    work: Work,
    /// `30 Hz` or `unthrottled`.
    pace: String,
    /// Seconds per runtime per round.
    seconds: f64,
    rows: Vec<Row>,
}

pub fn run(a: BenchPeersArgs) -> anyhow::Result<()> {
    let mut runtimes = a.runtimes.clone();
    runtimes.sort();
    runtimes.dedup();
    if runtimes.is_empty() {
        bail!("--runtimes names none of dualcam, raw, dora");
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if let Some(c) = a.cores.iter().find(|c| **c >= cores) {
        bail!(
            "--cores names core {c}; this machine has cores 0..{}",
            cores - 1
        );
    }
    let dora = if runtimes.contains(&PeerRuntime::Dora) {
        Some(find_dora(&a)?)
    } else {
        None
    };
    let root = std::env::temp_dir().join(format!("dualcam-bench-peers-{}", std::process::id()));
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    let result = run_rounds(&a, &runtimes, dora.as_ref(), &root);
    if a.keep || result.is_err() {
        eprintln!("bench peers: the runs' logs are in {}", root.display());
    } else {
        let _ = std::fs::remove_dir_all(&root);
    }
    let report = result?;
    let md = markdown(&report);
    print!("{md}");
    if let Some(out) = &a.out {
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        std::fs::write(out.join("report.md"), &md)?;
        std::fs::write(
            out.join("report.json"),
            serde_json::to_string_pretty(&report)?,
        )?;
        println!("\nwrote {}/report.md and report.json", out.display());
    }
    Ok(())
}

fn run_rounds(
    a: &BenchPeersArgs,
    runtimes: &[PeerRuntime],
    dora: Option<&Dora>,
    root: &Path,
) -> anyhow::Result<Report> {
    let mut paces = vec![(Pace::Rate(a.rate), a.duration)];
    if a.unthrottled_duration > 0.0 {
        paces.push((Pace::Unthrottled, a.unthrottled_duration));
    }
    let mut works = a.work.clone();
    works.dedup();
    let conditions: Vec<(Work, Pace, f64)> = works
        .iter()
        .flat_map(|w| paces.iter().map(|(p, d)| (*w, *p, *d)))
        .collect();
    let mut tallies: Vec<Vec<Tally>> = conditions
        .iter()
        .map(|(work, _, _)| runtimes.iter().map(|_| Tally::new(*work)).collect())
        .collect::<anyhow::Result<_>>()?;
    let per_run: f64 = conditions.iter().map(|(_, _, d)| d + a.settle + 1.0).sum();
    let bar = crate::util::progress(
        u64::from(a.rounds) * runtimes.len() as u64 * conditions.len() as u64,
        &format!(
            "bench peers (~{:.0} s)",
            per_run * f64::from(a.rounds) * runtimes.len() as f64
        ),
    );
    let mut n = 0;
    for round in 0..a.rounds {
        for (pi, (work, pace, duration)) in conditions.iter().enumerate() {
            for k in 0..runtimes.len() {
                let ri = (k + round as usize) % runtimes.len();
                let runtime = runtimes[ri];
                n += 1;
                let plan = RunPlan {
                    runtime,
                    work: *work,
                    pace: *pace,
                    duration: *duration,
                    dir: root.join(format!(
                        "{n:03}-{}-{}-{}",
                        runtime.label().replace(' ', "-"),
                        work.as_str(),
                        pace.as_string()
                    )),
                };
                std::fs::create_dir_all(&plan.dir)?;
                let what = format!(
                    "round {} of {}, {} at {} with work {}",
                    round + 1,
                    a.rounds,
                    runtime.label(),
                    pace_label(*pace),
                    work.as_str()
                );
                let result = match (runtime, dora) {
                    (PeerRuntime::Dora, Some(d)) => run_dora(a, &plan, d),
                    (PeerRuntime::Dora, None) => Err(anyhow!("dora was not found")),
                    _ => {
                        let ipc = IpcArgs::isolated(
                            &format!("peers{}-{n}", std::process::id()),
                            root.join(format!("iox-{n}/")),
                        );
                        let r = run_iceoryx2(a, &plan, &ipc);
                        cleanup::remove_deployment_files(&ipc);
                        r
                    }
                }
                .with_context(|| what.clone())?;
                tallies[pi][ri].add(&result, a.warmup)?;
                bar.inc(1);
            }
        }
    }
    bar.finish_and_clear();
    let mut versions = crate::util::versions();
    if let Some(d) = dora {
        versions.push_str(&format!(", {} (CLI), dora-node-api 1.1.0", d.version));
    }
    Ok(Report {
        command: crate::util::command_line(),
        machine: crate::util::machine_description(),
        versions,
        rounds: a.rounds,
        cores: if a.cores.is_empty() {
            "unpinned".into()
        } else {
            format!("stage k on core {:?}[k mod {}]", a.cores, a.cores.len())
        },
        sections: conditions
            .iter()
            .zip(&tallies)
            .map(|((work, pace, d), ts)| Section {
                work: *work,
                pace: pace_label(*pace),
                seconds: *d,
                rows: runtimes.iter().zip(ts).map(|(r, t)| row(*r, t)).collect(),
            })
            .collect(),
    })
}

fn pace_label(p: Pace) -> String {
    match p {
        Pace::Rate(hz) => format!("{hz} Hz"),
        Pace::Unthrottled => "unthrottled".into(),
    }
}

fn markdown(r: &Report) -> String {
    use std::fmt::Write;
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# dualcam bench peers\n\nMade by `{}` on {}; {}.\n\nFive stages, each its own process: \
         a 640×480 YUYV frame (614 KB) → blob list → pose → command → actuation (256 B \
         messages). Work: `fixed` is each stage's fixed work (the camera writes every pixel, \
         the tracker reads every pixel, pose and control do a fixed amount of arithmetic), \
         `none` only the stamps. {} rounds, interleaved (the runtimes' order rotates); cores: \
         {}. dora 1.1's nodes publish to each other over Zenoh, through shared memory from \
         4096 B (the frame), the `dora run` process being the daemon. Latencies in µs; a hop is from the sender's stamp just before it sends to the \
         receiver's just after it receives; `trigger→camera sent` is the camera's own wake-up at \
         its trigger (and, with work, its writing of the frame); end to end is from the \
         trigger to the last stage's receipt. Every camera sleeps to its trigger with a 1 ns \
         timer slack (dualcam's precise tick does the same). CPU is % of one core per process over the measured window.\n",
        r.command, r.machine, r.versions, r.rounds, r.cores
    );
    for Section {
        work,
        pace,
        seconds,
        rows,
    } in &r.sections
    {
        let _ = writeln!(
            md,
            "## {pace}, work {} ({seconds} s per runtime per round)\n",
            work.as_str()
        );
        let _ = writeln!(
            md,
            "| runtime | end-to-end p50 | p99 | p99.9 | max | samples | lost | work checked | msgs/s | round p99s |\n|---|---|---|---|---|---|---|---|---|---|"
        );
        for row in rows {
            let e = row.latency_us["end to end"];
            let rounds: Vec<String> = row.round_p99_us.iter().map(|v| format!("{v:.0}")).collect();
            let _ = writeln!(
                md,
                "| {} | {:.1} | {:.1} | {:.1} | {:.1} | {} | {} | {} of {} | {:.1} | {} |",
                row.runtime.label(),
                e.p50,
                e.p99,
                e.p999,
                e.max,
                e.count,
                row.lost + row.sent.saturating_sub(row.received),
                row.work_checked,
                row.work_checked + row.work_wrong,
                row.rate_hz,
                rounds.join(", ")
            );
        }
        let _ = writeln!(md, "\nPer hop, p50 / p99 / p99.9 / max:\n");
        let _ = writeln!(
            md,
            "| runtime | {} |\n|---|---|---|---|---|---|",
            HOP_NAMES[..STAGES].join(" | ")
        );
        for row in rows {
            let cells: Vec<String> = HOP_NAMES[..STAGES]
                .iter()
                .map(|h| {
                    let p = row.latency_us[*h];
                    format!("{:.1} / {:.1} / {:.1} / {:.1}", p.p50, p.p99, p.p999, p.max)
                })
                .collect();
            let _ = writeln!(md, "| {} | {} |", row.runtime.label(), cells.join(" | "));
        }
        let _ = writeln!(md, "\nCPU, % of one core:\n");
        let _ = writeln!(
            md,
            "| runtime | {} | daemon | total |\n|---|---|---|---|---|---|---|---|",
            STAGE_NAMES.join(" | ")
        );
        for row in rows {
            let cells: Vec<String> = STAGE_NAMES
                .iter()
                .map(|s| format!("{:.2}", row.cpu_percent[*s]))
                .collect();
            let daemon = row.cpu_percent.get("dora daemon").map_or(
                if row.runtime == PeerRuntime::Dora {
                    "not measured"
                } else {
                    "–"
                }
                .to_string(),
                |v| format!("{v:.2}"),
            );
            let _ = writeln!(
                md,
                "| {} | {} | {daemon} | {:.2} |",
                row.runtime.label(),
                cells.join(" | "),
                row.cpu_total_percent
            );
        }
        if let Some(base) = rows.iter().find(|r| r.runtime == PeerRuntime::Dualcam) {
            let _ = writeln!(
                md,
                "\nRatios to dualcam (end to end, and the mean hop p50):\n"
            );
            for row in rows.iter().filter(|r| r.runtime != PeerRuntime::Dualcam) {
                let (e, b) = (row.latency_us["end to end"], base.latency_us["end to end"]);
                let hop50 = |r: &Row| {
                    // the four hops between stages (not the camera's own wake-up)
                    HOP_NAMES[1..STAGES]
                        .iter()
                        .map(|h| r.latency_us[*h].p50)
                        .sum::<f64>()
                        / (STAGES - 1) as f64
                };
                let _ = writeln!(
                    md,
                    "- {} / dualcam: p50 {:.2}×, p99 {:.2}×, p99.9 {:.2}×, max {:.2}×; hop p50 {:.2}×; CPU {:.2}×",
                    row.runtime.label(),
                    e.p50 / b.p50,
                    e.p99 / b.p99,
                    e.p999 / b.p999,
                    e.max / b.max,
                    hop50(row) / hop50(base),
                    row.cpu_total_percent / base.cpu_total_percent.max(1e-9)
                );
            }
        }
        let _ = writeln!(md);
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(cores: Vec<usize>) -> BenchPeersArgs {
        BenchPeersArgs {
            duration: 2.0,
            unthrottled_duration: 1.0,
            rounds: 1,
            rate: 30.0,
            work: vec![Work::Fixed],
            runtimes: vec![PeerRuntime::Dora],
            cores,
            settle: 0.5,
            warmup: 0,
            dora: None,
            dora_node: None,
            out: None,
            keep: false,
        }
    }

    #[test]
    fn the_dataflow_chains_the_stages_and_answers_the_camera_only_unthrottled() {
        let a = args(vec![1]);
        let plan = |pace| RunPlan {
            runtime: PeerRuntime::Dora,
            work: Work::Fixed,
            pace,
            duration: 2.0,
            dir: "/tmp/run \"x\"".into(),
        };
        let y = dataflow(&a, &plan(Pace::Rate(30.0)), Path::new("/opt/node"));
        for wire in [
            "frame: camera/frame",
            "blobs: tracker/blobs",
            "pose: pose/pose",
            "command: control/command",
        ] {
            assert!(y.contains(wire), "{wire} missing in\n{y}");
        }
        assert!(!y.contains("done: actuate/done"), "{y}");
        assert!(y.contains(r#"DUALCAM_PEERS_DIR: "/tmp/run \"x\"""#), "{y}");
        assert_eq!(y.matches("DUALCAM_PEERS_CORE: \"1\"").count(), STAGES);
        let y = dataflow(&a, &plan(Pace::Unthrottled), Path::new("/opt/node"));
        assert!(y.contains("done: actuate/done"), "{y}");
        assert!(y.contains("DUALCAM_PEERS_PACE: \"unthrottled\""), "{y}");
    }

    #[test]
    fn cores_repeat_over_the_stages() {
        let a = args(vec![0, 1]);
        let got: Vec<_> = (0..STAGES).map(|s| a.core_of(s)).collect();
        assert_eq!(got, vec![Some(0), Some(1), Some(0), Some(1), Some(0)]);
        assert_eq!(args(vec![]).core_of(3), None);
    }

    #[test]
    fn a_tally_leaves_out_the_warm_up_and_counts_losses() {
        let mut samples = Vec::new();
        for seq in 0..20u64 {
            samples.push([
                5_000,
                10_000,
                20_000,
                30_000,
                40_000,
                1_000_000 + seq * 100_000,
                seq,
                // without work the checksum stays 0; one message says otherwise
                u64::from(seq == 3),
            ]);
        }
        let rep = |stage, handled, lost, samples| StageReport {
            stage,
            handled,
            lost,
            cpu_s: 0.1,
            active_s: 2.0,
            samples,
        };
        let r = RunResult {
            reports: vec![
                rep(0, 21, 1, vec![]),
                rep(1, 20, 0, vec![]),
                rep(2, 20, 0, vec![]),
                rep(3, 20, 0, vec![]),
                rep(4, 20, 0, samples),
            ],
            daemon_cpu_s: Some(0.2),
        };
        let mut t = Tally::new(Work::None).unwrap();
        t.add(&r, 10).unwrap();
        assert_eq!(t.hists[SAMPLE_E2E].len(), 10);
        // seq 10 (2 ms) is the first kept; seq 9 (1.9 ms) is warm-up
        let min = t.hists[SAMPLE_E2E].min();
        assert!(min > 1_950_000, "{min}");
        let row = row(PeerRuntime::Dora, &t);
        assert_eq!((row.sent, row.received, row.lost), (21, 20, 1));
        assert_eq!((row.work_checked, row.work_wrong), (19, 1));
        assert!((row.cpu_percent["camera"] - 5.0).abs() < 1e-9);
        assert!((row.cpu_percent["dora daemon"] - 10.0).abs() < 1e-9);
        assert!((row.cpu_total_percent - 35.0).abs() < 1e-9);
        assert!((row.latency_us["tracker→pose"].p50 - 20.0).abs() < 0.1);
    }
}
