//! `dualcam bench recovery`: what each fault costs the flying vehicle.
//!
//! The set of `--manifest` flies the hover mission (its controller's mission is replaced by
//! `deploy/missions/hover.toml`). Once the vehicle holds within 5 cm of (0, 0, 1) m, each
//! restartable service is in turn killed (SIGKILL) and then frozen (SIGSTOP); for each fault:
//! the time from the signal to its replacement's first heartbeat (for a camera also to its
//! first frame, the first one received from another process), and the vehicle's largest
//! distance from the hover point from the signal until 2 s after that heartbeat. Between
//! faults the vehicle must settle back to the hover. Last, the supervisor itself is killed:
//! the time until every process of its set has ended, how the transmitter left, and the time
//! for the next `dualcam up` to have every service up again (after removing the dead run's
//! files). The baseline is the hover's own spread before the first fault.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use dualcam_runtime::now_ns;
use dualcam_supervisor::events::Event;
use dualcam_supervisor::manifest::Restart;

use crate::set::{Truth, events_of, newest_pid};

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

/// One fault's figures.
struct Fault {
    service: String,
    signal: &'static str,
    to_beat_ms: f64,
    /// A camera's: to the first frame of its replacement.
    to_frame_ms: Option<f64>,
    worst_cm: f64,
}

/// Runs `dualcam bench recovery`.
pub fn run(a: BenchRecoveryArgs) -> anyhow::Result<()> {
    let set = crate::set::hover_manifest(&a.manifest, &a.runs)?;
    let (hover, m) = (set.path, set.manifest);
    let start_up = |what: &str| crate::set::start_up(&hover, &a.runs, what);
    let (mut up, dir) = start_up("the first start")?;
    let truth = Truth::of_run(&dir)?;
    let ipc = crate::set::ipc_of_run(&dir)?;
    let node = iceoryx2::prelude::NodeBuilder::new()
        .config(&ipc.config()?)
        .create::<iceoryx2::prelude::ipc::Service>()
        .map_err(|e| anyhow::anyhow!("joining the run's iceoryx2 world: {e:?}"))?;
    let frames_of = |service: &str| -> anyhow::Result<Option<_>> {
        let Some(s) = m.services.iter().find(|s| s.spec.name == service) else {
            return Ok(None);
        };
        if !s.runs("dualcam-camera") {
            return Ok(None);
        }
        let topic = if s.spec.args.iter().any(|a| a == "onboard") {
            dualcam_ipc::names::FRAMES_ONBOARD
        } else {
            dualcam_ipc::names::FRAMES_GROUND
        };
        Ok(Some(
            dualcam_runtime::open_subscriber::<dualcam_ipc::Frame>(
                &node,
                &ipc.deployment,
                topic,
                dualcam_runtime::Qos::FRAMES,
                None,
            )?,
        ))
    };
    truth.settle(Duration::from_secs(60))?;
    // the baseline: the hover's own spread over 3 s
    let baseline = truth.watch(Duration::from_secs(3));
    let mut faults = Vec::new();
    for s in m
        .services
        .iter()
        .filter(|s| s.spec.restart != Restart::Never)
    {
        for (sig, name) in [(libc::SIGKILL, "SIGKILL"), (libc::SIGSTOP, "SIGSTOP")] {
            let service = s.spec.name.clone();
            let frames = frames_of(&service)?;
            let pid = newest_pid(&dir, &service).context("a pid")?;
            if let Some(f) = &frames {
                f.drain(|_| {});
            }
            let mut frame_t: Option<f64> = None;
            // the first frame from another process than the one hit: its replacement's
            let first_frame = |t: &mut Option<f64>| {
                if let Some(f) = &frames {
                    f.drain_from(|o, _| {
                        if t.is_none() && o.pid.is_some_and(|p| p != pid) {
                            *t = Some(now_ns() as f64 * 1e-9);
                        }
                    });
                }
            };
            let t0 = now_ns() as f64 * 1e-9;
            // SAFETY: kill(2) on a process of the set this command started.
            unsafe { libc::kill(pid as i32, sig) };
            let mut worst = 0.0f64;
            let begun = Instant::now();
            let beat_t = loop {
                if let Some(e) = truth.worst() {
                    worst = worst.max(e);
                }
                first_frame(&mut frame_t);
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
                first_frame(&mut frame_t);
                std::thread::sleep(Duration::from_millis(if frame_t.is_none() {
                    1
                } else {
                    10
                }));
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
                to_frame_ms: frame_t.map(|t| (t - t0) * 1e3),
                worst_cm: worst * 100.0,
            });
            truth
                .settle(Duration::from_secs(60))
                .with_context(|| format!("after {name} of {}", s.spec.name))?;
        }
    }
    // the supervisor itself
    let pids = crate::set::started_pids(&dir);
    drop(truth);
    drop(node);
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
        "{:<18} {:<8} {:>22} {:>18} {:>22}",
        "service", "fault", "to first heartbeat", "to first frame", "worst error (×base)"
    );
    for f in &faults {
        println!(
            "{:<18} {:<8} {:>19.0} ms {:>18} {:>12.1} cm ({:.1}×)",
            f.service,
            f.signal,
            f.to_beat_ms,
            f.to_frame_ms
                .map_or("-".to_string(), |ms| format!("{ms:.0} ms")),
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
