//! `dualcam chaos`: a scripted fault campaign while the set flies.
//!
//! The set of the manifest flies its hover mission (the controller's mission replaced by
//! `deploy/missions/hover.toml`); once it holds, each fault is injected in turn, each with
//! the outcome the manifest leads one to expect, and judged:
//!
//! | fault | expected | passes when |
//! |---|---|---|
//! | `kill:S` (SIGKILL) | `standby` (S has `standby = 1`) | S's standby promoted within 200 ms, no failsafe |
//! | | `restart` (otherwise) | S up again within 5 s, the failsafe never cut the motors |
//! | `stop:S` (SIGSTOP) | as `kill:S` | (found stalled or hung first) |
//! | `hog` (every core busy 3 s) | `flies` | no failsafe |
//!
//! and every fault keeps the vehicle within `--max-deviation-cm` of its hover. The faults
//! come in the given order, shuffled by `--seed`; between two the vehicle settles back and
//! every standby is ready again. At the end the set is stopped and nothing of it may be left
//! in `/dev/shm` or its iceoryx2 root. A report in markdown and JSON goes to `--out`; the exit
//! status is 1 when a fault (or the clean-up) failed.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use dualcam_ipc::{Actuation, TransmitterPhase, names};
use dualcam_runtime::{Qos, now_ns, open_subscriber};
use dualcam_supervisor::events::Event;
use iceoryx2::prelude::*;
use serde::Serialize;

use crate::bench_set::{Truth, events_of, ipc_of_run, newest_pid, start_up, wait_standby};

/// Arguments of `dualcam chaos`.
#[derive(Debug, clap::Args)]
pub struct ChaosArgs {
    /// The manifest (flown with the hover mission).
    #[arg(default_value = "deploy/sim.toml")]
    pub manifest: PathBuf,
    /// The faults, comma-separated: kill:SERVICE, stop:SERVICE, hog. Default: kill and stop
    /// of every service with a standby or a restart policy (not the plant), then a hog.
    #[arg(long, value_delimiter = ',')]
    pub faults: Vec<String>,
    /// Shuffle the faults' order with this seed (default: as given).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Where the runs and the report go.
    #[arg(long, default_value = "runs/chaos")]
    pub out: PathBuf,
    /// The largest distance from the hover a fault may cause, cm.
    #[arg(long, default_value_t = 10.0, value_parser = positive_cm)]
    pub max_deviation_cm: f64,
}

fn positive_cm(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v <= 1000.0 => Ok(v),
        _ => Err(format!("{s}: a distance in cm, 0 < d <= 1000")),
    }
}

/// One fault of the campaign.
#[derive(Debug, Clone, PartialEq)]
pub enum Fault {
    Kill(String),
    Stop(String),
    Hog,
}

impl Fault {
    /// `kill:S`, `stop:S` or `hog`.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s.split_once(':') {
            Some(("kill", name)) if !name.is_empty() => Ok(Self::Kill(name.into())),
            Some(("stop", name)) if !name.is_empty() => Ok(Self::Stop(name.into())),
            None if s == "hog" => Ok(Self::Hog),
            _ => Err(format!(
                "fault {s:?}: write kill:SERVICE, stop:SERVICE or hog"
            )),
        }
    }

    fn name(&self) -> String {
        match self {
            Self::Kill(s) => format!("kill:{s}"),
            Self::Stop(s) => format!("stop:{s}"),
            Self::Hog => "hog".into(),
        }
    }

    fn service(&self) -> Option<&str> {
        match self {
            Self::Kill(s) | Self::Stop(s) => Some(s),
            Self::Hog => None,
        }
    }
}

/// What a fault should lead to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Expected {
    /// Its standby takes over.
    Standby,
    /// It is restarted.
    Restart,
    /// Nothing is replaced; the vehicle flies on.
    Flies,
}

/// One fault's result.
#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    pub fault: String,
    pub expected: Expected,
    pub observed: String,
    pub recovery_ms: Option<f64>,
    pub worst_cm: f64,
    /// The deepest failsafe stage the transmitter reached, if any.
    pub failsafe: Option<String>,
    pub pass: bool,
    pub why: String,
}

/// Judges one fault (no I/O): what was seen against what was expected.
pub fn judge(
    expected: Expected,
    recovery_ms: Option<f64>,
    failsafe: Option<TransmitterPhase>,
    worst_cm: f64,
    max_cm: f64,
) -> (bool, String) {
    let mut why = Vec::new();
    match (expected, recovery_ms) {
        (Expected::Standby, Some(ms)) if ms > 200.0 => {
            why.push(format!("the standby took over after {ms:.0} ms (> 200)"))
        }
        (Expected::Restart, Some(ms)) if ms > 5000.0 => {
            why.push(format!("up again after {ms:.0} ms (> 5000)"))
        }
        (Expected::Standby | Expected::Restart, None) => why.push("never recovered".into()),
        _ => {}
    }
    match (expected, failsafe) {
        (_, Some(TransmitterPhase::FailsafeCut)) => why.push("the failsafe cut the motors".into()),
        (Expected::Standby | Expected::Flies, Some(p)) => {
            why.push(format!("the failsafe was reached ({p:?})"))
        }
        _ => {}
    }
    if worst_cm > max_cm {
        why.push(format!(
            "the vehicle strayed {worst_cm:.1} cm (> {max_cm:.1})"
        ));
    }
    (why.is_empty(), why.join("; "))
}

/// The expected outcome of `fault` in the manifest.
fn expected_of(
    m: &dualcam_supervisor::manifest::Manifest,
    fault: &Fault,
) -> anyhow::Result<Expected> {
    let Some(name) = fault.service() else {
        return Ok(Expected::Flies);
    };
    let s = m
        .services
        .iter()
        .find(|s| s.spec.name == name)
        .with_context(|| {
            format!(
                "{}: no service {name:?} in {}",
                fault.name(),
                m.path.display()
            )
        })?;
    if s.spec.restart == dualcam_supervisor::manifest::Restart::Never {
        bail!(
            "{}: {name} is never restarted (restart = \"never\"): its loss ends the flight, no fault to survive",
            fault.name()
        );
    }
    Ok(if s.spec.standby > 0 {
        Expected::Standby
    } else {
        Expected::Restart
    })
}

/// The faults' order: as given, or shuffled by `seed` (a small xorshift: replayable).
pub fn order(mut faults: Vec<Fault>, seed: Option<u64>) -> Vec<Fault> {
    if let Some(seed) = seed {
        let mut x = seed | 1;
        for i in (1..faults.len()).rev() {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            faults.swap(i, (x % (i as u64 + 1)) as usize);
        }
    }
    faults
}

/// Every core busy for `d` (threads at normal priority, as a neighbour's build would be).
fn hog(d: Duration) {
    let stop = Arc::new(AtomicBool::new(false));
    let n = std::thread::available_parallelism().map_or(2, |n| n.get());
    let threads: Vec<_> = (0..n)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut x = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            })
        })
        .collect();
    std::thread::sleep(d);
    stop.store(true, Ordering::Relaxed);
    for t in threads {
        let _ = t.join();
    }
}

/// The recovery seen in the events after `t0` (s, CLOCK_MONOTONIC): a promotion or a new
/// process's first heartbeat of `service`.
fn recovery(dir: &Path, service: &str, old_pid: u32, t0: f64) -> Option<(f64, String)> {
    events_of(dir).into_iter().find_map(|(t, e)| match e {
        Event::Promoted {
            service: s, reason, ..
        } if s == service && t >= t0 => Some((t, format!("standby promoted ({reason:?})"))),
        Event::Ready {
            service: s, pid, ..
        } if s == service && pid != old_pid && t >= t0 => Some((t, "restarted".into())),
        _ => None,
    })
}

/// Runs `dualcam chaos`.
pub fn run(a: ChaosArgs) -> anyhow::Result<()> {
    let set = crate::bench_set::hover_manifest(&a.manifest, &a.out)?;
    let (hover, m) = (set.path, set.manifest);
    let faults: Vec<Fault> = if a.faults.is_empty() {
        let mut f = Vec::new();
        for s in &m.services {
            if s.spec.restart != dualcam_supervisor::manifest::Restart::Never {
                f.push(Fault::Kill(s.spec.name.clone()));
                f.push(Fault::Stop(s.spec.name.clone()));
            }
        }
        f.push(Fault::Hog);
        f
    } else {
        a.faults
            .iter()
            .map(|s| Fault::parse(s))
            .collect::<Result<_, _>>()
            .map_err(anyhow::Error::msg)?
    };
    let faults = order(faults, a.seed);
    let plan: Vec<(Fault, Expected)> = faults
        .into_iter()
        .map(|f| expected_of(&m, &f).map(|e| (f, e)))
        .collect::<anyhow::Result<_>>()?;
    let (mut up, dir) = start_up(&hover, &a.out, "the chaos set")?;
    let ipc = ipc_of_run(&dir)?;
    let truth = Truth::of_run(&dir)?;
    let node = NodeBuilder::new()
        .config(&ipc.config()?)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("joining the run's iceoryx2 world: {e:?}"))?;
    let acts = open_subscriber::<Actuation>(
        &node,
        &ipc.deployment,
        names::TRANSMITTED,
        Qos::STREAM,
        None,
    )?;
    truth.settle(Duration::from_secs(60))?;
    let mut outcomes = Vec::new();
    for (fault, expected) in &plan {
        truth.settle(Duration::from_secs(60))?;
        if let Some(s) = fault.service()
            && *expected == Expected::Standby
        {
            wait_standby(&dir, s)?;
        }
        acts.drain(|_| {});
        let old_pid = fault
            .service()
            .and_then(|s| newest_pid(&dir, s))
            .unwrap_or(0);
        let t0 = now_ns() as f64 * 1e-9;
        match fault {
            // SAFETY: kill(2) on a process of the set this command started.
            Fault::Kill(_) => unsafe {
                libc::kill(old_pid as i32, libc::SIGKILL);
            },
            // SAFETY: as above.
            Fault::Stop(_) => unsafe {
                libc::kill(old_pid as i32, libc::SIGSTOP);
            },
            Fault::Hog => {}
        }
        let mut worst = 0.0f64;
        let mut deepest: Option<TransmitterPhase> = None;
        let watch = |worst: &mut f64, deepest: &mut Option<TransmitterPhase>| {
            *worst = worst.max(truth.worst().unwrap_or(0.0));
            acts.drain(|x| {
                if let Some(p) = TransmitterPhase::from_u8(x.phase)
                    && p != TransmitterPhase::Forwarding
                    && p != TransmitterPhase::Waiting
                    && deepest.is_none_or(|d| (p as u8) > (d as u8))
                {
                    *deepest = Some(p);
                }
            });
        };
        let mut found = None;
        if *fault == Fault::Hog {
            let hog_thread = std::thread::spawn(|| hog(Duration::from_secs(3)));
            while !hog_thread.is_finished() {
                watch(&mut worst, &mut deepest);
                std::thread::sleep(Duration::from_millis(10));
            }
            let _ = hog_thread.join();
        } else {
            let service = fault.service().unwrap_or_default().to_string();
            let begun = Instant::now();
            while begun.elapsed() < Duration::from_secs(15) {
                watch(&mut worst, &mut deepest);
                found = recovery(&dir, &service, old_pid, t0);
                if found.is_some() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
        }
        let after = Instant::now();
        while after.elapsed() < Duration::from_secs(2) {
            watch(&mut worst, &mut deepest);
            std::thread::sleep(Duration::from_millis(10));
        }
        if let Fault::Stop(_) = fault
            && dualcam_runtime::proc::exists(old_pid)
        {
            // not reaped by the supervisor: let it go
            // SAFETY: kill(2) on the process this command stopped.
            unsafe { libc::kill(old_pid as i32, libc::SIGKILL) };
        }
        let recovery_ms = found.as_ref().map(|(t, _)| (t - t0) * 1e3);
        let observed = match (&found, fault) {
            (Some((_, what)), _) => what.clone(),
            (None, Fault::Hog) => "flew on".into(),
            (None, _) => "not recovered within 15 s".into(),
        };
        let worst_cm = worst * 100.0;
        let (pass, why) = judge(
            *expected,
            recovery_ms,
            deepest,
            worst_cm,
            a.max_deviation_cm,
        );
        eprintln!(
            "chaos: {} (expected {expected:?}): {observed}{}, worst {worst_cm:.1} cm{} — {}",
            fault.name(),
            recovery_ms.map_or(String::new(), |ms| format!(" after {ms:.0} ms")),
            deepest.map_or(String::new(), |p| format!(", failsafe {p:?}")),
            if pass {
                "pass".to_string()
            } else {
                format!("FAIL: {why}")
            }
        );
        outcomes.push(Outcome {
            fault: fault.name(),
            expected: *expected,
            observed,
            recovery_ms,
            worst_cm,
            failsafe: deepest.map(|p| format!("{p:?}")),
            pass,
            why,
        });
    }
    drop(acts);
    drop(node);
    drop(truth);
    up.signal(libc::SIGTERM);
    let _ = up.wait_timeout(Duration::from_secs(60));
    let left = leftovers(&ipc);
    report(&a, &dir, &outcomes, &left)?;
    let failed = outcomes.iter().filter(|o| !o.pass).count();
    if failed > 0 || !left.is_empty() {
        bail!(
            "{failed} of {} faults failed{}; see {}",
            outcomes.len(),
            if left.is_empty() {
                String::new()
            } else {
                format!(", and the set left {left:?} behind")
            },
            a.out.join("report.md").display()
        );
    }
    Ok(())
}

/// What a stopped set left: /dev/shm files of its prefix, its iceoryx2 root.
fn leftovers(ipc: &dualcam_runtime::IpcArgs) -> Vec<String> {
    let mut left = dualcam_runtime::cleanup::shm_files(ipc.prefix());
    if ipc.iox_root.exists() {
        left.push(ipc.iox_root.display().to_string());
    }
    left
}

fn report(a: &ChaosArgs, dir: &Path, outcomes: &[Outcome], left: &[String]) -> anyhow::Result<()> {
    let json = serde_json::json!({
        "manifest": a.manifest,
        "run": dir,
        "seed": a.seed,
        "max_deviation_cm": a.max_deviation_cm,
        "faults": outcomes,
        "left_behind": left,
        "pass": outcomes.iter().all(|o| o.pass) && left.is_empty(),
    });
    std::fs::write(
        a.out.join("report.json"),
        serde_json::to_string_pretty(&json)?,
    )?;
    let mut md = format!(
        "# dualcam chaos\n\n`dualcam chaos {}{}`, run `{}`: {} of {} faults passed; left behind: {}.\n\n| fault | expected | observed | recovery ms | worst cm | failsafe | verdict |\n|---|---|---|---|---|---|---|\n",
        a.manifest.display(),
        a.seed.map_or(String::new(), |s| format!(" --seed {s}")),
        dir.display(),
        outcomes.iter().filter(|o| o.pass).count(),
        outcomes.len(),
        if left.is_empty() {
            "nothing".to_string()
        } else {
            format!("{left:?}")
        },
    );
    for o in outcomes {
        md += &format!(
            "| {} | {:?} | {} | {} | {:.1} | {} | {} |\n",
            o.fault,
            o.expected,
            o.observed,
            o.recovery_ms.map_or("-".into(), |v| format!("{v:.0}")),
            o.worst_cm,
            o.failsafe.as_deref().unwrap_or("-"),
            if o.pass {
                "pass".to_string()
            } else {
                format!("FAIL: {}", o.why)
            }
        );
    }
    std::fs::write(a.out.join("report.md"), &md)?;
    print!("{md}");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faults_parse_and_bad_ones_say_what_to_write() {
        assert_eq!(
            Fault::parse("kill:controller"),
            Ok(Fault::Kill("controller".into()))
        );
        assert_eq!(
            Fault::parse("stop:estimator"),
            Ok(Fault::Stop("estimator".into()))
        );
        assert_eq!(Fault::parse("hog"), Ok(Fault::Hog));
        for bad in ["kill:", "zap:x", "hog:1", ""] {
            assert!(
                Fault::parse(bad).unwrap_err().contains("kill:SERVICE"),
                "{bad}"
            );
        }
    }

    #[test]
    fn a_seed_shuffles_the_same_way_every_time() {
        let f: Vec<Fault> = (0..6).map(|i| Fault::Kill(i.to_string())).collect();
        assert_eq!(order(f.clone(), None), f);
        let a = order(f.clone(), Some(7));
        assert_eq!(a, order(f.clone(), Some(7)));
        assert_ne!(a, f);
        let mut sorted = a.clone();
        sorted.sort_by_key(|x| x.name());
        assert_eq!(sorted, f, "a permutation");
    }

    #[test]
    fn verdicts_follow_the_expected_outcome() {
        use TransmitterPhase::*;
        assert!(judge(Expected::Standby, Some(40.0), None, 1.0, 10.0).0);
        let (ok, why) = judge(
            Expected::Standby,
            Some(400.0),
            Some(FailsafeHold),
            1.0,
            10.0,
        );
        assert!(
            !ok && why.contains("400 ms") && why.contains("FailsafeHold"),
            "{why}"
        );
        // a restart may hold the vehicle in the failsafe, never cut it
        assert!(
            judge(
                Expected::Restart,
                Some(300.0),
                Some(FailsafeHold),
                2.0,
                10.0
            )
            .0
        );
        assert!(!judge(Expected::Restart, Some(300.0), Some(FailsafeCut), 2.0, 10.0).0);
        assert!(!judge(Expected::Restart, None, None, 2.0, 10.0).0);
        assert!(!judge(Expected::Flies, None, None, 12.0, 10.0).0);
        assert!(judge(Expected::Flies, None, None, 2.0, 10.0).0);
    }
}
