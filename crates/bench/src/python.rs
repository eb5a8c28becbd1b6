//! `dualcam bench python`: a controller written in Python against the Rust PD, in one run.
//!
//! One set flies the hover mission of `--manifest`. Its controller is first swapped to the
//! Rust PD, which flies a phase of `--phase-s`. Then the Python law of `--script` (default
//! the PD of `python/examples/pd.py`, the same equations and gains) is swapped in and flies a
//! phase as long. For each phase, from the transmitted commands' traces:
//!
//! - **end to end**: capture → transmitted, p50 and p99;
//! - **controller**: estimated → controlled (the pose's publish to the command's: the law,
//!   the message handling and the wake-up), p50 and p99;
//! - **CPU**: the flying controller process's, share of one core.
//!
//! Then `--swaps` more swaps alternate Rust and Python. Over all of them it counts the frames
//! with no command transmitted (missed cycles), those transmitted twice, and the failsafe's
//! actuations. The ratios are Python over Rust, measured in the same run.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use dualcam_ipc::{Actuation, names};
use dualcam_runtime::{Qos, open_subscriber};
use iceoryx2::prelude::*;

use crate::failover::percentile;
use crate::set::{Truth, hover_manifest, join_run, start_up};

/// Arguments of `dualcam bench python`.
#[derive(Debug, clap::Args)]
pub struct BenchPythonArgs {
    /// The manifest (flown with the hover mission).
    #[arg(long, default_value = "deploy/sim.toml")]
    pub manifest: PathBuf,
    /// The Python controller.
    #[arg(long, default_value = "python/examples/pd.py")]
    pub script: PathBuf,
    /// Each measured phase (Rust PD, then Python), s.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=3600))]
    pub phase_s: u64,
    /// Swaps after the two phases, alternating Python → Rust → Python …
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(0..=1000))]
    pub swaps: u32,
    /// Where the run directories go.
    #[arg(long, default_value = "runs/bench-python")]
    pub runs: PathBuf,
}

/// What the transmitter sent, as it comes.
struct Sent {
    sub: dualcam_runtime::EventSubscriber<Actuation>,
    _node: Node<ipc::Service>,
    /// (seq, generation, capture, estimated, controlled, transmitted) of each forwarded
    /// command; failsafe actuations counted apart.
    rows: Vec<(u64, u32, [u64; 4])>,
    failsafe: u64,
}

impl Sent {
    fn of_run(dir: &Path) -> anyhow::Result<Self> {
        let (ipc, node) = join_run(dir)?;
        let sub = open_subscriber(
            &node,
            &ipc.deployment,
            names::TRANSMITTED,
            Qos::STREAM,
            None,
        )?;
        Ok(Self {
            sub,
            _node: node,
            rows: Vec::new(),
            failsafe: 0,
        })
    }

    fn drain(&mut self) {
        let (rows, failsafe) = (&mut self.rows, &mut self.failsafe);
        self.sub.drain(|a| {
            if a.phase >= dualcam_ipc::TransmitterPhase::FailsafeHold as u8 {
                *failsafe += 1;
            }
            let t = &a.trace;
            if t.capture_ns != 0 {
                rows.push((
                    t.seq,
                    a.generation,
                    [
                        t.capture_ns,
                        t.estimated_ns,
                        t.controlled_ns,
                        t.transmitted_ns,
                    ],
                ));
            }
        });
    }

    /// Drains for `d`, keeping the vehicle's worst hover error.
    fn watch(&mut self, truth: &Truth, d: Duration) -> f64 {
        let t = Instant::now();
        let mut worst = 0.0f64;
        while t.elapsed() < d {
            self.drain();
            worst = worst.max(truth.worst().unwrap_or(0.0));
            std::thread::sleep(Duration::from_millis(10));
        }
        self.drain();
        worst
    }
}

/// One phase's figures.
#[derive(Debug, Default, serde::Serialize)]
struct Phase {
    frames: usize,
    e2e_p50_us: f64,
    e2e_p99_us: f64,
    controller_p50_us: f64,
    controller_p99_us: f64,
    cpu_share: f64,
    worst_cm: f64,
}

fn phase_of(rows: &[(u64, u32, [u64; 4])], generation: u32, cpu: f64, worst: f64) -> Phase {
    let mine: Vec<&[u64; 4]> = rows
        .iter()
        .filter(|r| r.1 == generation)
        .map(|r| &r.2)
        .collect();
    let us = |a: u64, b: u64| b.saturating_sub(a) as f64 * 1e-3;
    let mut e2e: Vec<f64> = mine.iter().map(|s| us(s[0], s[3])).collect();
    let mut ctl: Vec<f64> = mine
        .iter()
        .filter(|s| s[1] != 0 && s[2] != 0)
        .map(|s| us(s[1], s[2]))
        .collect();
    e2e.sort_by(f64::total_cmp);
    ctl.sort_by(f64::total_cmp);
    Phase {
        frames: mine.len(),
        e2e_p50_us: percentile(&e2e, 0.5),
        e2e_p99_us: percentile(&e2e, 0.99),
        controller_p50_us: percentile(&ctl, 0.5),
        controller_p99_us: percentile(&ctl, 0.99),
        cpu_share: cpu,
        worst_cm: worst * 100.0,
    }
}

/// `dualcam swap ARGS --json --run DIR` (this executable); the report. The transmitted
/// commands are drained meanwhile (a swap takes a second or two; the queue holds four).
fn swap(dir: &Path, args: &[&str], sent: &mut Sent) -> anyhow::Result<serde_json::Value> {
    let mut child = std::process::Command::new(std::env::current_exe()?)
        .arg("swap")
        .args(args)
        .args(["--json", "--run"])
        .arg(dir)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()?;
    while child.try_wait()?.is_none() {
        sent.drain();
        std::thread::sleep(Duration::from_millis(5));
    }
    let out = child.wait_with_output()?;
    sent.drain();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let report: serde_json::Value = stdout
        .lines()
        .last()
        .and_then(|l| serde_json::from_str(l).ok())
        .unwrap_or_default();
    if !out.status.success() {
        bail!(
            "dualcam swap {}: {}",
            args.join(" "),
            report["message"].as_str().unwrap_or_default()
        );
    }
    Ok(report)
}

/// Measures a phase of the generation the swap `r` started.
fn measure(sent: &mut Sent, truth: &Truth, r: &serde_json::Value, secs: u64) -> Phase {
    let generation = r["new_generation"].as_u64().unwrap_or(0) as u32;
    let pid = r["pid"].as_u64().unwrap_or(0) as u32;
    // the swap's tail (the old generation's last frames) is not the phase's
    sent.watch(truth, Duration::from_millis(500));
    sent.rows.clear();
    let cpu0 = dualcam_runtime::proc::cpu_seconds(pid);
    let t = Instant::now();
    let worst = sent.watch(truth, Duration::from_secs(secs));
    let wall = t.elapsed().as_secs_f64();
    let cpu = match (cpu0, dualcam_runtime::proc::cpu_seconds(pid)) {
        (Some(a), Some(b)) => (b - a) / wall,
        _ => f64::NAN,
    };
    phase_of(&sent.rows, generation, cpu, worst)
}

/// Runs `dualcam bench python`.
pub fn run(a: BenchPythonArgs) -> anyhow::Result<()> {
    let script = std::fs::canonicalize(&a.script)
        .with_context(|| format!("--script {}: no such file", a.script.display()))?;
    let script = script.to_string_lossy().into_owned();
    let set = hover_manifest(&a.manifest, &a.runs)?;
    let (mut up, dir) = start_up(&set.path, &a.runs, "the hover set")?;
    let result = (|| -> anyhow::Result<serde_json::Value> {
        let truth = Truth::of_run(&dir)?;
        let mut sent = Sent::of_run(&dir)?;
        truth.settle_within(0.1, Duration::from_secs(90))?;
        eprintln!("bench python: hovering; the Rust PD flies {} s", a.phase_s);
        let r = swap(&dir, &["--controller", "pd"], &mut sent)?;
        let rust = measure(&mut sent, &truth, &r, a.phase_s);
        eprintln!("bench python: the Python law flies {} s", a.phase_s);
        let r = swap(&dir, &["--python", &script], &mut sent)?;
        let python = measure(&mut sent, &truth, &r, a.phase_s);
        // the swaps: every frame from a second before the first to a second after the last
        sent.rows.clear();
        let mut switches = Vec::new();
        for k in 0..a.swaps {
            let r = if k % 2 == 0 {
                swap(&dir, &["--controller", "pd"], &mut sent)?
            } else {
                swap(&dir, &["--python", &script], &mut sent)?
            };
            switches.push(r["switch_seq"].as_u64().unwrap_or(0));
            sent.watch(&truth, Duration::from_millis(300));
        }
        sent.watch(&truth, Duration::from_secs(1));
        let (mut missed, mut twice) = (0u64, 0u64);
        if let (Some(&first), Some(&last)) = (switches.first(), switches.last()) {
            let mut count: std::collections::BTreeMap<u64, u32> = Default::default();
            for (seq, _, _) in &sent.rows {
                *count.entry(*seq).or_default() += 1;
            }
            for q in first.saturating_sub(30)..=last + 30 {
                match count.get(&q) {
                    None => missed += 1,
                    Some(n) if *n > 1 => twice += 1,
                    _ => {}
                }
            }
        }
        Ok(serde_json::json!({
            "rust_pd": rust,
            "python": python,
            "ratio_e2e_p50": python.e2e_p50_us / rust.e2e_p50_us,
            "ratio_e2e_p99": python.e2e_p99_us / rust.e2e_p99_us,
            "ratio_controller_p50": python.controller_p50_us / rust.controller_p50_us,
            "ratio_cpu": python.cpu_share / rust.cpu_share,
            "swaps": a.swaps,
            "missed_cycles": missed,
            "transmitted_twice": twice,
            "failsafe_actuations": sent.failsafe,
        }))
    })();
    let stopped = up.stop(Duration::from_secs(20));
    let v = result?;
    stopped.context("stopping the set")?;
    let row = |name: &str, k: &str, scale: f64, unit: &str| {
        let (r, p) = (
            v["rust_pd"][k].as_f64().unwrap_or(f64::NAN) * scale,
            v["python"][k].as_f64().unwrap_or(f64::NAN) * scale,
        );
        println!("{name:<28} {r:>10.1} {p:>10.1} {:>8.2}×  {unit}", p / r);
    };
    println!(
        "{:<28} {:>10} {:>10} {:>9}",
        "", "Rust PD", "Python", "ratio"
    );
    row("end to end p50", "e2e_p50_us", 1.0, "µs");
    row("end to end p99", "e2e_p99_us", 1.0, "µs");
    row(
        "controller p50",
        "controller_p50_us",
        1.0,
        "µs (estimated → controlled)",
    );
    row("controller p99", "controller_p99_us", 1.0, "µs");
    row("CPU", "cpu_share", 100.0, "% of a core");
    row("worst hover error", "worst_cm", 1.0, "cm");
    println!(
        "{} swaps Rust ↔ Python: {} missed cycles, {} frames transmitted twice, {} failsafe actuations",
        v["swaps"], v["missed_cycles"], v["transmitted_twice"], v["failsafe_actuations"]
    );
    println!("{v}");
    Ok(())
}
