//! `dualcam bench recovery`: what each fault costs the flying vehicle.
//!
//! The set of `--manifest` flies the hover mission (its controller's mission is replaced by
//! `deploy/missions/hover.toml`). Once the vehicle holds within 5 cm of (0, 0, 1) m, each
//! restartable service is in turn killed (SIGKILL) and then frozen (SIGSTOP); for each fault:
//! the time from the signal to its replacement's first heartbeat, and the vehicle's largest
//! distance from the hover point from the signal until 2 s after that heartbeat. Between
//! faults the vehicle must settle back to the hover. Last, the supervisor itself is killed:
//! the time until every process of its set has ended, how the transmitter left, and the time
//! for the next `dualcam up` to have every service up again (after removing the dead run's
//! files). The baseline is the hover's own spread before the first fault.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use dualcam_ipc::{PlantState, names};
use dualcam_runtime::child::ChildGuard;
use dualcam_runtime::{IpcArgs, Qos, now_ns, open_subscriber};
use dualcam_supervisor::events::{self, Event};
use dualcam_supervisor::manifest::{self, Restart};
use iceoryx2::prelude::*;

/// Arguments of `dualcam bench recovery`.
#[derive(Debug, clap::Args)]
pub struct BenchRecoveryArgs {
    /// The manifest (flown with the hover mission).
    #[arg(long, default_value = "deploy/sim.toml")]
    pub manifest: PathBuf,
    /// Where the run directories go.
    #[arg(long, default_value = "runs/bench-recovery")]
    pub runs: PathBuf,
}

fn events_of(dir: &Path) -> Vec<(f64, Event)> {
    events::read_run(dir)
}

fn newest_pid(dir: &Path, service: &str) -> Option<u32> {
    events::newest_pid(&events::read_run(dir), service)
}

/// The run's truth stream and the hover error of its newest state.
struct Truth {
    sub: dualcam_runtime::EventSubscriber<PlantState>,
    _node: Node<ipc::Service>,
}

impl Truth {
    fn of_run(dir: &Path) -> anyhow::Result<Self> {
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("ipc.json"))?)?;
        let field = |k: &str| v[k].as_str().map(str::to_string).context(k.to_string());
        let ipc = IpcArgs {
            deployment: field("deployment")?,
            iox_root: field("iox_root")?.into(),
            iox_prefix: field("iox_prefix")?,
        };
        let node = NodeBuilder::new()
            .config(&ipc.config()?)
            .create::<ipc::Service>()
            .map_err(|e| anyhow::anyhow!("joining the run's iceoryx2 world: {e:?}"))?;
        let sub = open_subscriber(&node, &ipc.deployment, names::PLANT, Qos::STREAM, None)?;
        Ok(Self { sub, _node: node })
    }

    /// The largest hover error (m) of the states waiting.
    fn worst(&self) -> Option<f64> {
        let mut w: Option<f64> = None;
        self.sub.drain(|s| {
            let e = (s.position[0].powi(2) + s.position[1].powi(2) + (s.position[2] - 1.0).powi(2))
                .sqrt();
            w = Some(w.map_or(e, |x| x.max(e)));
        });
        w
    }

    /// Waits until the vehicle holds within 5 cm of the hover for a second.
    fn settle(&self, timeout: Duration) -> anyhow::Result<()> {
        let start = Instant::now();
        let mut near: Option<Instant> = None;
        while start.elapsed() < timeout {
            match self.worst() {
                Some(e) if e > 0.05 => near = None,
                Some(_) => {
                    near.get_or_insert_with(Instant::now);
                }
                None => {}
            }
            if near.is_some_and(|t| t.elapsed() > Duration::from_secs(1)) {
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        bail!("the vehicle did not settle at its hover within {timeout:?}")
    }
}

/// One fault's figures.
struct Fault {
    service: String,
    signal: &'static str,
    to_beat_ms: f64,
    worst_cm: f64,
}

/// Runs `dualcam bench recovery`.
pub fn run(a: BenchRecoveryArgs) -> anyhow::Result<()> {
    let bin = manifest::binary_dir().context("locating the dualcam executable")?;
    let m = manifest::load(&a.manifest, &bin).map_err(anyhow::Error::msg)?;
    std::fs::create_dir_all(&a.runs).with_context(|| format!("creating {}", a.runs.display()))?;
    let text = m
        .text
        .replace("deploy/missions/sim.toml", "deploy/missions/hover.toml");
    let hover = a.runs.join("hover-set.toml");
    std::fs::write(&hover, &text)?;
    let dualcam = std::env::current_exe()?;
    let start_up = |what: &str| -> anyhow::Result<(ChildGuard, PathBuf)> {
        let up = ChildGuard::spawn(
            "dualcam up",
            Command::new(&dualcam)
                .arg("up")
                .arg(&hover)
                .arg("--runs")
                .arg(&a.runs)
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::null()),
        )?;
        let t = Instant::now();
        let suffix = format!("-{}", up.pid());
        let dir = loop {
            if let Some(d) = std::fs::read_to_string(a.runs.join("latest"))
                .ok()
                .map(PathBuf::from)
                .filter(|d| d.to_string_lossy().ends_with(&suffix))
                && events_of(&d)
                    .iter()
                    .any(|(_, e)| matches!(e, Event::SetReady { .. }))
            {
                break d;
            }
            if t.elapsed() > Duration::from_secs(120) {
                bail!("{what}: the set did not come up");
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        Ok((up, dir))
    };
    let (mut up, dir) = start_up("the first start")?;
    let truth = Truth::of_run(&dir)?;
    truth.settle(Duration::from_secs(60))?;
    // the baseline: the hover's own spread over 3 s
    let mut baseline = 0.0f64;
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(3) {
        if let Some(e) = truth.worst() {
            baseline = baseline.max(e);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut faults = Vec::new();
    for s in m
        .services
        .iter()
        .filter(|s| s.spec.restart != Restart::Never)
    {
        for (sig, name) in [(libc::SIGKILL, "SIGKILL"), (libc::SIGSTOP, "SIGSTOP")] {
            let service = s.spec.name.clone();
            let pid = newest_pid(&dir, &service).context("a pid")?;
            let t0 = now_ns() as f64 * 1e-9;
            // SAFETY: kill(2) on a process of the set this command started.
            unsafe { libc::kill(pid as i32, sig) };
            let mut worst = 0.0f64;
            let begun = Instant::now();
            let beat_t = loop {
                if let Some(e) = truth.worst() {
                    worst = worst.max(e);
                }
                if let Some(t) = events_of(&dir).iter().find_map(|(t, e)| match e {
                    Event::Ready {
                        service: s, pid: p, ..
                    } if *s == service && *p != pid && *t >= t0 => Some(*t),
                    _ => None,
                }) {
                    break t;
                }
                if begun.elapsed() > Duration::from_secs(60) {
                    bail!("{service} after {name}: no replacement within 60 s");
                }
                std::thread::sleep(Duration::from_millis(5));
            };
            let after = Instant::now();
            while after.elapsed() < Duration::from_secs(2) {
                if let Some(e) = truth.worst() {
                    worst = worst.max(e);
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            eprintln!(
                "{service} {name}: first heartbeat after {:.0} ms, worst {:.1} cm",
                (beat_t - t0) * 1e3,
                worst * 100.0
            );
            faults.push(Fault {
                service,
                signal: name,
                to_beat_ms: (beat_t - t0) * 1e3,
                worst_cm: worst * 100.0,
            });
            truth
                .settle(Duration::from_secs(60))
                .with_context(|| format!("after {name} of {}", s.spec.name))?;
        }
    }
    // the supervisor itself
    let pids: Vec<u32> = events_of(&dir)
        .iter()
        .filter_map(|(_, e)| match e {
            Event::Start { pid, .. } | Event::Restart { pid, .. } => Some(*pid),
            _ => None,
        })
        .collect();
    drop(truth);
    let t = Instant::now();
    up.signal(libc::SIGKILL);
    let _ = up.wait_timeout(Duration::from_secs(10));
    while pids.iter().any(|&p| dualcam_runtime::proc::exists(p)) {
        if t.elapsed() > Duration::from_secs(60) {
            bail!("processes of the killed supervisor's set still run after 60 s");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let all_ended_ms = t.elapsed().as_secs_f64() * 1e3;
    let tx_exit = std::fs::read_to_string(dir.join("logs/transmitter.log"))
        .unwrap_or_default()
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .and_then(|v| v["exit"].as_str().map(str::to_string))
        .unwrap_or_else(|| "?".into());
    let t = Instant::now();
    let (mut next, next_dir) = start_up("the start after the killed supervisor")?;
    let next_ready_ms = t.elapsed().as_secs_f64() * 1e3;
    let cleaned = events_of(&next_dir)
        .iter()
        .any(|(_, e)| matches!(e, Event::CleanedStaleRun { .. }));
    next.signal(libc::SIGTERM);
    let _ = next.wait_timeout(Duration::from_secs(60));

    println!(
        "dualcam bench recovery: {} flying the hover mission",
        a.manifest.display()
    );
    println!(
        "baseline: the hover's own largest error over 3 s {:.1} cm",
        baseline * 100.0
    );
    println!(
        "{:<18} {:<8} {:>22} {:>22}",
        "service", "fault", "to first heartbeat", "worst error (×base)"
    );
    for f in &faults {
        println!(
            "{:<18} {:<8} {:>19.0} ms {:>12.1} cm ({:.1}×)",
            f.service,
            f.signal,
            f.to_beat_ms,
            f.worst_cm,
            f.worst_cm / (baseline * 100.0).max(0.01)
        );
    }
    println!(
        "supervisor SIGKILL: every process of its set ended after {all_ended_ms:.0} ms (the transmitter: {tx_exit}); \
         the next dualcam up had every service up after {next_ready_ms:.0} ms{}",
        if cleaned {
            ", having removed the dead run's files"
        } else {
            ""
        }
    );
    Ok(())
}
