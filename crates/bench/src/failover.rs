//! `dualcam bench failover`: warm standbys against cold restarts, in the same run.
//!
//! Two sets fly the hover mission of `--manifest` one after the other: as written (the
//! baseline: a killed service is restarted cold), then with `standby = 1` on each service of
//! `--services`. Each starts with a quiet hover of `--quiet-s` (end-to-end latency from the
//! transmitted commands' traces, CPU of each standby process); then each service is
//! SIGKILLed `--kills` times (`--baseline-kills` in the baseline), the vehicle settled and the
//! standby ready before each kill. Per kill:
//!
//! - **its output**: from the kill to the killed stage's first output (blob list, pose,
//!   command) from a frame captured after the kill: its replacement's;
//! - **a command**: from the kill to the first command transmitted from such a frame (a
//!   tracker's loss may be flown through on the other camera alone);
//! - **missed**: the frames between the last one flown before the kill and that one, with
//!   no command (the camera seqs are consecutive);
//! - **worst**: the vehicle's largest distance from the hover from the kill until a second
//!   after, against the hover's own over the quiet phase.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use dualcam_ipc::{Actuation, BlobList, CameraId, PoseEstimate, names};
use dualcam_runtime::{Qos, now_ns, open_subscriber};
use dualcam_supervisor::events::Event;
use iceoryx2::prelude::*;

use crate::set::{Truth, events_of, join_run, newest_pid, start_up, wait_standby};

/// Arguments of `dualcam bench failover`.
#[derive(Debug, clap::Args)]
pub struct BenchFailoverArgs {
    /// The manifest (flown with the hover mission).
    #[arg(long, default_value = "deploy/sim.toml")]
    pub manifest: PathBuf,
    /// The services killed (each gets `standby = 1` in the second set).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "controller,estimator,tracker-ground,tracker-onboard"
    )]
    pub services: Vec<String>,
    /// Kills of each service with its standby.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub kills: u32,
    /// Kills of each service in the baseline (cold restarts).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(0..=1000))]
    pub baseline_kills: u32,
    /// The quiet hover of each set before its faults, s (latency and CPU).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=3600))]
    pub quiet_s: u64,
    /// Where the run directories go.
    #[arg(long, default_value = "runs/bench-failover")]
    pub runs: PathBuf,
}

/// `text` with the `lines` added to each of `services` (each must be a service of it).
pub fn with_lines(text: &str, services: &[String], lines: &str) -> anyhow::Result<String> {
    let mut out = text.to_string();
    for n in services {
        let line = format!("name = \"{n}\"\n");
        if !out.contains(&line) {
            bail!("the manifest has no service {n:?} (name = \"{n}\" on a line of its own)");
        }
        out = out.replace(&line, &format!("{line}{lines}"));
    }
    Ok(out)
}

/// The restart budget of a killed service in both sets: the bench's own kills within a
/// minute must not count as a crash loop (the default budget stops the set after five).
const BUDGET: &str = "max-restarts = 1000\n";

/// What the run's loop makes, drained as it comes: each stage's output as (seq, capture_ns,
/// published_ns), the commands transmitted as (seq, capture_ns, transmitted_ns).
struct Flown {
    _node: Node<ipc::Service>,
    transmitted: dualcam_runtime::EventSubscriber<Actuation>,
    poses: dualcam_runtime::EventSubscriber<PoseEstimate>,
    blobs: Vec<(String, dualcam_runtime::EventSubscriber<BlobList>)>,
    /// Every command forwarded, in order.
    seen: Vec<(u64, u64, u64)>,
    /// Per stage (`estimator`, `tracker-ground`, …): its outputs, in order.
    outputs: std::collections::BTreeMap<String, Vec<(u64, u64, u64)>>,
}

impl Flown {
    fn of_run(dir: &Path) -> anyhow::Result<Self> {
        let (ipc, node) = join_run(dir)?;
        let d = &ipc.deployment;
        let transmitted = open_subscriber(&node, d, names::TRANSMITTED, Qos::STREAM, None)?;
        let poses = open_subscriber(&node, d, names::POSE, Qos::STREAM, None)?;
        let mut blobs = Vec::new();
        for c in [CameraId::Ground, CameraId::Onboard] {
            blobs.push((
                format!("tracker-{}", c.as_str()),
                open_subscriber(&node, d, names::blobs(c), Qos::STREAM, None)?,
            ));
        }
        Ok(Self {
            _node: node,
            transmitted,
            poses,
            blobs,
            seen: Vec::new(),
            outputs: Default::default(),
        })
    }

    fn drain(&mut self) {
        let seen = &mut self.seen;
        self.transmitted.drain(|a| {
            if a.phase == dualcam_ipc::TransmitterPhase::Forwarding as u8 && a.trace.seq > 0 {
                seen.push((a.trace.seq, a.trace.capture_ns, a.trace.transmitted_ns));
            }
        });
        let out = self.outputs.entry("estimator".into()).or_default();
        self.poses.drain(|p| {
            if p.valid == 1 {
                out.push((p.trace.seq, p.trace.capture_ns, p.trace.estimated_ns));
            }
        });
        for (name, sub) in &self.blobs {
            let out = self.outputs.entry(name.clone()).or_default();
            sub.drain(|b| out.push((b.trace.seq, b.trace.capture_ns, b.trace.tracked_ns)));
        }
    }

    fn clear(&mut self) {
        self.seen.clear();
        self.outputs.values_mut().for_each(Vec::clear);
    }

    /// The first output of `stage` (the controller's: a command) from a frame captured after
    /// `t0`: (seq, when it was made).
    fn first_after(&self, stage: &str, t0: u64) -> Option<(u64, u64)> {
        let of = if stage == "controller" {
            &self.seen
        } else {
            self.outputs.get(stage)?
        };
        of.iter().find(|(_, c, _)| *c > t0).map(|&(q, _, x)| (q, x))
    }
}

/// One kill's figures.
#[derive(Debug, Clone, Copy)]
struct Kill {
    /// To the killed stage's first output from a frame captured after the kill (its
    /// replacement's: the controller's is its command).
    to_output_ms: f64,
    to_command_ms: f64,
    missed: u64,
    worst_cm: f64,
}

/// Each service's kills, in order.
type Kills = Vec<(String, Vec<Kill>)>;

/// One set's quiet hover.
struct Quiet {
    e2e_p50_us: f64,
    e2e_p99_us: f64,
    worst_cm: f64,
    /// CPU of each standby over the quiet hover, share of one core.
    standby_cpu: Vec<(String, f64)>,
}

/// The `q` quantile of `sorted` (nearest rank), NaN when empty.
pub(crate) fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// The standbys' pids now (their starts and promotions in the events).
fn standby_pids(dir: &Path) -> Vec<(String, u32)> {
    let mut pids: std::collections::BTreeMap<String, u32> = Default::default();
    for (_, e) in events_of(dir) {
        match e {
            Event::StandbyStart { service, pid, .. } => {
                pids.insert(service, pid);
            }
            Event::Promoted { service, .. } | Event::StandbyExit { service, .. } => {
                pids.remove(&service);
            }
            _ => {}
        }
    }
    pids.into_iter().collect()
}

fn quiet(dir: &Path, truth: &Truth, flown: &mut Flown, secs: u64) -> Quiet {
    let pids = standby_pids(dir);
    let cpu0: Vec<f64> = pids
        .iter()
        .map(|(_, p)| dualcam_runtime::proc::cpu_seconds(*p).unwrap_or(0.0))
        .collect();
    flown.drain();
    flown.clear();
    let t = Instant::now();
    let mut worst = 0.0f64;
    while t.elapsed() < Duration::from_secs(secs) {
        worst = worst.max(truth.worst().unwrap_or(0.0));
        flown.drain();
        std::thread::sleep(Duration::from_millis(10));
    }
    let wall = t.elapsed().as_secs_f64();
    let mut e2e: Vec<f64> = flown
        .seen
        .iter()
        .map(|&(_, c, x)| x.saturating_sub(c) as f64 * 1e-3)
        .collect();
    e2e.sort_by(f64::total_cmp);
    let standby_cpu = pids
        .iter()
        .zip(cpu0)
        .map(|((s, p), c0)| {
            let c1 = dualcam_runtime::proc::cpu_seconds(*p).unwrap_or(c0);
            (s.clone(), (c1 - c0) / wall)
        })
        .collect();
    Quiet {
        e2e_p50_us: percentile(&e2e, 0.5),
        e2e_p99_us: percentile(&e2e, 0.99),
        worst_cm: worst * 100.0,
        standby_cpu,
    }
}

/// Kills `service` once and measures.
fn kill_once(
    dir: &Path,
    service: &str,
    truth: &Truth,
    flown: &mut Flown,
    standby: bool,
) -> anyhow::Result<Kill> {
    truth.settle(Duration::from_secs(60))?;
    if standby {
        // the standby started after the previous kill's promotion is ready
        wait_standby(dir, service)?;
    }
    flown.drain();
    let last_flown = flown.seen.last().map(|f| f.0);
    flown.clear();
    let pid = newest_pid(dir, service).context("a pid")?;
    let t0 = now_ns();
    // SAFETY: kill(2) on a process of the set this command started.
    unsafe { libc::kill(pid as i32, libc::SIGKILL) };
    let mut worst = 0.0f64;
    let begun = Instant::now();
    let (first, output) = loop {
        worst = worst.max(truth.worst().unwrap_or(0.0));
        flown.drain();
        if let (Some(c), Some(o)) = (
            flown.first_after("controller", t0),
            flown.first_after(service, t0),
        ) {
            break (c, o);
        }
        if begun.elapsed() > Duration::from_secs(30) {
            bail!("{service}: no output or no command after its kill within 30 s");
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    worst = worst.max(truth.watch(Duration::from_secs(1)));
    flown.drain();
    // the newest frame flown before the kill (a command may have gone out between the last
    // drain and the kill)
    let before = flown
        .seen
        .iter()
        .filter(|(_, _, x)| *x < t0)
        .map(|(s, _, _)| *s)
        .max()
        .max(last_flown);
    let missed = before.map_or(0, |b| first.0.saturating_sub(b + 1));
    Ok(Kill {
        to_output_ms: output.1.saturating_sub(t0) as f64 * 1e-6,
        to_command_ms: first.1.saturating_sub(t0) as f64 * 1e-6,
        missed,
        worst_cm: worst * 100.0,
    })
}

/// One set: its quiet hover, then its kills.
fn fly(
    manifest: &Path,
    a: &BenchFailoverArgs,
    kills: u32,
    standby: bool,
) -> anyhow::Result<(Quiet, Kills)> {
    let what = if standby {
        "the set with standbys"
    } else {
        "the baseline set"
    };
    let (mut up, dir) = start_up(manifest, &a.runs, what)?;
    let truth = Truth::of_run(&dir)?;
    let mut flown = Flown::of_run(&dir)?;
    truth.settle(Duration::from_secs(60))?;
    if standby {
        for s in &a.services {
            wait_standby(&dir, s)?;
        }
    }
    let q = quiet(&dir, &truth, &mut flown, a.quiet_s);
    let mut out = Vec::new();
    for s in &a.services {
        let mut ks = Vec::new();
        for n in 0..kills {
            let k = kill_once(&dir, s, &truth, &mut flown, standby)
                .with_context(|| format!("{what}: kill {} of {s}", n + 1))?;
            eprintln!(
                "{what}: {s} kill {}: its first output after {:.1} ms, the first command after {:.1} ms, {} missed, worst {:.1} cm",
                n + 1,
                k.to_output_ms,
                k.to_command_ms,
                k.missed,
                k.worst_cm
            );
            ks.push(k);
        }
        out.push((s.clone(), ks));
    }
    drop(flown);
    drop(truth);
    up.signal(libc::SIGTERM);
    let _ = up.wait_timeout(Duration::from_secs(60));
    Ok((q, out))
}

/// Runs `dualcam bench failover`.
pub fn run(a: BenchFailoverArgs) -> anyhow::Result<()> {
    let set = crate::set::hover_manifest(&a.manifest, &a.runs)?;
    let (plain, text) = (set.path, set.text);
    std::fs::write(&plain, with_lines(&text, &a.services, BUDGET)?)?;
    let kept = a.runs.join("hover-set-standby.toml");
    let standby = format!("{BUDGET}standby = 1\n");
    std::fs::write(&kept, with_lines(&text, &a.services, &standby)?)?;
    let (q0, base) = fly(&plain, &a, a.baseline_kills, false)?;
    let (q1, warm) = fly(&kept, &a, a.kills, true)?;

    println!(
        "dualcam bench failover: {} flying the hover mission; {} kills per service with a standby, {} cold (baseline)",
        a.manifest.display(),
        a.kills,
        a.baseline_kills
    );
    println!(
        "quiet hover {} s: end-to-end p50 {:.0} µs / p99 {:.0} µs without standbys, {:.0} / {:.0} µs with ({:.3}× / {:.3}×); hover's own worst {:.1} / {:.1} cm",
        a.quiet_s,
        q0.e2e_p50_us,
        q0.e2e_p99_us,
        q1.e2e_p50_us,
        q1.e2e_p99_us,
        q1.e2e_p50_us / q0.e2e_p50_us,
        q1.e2e_p99_us / q0.e2e_p99_us,
        q0.worst_cm,
        q1.worst_cm
    );
    for (s, c) in &q1.standby_cpu {
        println!("standby of {s}: {:.1} % of one core", c * 100.0);
    }
    println!(
        "{:<16} {:<8} {:>5} {:>26} {:>26} {:>14} {:>18}",
        "service",
        "mode",
        "kills",
        "its output p50/p99/max ms",
        "a command p50/p99/max ms",
        "missed mean/max",
        "worst cm (×hover)"
    );
    let hover = q1.worst_cm.max(q0.worst_cm).max(0.01);
    let stats = |mut t: Vec<f64>| {
        t.sort_by(f64::total_cmp);
        format!(
            "{:.1} / {:.1} / {:.1}",
            percentile(&t, 0.5),
            percentile(&t, 0.99),
            t.last().copied().unwrap_or(f64::NAN)
        )
    };
    for (mode, sets) in [("cold", &base), ("standby", &warm)] {
        for (s, ks) in sets {
            if ks.is_empty() {
                continue;
            }
            let missed_mean = ks.iter().map(|k| k.missed as f64).sum::<f64>() / ks.len() as f64;
            let missed_max = ks.iter().map(|k| k.missed).max().unwrap_or(0);
            let worst = ks.iter().map(|k| k.worst_cm).fold(0.0, f64::max);
            println!(
                "{:<16} {:<8} {:>5} {:>26} {:>26} {:>9.2} / {:<3} {:>9.1} ({:.1}×)",
                s,
                mode,
                ks.len(),
                stats(ks.iter().map(|k| k.to_output_ms).collect()),
                stats(ks.iter().map(|k| k.to_command_ms).collect()),
                missed_mean,
                missed_max,
                worst,
                worst / hover
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standbys_are_written_into_the_named_services_only() {
        let text =
            "[[service]]\nname = \"controller\"\nbinary = \"x\"\n[[service]]\nname = \"plant\"\n";
        let out = with_lines(text, &["controller".into()], "standby = 1\n").unwrap();
        assert_eq!(
            out,
            "[[service]]\nname = \"controller\"\nstandby = 1\nbinary = \"x\"\n[[service]]\nname = \"plant\"\n"
        );
        let e = with_lines(text, &["camera".into()], "standby = 1\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("no service \"camera\""), "{e}");
    }

    #[test]
    fn percentiles_of_sorted_samples() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(percentile(&v, 0.5), 3.0);
        assert_eq!(percentile(&v, 0.99), 5.0);
        assert!(percentile(&[], 0.5).is_nan());
    }
}
