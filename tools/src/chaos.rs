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
//! | `slow:S` (SIGSTOP 20 ms / SIGCONT 10 ms for 3 s: a third of a core) | `holds` | at most the failsafe's hold, the set up (a promotion of S's standby is allowed and reported) |
//! | `hog` (every core busy 3 s) | `flies` | no failsafe |
//! | `drop:TOPIC:P`, `dup:TOPIC:P` (3 s, probability P) | `holds` | as `slow:S` |
//! | `delay:TOPIC:MS` (3 s, each message held MS ms) | `holds` | as `slow:S` |
//! | `kill:S`, `stop:S` of a flight controller (`dualcam-fc`, its firmware with it; after every other fault but the supervisor's) | `down` | the events say the firmware rebooted or the vehicle is down within 15 s (a rebooted flight controller must not arm in the air); the campaign's flying ends there |
//! | `kill:supervisor` (SIGKILL of `dualcam up`; always last) | `failsafe` | the transmitter flies its failsafe (descends before any cut), every process of the set ends within 15 s, and the clean-up the next `dualcam up` runs leaves nothing |
//!
//! and every fault but the supervisor's kill leaves the transmitter forwarding again and keeps
//! the vehicle within `--max-deviation-cm` of its hover. The message
//! faults go through the runtime's fault shim ([`dualcam_runtime::fault`]), which is on only
//! in a set this command starts with messages faults planned (a hidden environment variable
//! names its rules file); the heartbeat is never touched. The faults come in the given order,
//! shuffled by `--seed`; between two the vehicle settles back and every standby is ready
//! again. At the end the set is stopped and nothing of it may be left in `/dev/shm` or its
//! iceoryx2 root. A report in markdown and JSON goes to `--out`; the exit status is 1 when a
//! fault (or the clean-up) failed.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use dualcam_ipc::{Actuation, TransmitterPhase, names};
use dualcam_runtime::fault::{self as shim, Action};
use dualcam_runtime::{Qos, now_ns, open_subscriber};
use dualcam_supervisor::events::Event;
use iceoryx2::prelude::*;
use serde::Serialize;

use dualcam_bench::set::{Truth, events_of, ipc_of_run, newest_pid, start_up_with, wait_standby};

/// Arguments of `dualcam chaos`.
#[derive(Debug, clap::Args)]
pub struct ChaosArgs {
    /// The manifest (flown with the hover mission).
    #[arg(default_value = "deploy/sim.toml")]
    pub manifest: PathBuf,
    /// The faults, comma-separated: kill:SERVICE, stop:SERVICE, slow:SERVICE, hog,
    /// drop:TOPIC:P, dup:TOPIC:P, delay:TOPIC:MS, kill:supervisor. Default: kill, stop and
    /// slow of every service with a standby or a restart policy (not the plant), poses
    /// dropped, duplicated and delayed, a hog, then the supervisor killed.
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
    /// Before each fault the vehicle must hold within this distance of its hover for a
    /// second, cm (the realism's wind and noise need more than the clean set's 5).
    #[arg(long, default_value_t = 5.0, value_parser = positive_cm)]
    pub settle_cm: f64,
    /// A soak: the faults (but those that end the flight) over and over for this many
    /// minutes, one every --every-s, the set's memory, file descriptors and /dev/shm looked
    /// at before each; judged flat or not.
    #[arg(long, value_parser = soak_minutes)]
    pub soak_minutes: Option<f64>,
    /// A soak's fault period, s.
    #[arg(long, default_value_t = 60.0, value_parser = every_s)]
    pub every_s: f64,
}

fn soak_minutes(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v <= 24.0 * 60.0 => Ok(v),
        _ => Err(format!("{s}: minutes, 0 < m <= 1440")),
    }
}

fn every_s(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && (5.0..=3600.0).contains(&v) => Ok(v),
        _ => Err(format!("{s}: seconds between faults, 5 to 3600")),
    }
}

/// One look at the set's resources during a soak.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Sample {
    /// Minutes since the soak began.
    pub t_min: f64,
    pub processes: usize,
    /// Resident memory of every process of the set, the supervisor's included.
    pub rss_mb: f64,
    pub fds: usize,
    /// The run's /dev/shm files and the memory they hold.
    pub shm_files: usize,
    pub shm_mb: f64,
}

/// Looks at the set of `supervisor` and the /dev/shm files of `prefix`.
fn sample(supervisor: u32, prefix: &str, t_min: f64) -> Sample {
    use std::os::unix::fs::MetadataExt;
    let mut pids = dualcam_supervisor::stale::processes_of(supervisor);
    pids.push(supervisor);
    let rss_kb: u64 = pids
        .iter()
        .filter_map(|p| dualcam_bench::set::rss_kb(*p))
        .sum();
    let fds = pids
        .iter()
        .filter_map(|p| std::fs::read_dir(format!("/proc/{p}/fd")).ok())
        .map(|d| d.count())
        .sum();
    let files = dualcam_runtime::cleanup::shm_files(prefix);
    let shm_bytes: u64 = files
        .iter()
        .filter_map(|f| std::fs::metadata(format!("/dev/shm/{f}")).ok())
        .map(|m| m.blocks() * 512)
        .sum();
    Sample {
        t_min,
        processes: pids.len(),
        rss_mb: rss_kb as f64 / 1024.0,
        fds,
        shm_files: files.len(),
        shm_mb: shm_bytes as f64 / (1024.0 * 1024.0),
    }
}

/// Whether a soak's samples stayed flat (no I/O): the last third against the first third —
/// memory (mean) within 15 % + 10 MB, descriptors (most) within 16, /dev/shm files (most)
/// within 4 and their memory (most) within 10 % + 16 MB. `None` with fewer than 6 samples
/// (too short to judge).
pub fn flat(samples: &[Sample]) -> Option<(bool, String)> {
    if samples.len() < 6 {
        return None;
    }
    let third = samples.len() / 3;
    let (first, last) = (&samples[..third], &samples[samples.len() - third..]);
    let mean = |v: &[Sample], f: fn(&Sample) -> f64| v.iter().map(f).sum::<f64>() / v.len() as f64;
    let most = |v: &[Sample], f: fn(&Sample) -> f64| v.iter().map(f).fold(f64::MIN, f64::max);
    let mut why = Vec::new();
    let (r0, r1) = (mean(first, |s| s.rss_mb), mean(last, |s| s.rss_mb));
    if r1 > r0 * 1.15 + 10.0 {
        why.push(format!("memory grew from {r0:.0} MB to {r1:.0} MB"));
    }
    let (f0, f1) = (most(first, |s| s.fds as f64), most(last, |s| s.fds as f64));
    if f1 > f0 + 16.0 {
        why.push(format!("file descriptors grew from {f0:.0} to {f1:.0}"));
    }
    let (n0, n1) = (
        most(first, |s| s.shm_files as f64),
        most(last, |s| s.shm_files as f64),
    );
    if n1 > n0 + 4.0 {
        why.push(format!("/dev/shm files grew from {n0:.0} to {n1:.0}"));
    }
    let (m0, m1) = (most(first, |s| s.shm_mb), most(last, |s| s.shm_mb));
    if m1 > m0 * 1.10 + 16.0 {
        why.push(format!(
            "/dev/shm memory grew from {m0:.0} MB to {m1:.0} MB"
        ));
    }
    Some((why.is_empty(), why.join("; ")))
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
    /// The service's CPU throttled (stopped and continued in turn).
    Slow(String),
    Hog,
    /// Messages of a topic dropped, duplicated or delayed by the runtime's shim.
    Message(String, Action),
    /// `dualcam up` itself SIGKILLed.
    KillSupervisor,
}

/// How long a hog, a throttle or a message fault lasts.
const FAULT_TIME: Duration = Duration::from_secs(3);

impl Fault {
    /// `kill:S`, `stop:S`, `slow:S`, `hog`, `drop:T:P`, `dup:T:P`, `delay:T:MS` or
    /// `kill:supervisor`.
    pub fn parse(s: &str) -> Result<Self, String> {
        let what = || {
            format!(
                "fault {s:?}: write kill:SERVICE, stop:SERVICE, slow:SERVICE, hog, drop:TOPIC:P, dup:TOPIC:P, delay:TOPIC:MS or kill:supervisor"
            )
        };
        match s.split_once(':') {
            Some(("kill", "supervisor")) => Ok(Self::KillSupervisor),
            Some(("kill", name)) if !name.is_empty() => Ok(Self::Kill(name.into())),
            Some(("stop", name)) if !name.is_empty() => Ok(Self::Stop(name.into())),
            Some(("slow", name)) if !name.is_empty() => Ok(Self::Slow(name.into())),
            Some((action @ ("drop" | "dup" | "delay"), rest)) => {
                let (topic, value) = rest.rsplit_once(':').ok_or_else(what)?;
                if topic.is_empty() {
                    return Err(what());
                }
                // the shim's own parser checks the value as it checks its file
                let rule = shim::parse(&format!("{topic} {action} {value} 0"))
                    .map_err(|e| format!("fault {s:?}: {}", e.what))?;
                match rule.first() {
                    Some(r) => Ok(Self::Message(r.topic.clone(), r.action)),
                    None => Err(what()),
                }
            }
            None if s == "hog" => Ok(Self::Hog),
            _ => Err(what()),
        }
    }

    fn name(&self) -> String {
        match self {
            Self::Kill(s) => format!("kill:{s}"),
            Self::Stop(s) => format!("stop:{s}"),
            Self::Slow(s) => format!("slow:{s}"),
            Self::Hog => "hog".into(),
            Self::Message(t, Action::Drop(p)) => format!("drop:{t}:{p}"),
            Self::Message(t, Action::Dup(p)) => format!("dup:{t}:{p}"),
            Self::Message(t, Action::Delay(d)) => format!("delay:{t}:{}", d.as_millis()),
            Self::KillSupervisor => "kill:supervisor".into(),
        }
    }

    fn service(&self) -> Option<&str> {
        match self {
            Self::Kill(s) | Self::Stop(s) | Self::Slow(s) => Some(s),
            Self::Hog | Self::Message(..) | Self::KillSupervisor => None,
        }
    }

    /// A fault after which something is expected to replace the faulty process.
    fn replaces(&self) -> bool {
        matches!(self, Self::Kill(_) | Self::Stop(_))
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
    /// Nothing is replaced; the transmitter may hold hover thrust for commands that do not
    /// come (its first failsafe stage), never descend or cut, and forwards again after.
    Holds,
    /// The set ends (its supervisor gone): the transmitter flies its failsafe.
    Failsafe,
    /// The vehicle is lost and the set says so: a flight controller (its firmware) killed
    /// reboots, and a rebooted flight controller is never armed in the air.
    Down,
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

/// Judges one fault (no I/O): what was seen against what was expected. `failsafe` holds the
/// transmitter's failsafe stages in the order they were first seen; `recovery_ms` is the
/// time to the replacement (standby, restart) or, for `Failsafe`, to the last process of the
/// set gone.
pub fn judge(
    expected: Expected,
    recovery_ms: Option<f64>,
    failsafe: &[TransmitterPhase],
    forwarding_after: bool,
    worst_cm: f64,
    max_cm: f64,
) -> (bool, String) {
    use TransmitterPhase::{FailsafeCut, FailsafeDescend, FailsafeHold};
    let mut why = Vec::new();
    match (expected, recovery_ms) {
        (Expected::Standby, Some(ms)) if ms > 200.0 => {
            why.push(format!("the standby took over after {ms:.0} ms (> 200)"))
        }
        (Expected::Restart, Some(ms)) if ms > 5000.0 => {
            why.push(format!("up again after {ms:.0} ms (> 5000)"))
        }
        (Expected::Failsafe, Some(ms)) if ms > 15000.0 => why.push(format!(
            "the set's last process ended after {ms:.0} ms (> 15000)"
        )),
        (Expected::Standby | Expected::Restart, None) => why.push("never recovered".into()),
        (Expected::Failsafe, None) => why.push("processes of the set still run".into()),
        (Expected::Down, None) => {
            why.push("nothing said the vehicle was down or the firmware rebooted".into())
        }
        _ => {}
    }
    let cut = failsafe.iter().position(|&p| p == FailsafeCut);
    let descended = failsafe.iter().position(|&p| p == FailsafeDescend);
    match (expected, failsafe.last()) {
        // the vehicle is lost: whatever the transmitter did after is no failure of it
        (Expected::Down, _) => {}
        (Expected::Failsafe, None) => why.push("the transmitter never flew its failsafe".into()),
        (Expected::Failsafe, Some(_))
            if cut.is_some() && descended.is_none_or(|d| Some(d) > cut) =>
        {
            why.push("the failsafe cut the motors without descending first".into())
        }
        (Expected::Failsafe, Some(_)) => {}
        (_, Some(_)) if cut.is_some() => why.push("the failsafe cut the motors".into()),
        (Expected::Standby | Expected::Flies, Some(p)) => {
            why.push(format!("the failsafe was reached ({p:?})"))
        }
        (Expected::Holds, Some(_)) if failsafe.iter().any(|&p| p != FailsafeHold) => {
            why.push("the failsafe went past its hold (descended)".into())
        }
        _ => {}
    }
    if !matches!(expected, Expected::Failsafe | Expected::Down) && !forwarding_after {
        why.push("the transmitter did not forward commands again".into());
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
        return Ok(match fault {
            Fault::KillSupervisor => Expected::Failsafe,
            Fault::Message(..) => Expected::Holds,
            _ => Expected::Flies,
        });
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
    if !fault.replaces() {
        return Ok(Expected::Holds);
    }
    if s.spec.restart == dualcam_supervisor::manifest::Restart::Never {
        bail!(
            "{}: {name} is never restarted (restart = \"never\"): its loss ends the flight, no fault to survive",
            fault.name()
        );
    }
    Ok(if s.runs("dualcam-fc") {
        Expected::Down
    } else if s.spec.standby > 0 {
        Expected::Standby
    } else {
        Expected::Restart
    })
}

/// The faults' order: as given, or shuffled by `seed` (a small xorshift: replayable); the
/// supervisor's kill, which ends the set, last.
pub fn order(faults: Vec<Fault>, seed: Option<u64>) -> Vec<Fault> {
    let (last, mut faults): (Vec<Fault>, Vec<Fault>) = faults
        .into_iter()
        .partition(|f| *f == Fault::KillSupervisor);
    if let Some(seed) = seed {
        let mut x = seed | 1;
        for i in (1..faults.len()).rev() {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            faults.swap(i, (x % (i as u64 + 1)) as usize);
        }
    }
    faults.extend(last.into_iter().take(1));
    faults
}

/// Throttles `pid` for `d`: stopped 20 ms, continued 10 ms, in turn (a third of a core, as
/// a cgroup's CPU quota would leave it), and continued at the end.
fn throttle(pid: u32, d: Duration) {
    let t = Instant::now();
    while t.elapsed() < d {
        // SAFETY: kill(2) on a process of the set this command started.
        unsafe { libc::kill(pid as i32, libc::SIGSTOP) };
        std::thread::sleep(Duration::from_millis(20));
        // SAFETY: as above.
        unsafe { libc::kill(pid as i32, libc::SIGCONT) };
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The promotions of the events after `t0` (s, CLOCK_MONOTONIC), as "service (reason)".
fn promotions_since(dir: &Path, t0: f64) -> Vec<String> {
    events_of(dir)
        .into_iter()
        .filter_map(|(t, e)| match e {
            Event::Promoted {
                service, reason, ..
            } if t >= t0 => Some(format!("{service} ({reason:?})")),
            _ => None,
        })
        .collect()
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
    let set = dualcam_bench::set::hover_manifest(&a.manifest, &a.out)?;
    let (hover, m) = (set.path, set.manifest);
    let faults: Vec<Fault> = if a.faults.is_empty() {
        let mut f = Vec::new();
        for s in &m.services {
            if s.spec.restart != dualcam_supervisor::manifest::Restart::Never {
                let n = &s.spec.name;
                f.extend([Fault::Kill(n.clone()), Fault::Stop(n.clone())]);
                f.push(Fault::Slow(n.clone()));
            }
        }
        f.extend([
            Fault::Message(names::POSE.into(), Action::Drop(0.3)),
            Fault::Message(names::POSE.into(), Action::Dup(0.5)),
            Fault::Message(
                names::BLOBS_GROUND.into(),
                Action::Delay(Duration::from_millis(20)),
            ),
            Fault::Hog,
            Fault::KillSupervisor,
        ]);
        f
    } else {
        a.faults
            .iter()
            .map(|s| Fault::parse(s))
            .collect::<Result<_, _>>()
            .map_err(anyhow::Error::msg)?
    };
    let faults = order(faults, a.seed);
    let mut plan: Vec<(Fault, Expected)> = faults
        .into_iter()
        .map(|f| expected_of(&m, &f).map(|e| (f, e)))
        .collect::<anyhow::Result<_>>()?;
    // a fault that downs the vehicle ends the flying: after every other, before the
    // supervisor's kill (sort is stable)
    plan.sort_by_key(|(_, e)| match e {
        Expected::Down => 1,
        Expected::Failsafe => 2,
        _ => 0,
    });
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    // the shim is on only when a message fault is planned; its rules file starts empty
    let rules = plan
        .iter()
        .any(|(f, _)| matches!(f, Fault::Message(..)))
        .then(|| std::path::absolute(a.out.join("faults.rules")))
        .transpose()
        .context("the rules file's path")?;
    if let Some(r) = &rules {
        shim::write(r, &[]).with_context(|| format!("writing {}", r.display()))?;
    }
    let (mut up, dir) = start_up_with(&hover, &a.out, "the chaos set", rules.as_deref())?;
    let ipc = ipc_of_run(&dir)?;
    let truth = Truth::of_run(&dir)?;
    let node = NodeBuilder::new()
        .config(&ipc.config()?)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("joining the run's iceoryx2 world: {e:?}"))?;
    // the commands forwarded, and what the transmitter wrote to the vehicle (its failsafe's
    // values go only there; a set on firmware has no sim link)
    let acts = [names::TRANSMITTED, names::ACTUATION]
        .into_iter()
        .map(|t| open_subscriber::<Actuation>(&node, &ipc.deployment, t, Qos::STREAM, None))
        .collect::<Result<Vec<_>, _>>()?;
    truth.settle_within(a.settle_cm * 0.01, Duration::from_secs(60))?;
    let mut outcomes = Vec::new();
    let mut set_ended = false;
    let mut flying_ended = false;
    let mut skipped: Vec<String> = Vec::new();
    let mut samples: Vec<Sample> = Vec::new();
    let soak = a.soak_minutes.map(|m| Duration::from_secs_f64(m * 60.0));
    let soak_start = Instant::now();
    let mut last_fault: Option<Instant> = None;
    let sequence: Box<dyn Iterator<Item = &(Fault, Expected)>> = match soak {
        // over and over, but for the faults that end the flight
        Some(d) => Box::new(
            plan.iter()
                .filter(|(_, e)| !matches!(e, Expected::Down | Expected::Failsafe))
                .cycle()
                .take_while(move |_| soak_start.elapsed() < d),
        ),
        None => Box::new(plan.iter()),
    };
    if soak.is_some()
        && !plan
            .iter()
            .any(|(_, e)| !matches!(e, Expected::Down | Expected::Failsafe))
    {
        bail!(
            "--soak-minutes: no fault to repeat (the supervisor's kill and a flight controller's end the flight)"
        );
    }
    for (fault, expected) in sequence {
        if set_ended {
            break;
        }
        if soak.is_some() {
            let every = Duration::from_secs_f64(a.every_s);
            while last_fault.is_some_and(|t| t.elapsed() < every) {
                std::thread::sleep(Duration::from_millis(200));
            }
            last_fault = Some(Instant::now());
            let s = sample(
                up.pid(),
                ipc.prefix(),
                soak_start.elapsed().as_secs_f64() / 60.0,
            );
            eprintln!(
                "chaos: soak {:.1} min: {} processes, {:.0} MB, {} fds, {} /dev/shm files ({:.0} MB)",
                s.t_min, s.processes, s.rss_mb, s.fds, s.shm_files, s.shm_mb
            );
            samples.push(s);
        }
        if flying_ended {
            eprintln!("chaos: {} skipped: the vehicle is down", fault.name());
            skipped.push(fault.name());
            continue;
        }
        if !flying_ended {
            truth.settle_within(a.settle_cm * 0.01, Duration::from_secs(60))?;
        }
        if let Some(s) = fault.service()
            && *expected == Expected::Standby
        {
            wait_standby(&dir, s)?;
        }
        for a in &acts {
            a.drain(|_| {});
        }
        let old_pid = fault
            .service()
            .and_then(|s| newest_pid(&dir, s))
            .unwrap_or(0);
        // every process of the set, read only for the supervisor's kill
        let pids = if *fault == Fault::KillSupervisor {
            dualcam_bench::set::started_pids(&dir)
        } else {
            Vec::new()
        };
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
            Fault::Message(topic, action) => {
                if let Some(r) = &rules {
                    shim::write(
                        r,
                        &[shim::Rule {
                            topic: topic.clone(),
                            action: *action,
                            until_ns: now_ns() + FAULT_TIME.as_nanos() as u64,
                        }],
                    )
                    .with_context(|| format!("writing {}", r.display()))?;
                }
            }
            Fault::KillSupervisor => up.signal(libc::SIGKILL),
            Fault::Slow(_) | Fault::Hog => {}
        }
        let mut worst = 0.0f64;
        let mut stages: Vec<TransmitterPhase> = Vec::new();
        let last = std::cell::Cell::new(None);
        let watch = |worst: &mut f64, stages: &mut Vec<TransmitterPhase>| {
            *worst = worst.max(truth.worst().unwrap_or(0.0));
            for a in &acts {
                a.drain(|x| {
                    let phase = TransmitterPhase::from_u8(x.phase);
                    // (a firmware set's sim link also carries the firmware's own idle samples)
                    if phase != Some(TransmitterPhase::Waiting) {
                        last.set(phase);
                    }
                    if let Some(p) = phase
                        && p != TransmitterPhase::Forwarding
                        && p != TransmitterPhase::Waiting
                        && !stages.contains(&p)
                    {
                        stages.push(p);
                    }
                });
            }
        };
        let mut found = None;
        match fault {
            Fault::Hog | Fault::Slow(_) | Fault::Message(..) => {
                let f = fault.clone();
                let busy = std::thread::spawn(move || match f {
                    Fault::Hog => hog(FAULT_TIME),
                    Fault::Slow(_) => throttle(old_pid, FAULT_TIME),
                    _ => std::thread::sleep(FAULT_TIME),
                });
                while !busy.is_finished() {
                    watch(&mut worst, &mut stages);
                    std::thread::sleep(Duration::from_millis(10));
                }
                let _ = busy.join();
                if let Some(r) = &rules {
                    shim::write(r, &[]).with_context(|| format!("writing {}", r.display()))?;
                }
            }
            Fault::KillSupervisor => {
                let begun = Instant::now();
                let mut reaped = false;
                while !reaped && begun.elapsed() < Duration::from_secs(5) {
                    reaped = up.try_wait().is_some();
                    watch(&mut worst, &mut stages);
                    std::thread::sleep(Duration::from_millis(5));
                }
                while begun.elapsed() < Duration::from_secs(20) {
                    watch(&mut worst, &mut stages);
                    if !pids.iter().any(|&p| dualcam_runtime::proc::exists(p)) {
                        found = Some((now_ns() as f64 * 1e-9, "the set ended".to_string()));
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
                set_ended = true;
            }
            Fault::Kill(_) | Fault::Stop(_) if *expected == Expected::Down => {
                let begun = Instant::now();
                while begun.elapsed() < Duration::from_secs(15) {
                    watch(&mut worst, &mut stages);
                    found = events_of(&dir).into_iter().find_map(|(t, e)| match e {
                        Event::VehicleDown { cause } if t >= t0 => {
                            Some((t, format!("vehicle down: {cause}")))
                        }
                        Event::FirmwareRebooted { detail } if t >= t0 => {
                            Some((t, format!("firmware rebooted: {detail}")))
                        }
                        _ => None,
                    });
                    if found.is_some() {
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
                // nothing flies after it: no settling, no further fault
                flying_ended = true;
            }
            Fault::Kill(_) | Fault::Stop(_) => {
                let service = fault.service().unwrap_or_default().to_string();
                let begun = Instant::now();
                while begun.elapsed() < Duration::from_secs(15) {
                    watch(&mut worst, &mut stages);
                    found = recovery(&dir, &service, old_pid, t0);
                    if found.is_some() {
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
        }
        let after = Instant::now();
        // what the transmitter does after the fault is what it does from here on
        watch(&mut worst, &mut stages);
        last.set(None);
        while !set_ended && after.elapsed() < Duration::from_secs(2) {
            watch(&mut worst, &mut stages);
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
        let mut observed = match (&found, fault) {
            (Some((_, what)), _) => what.clone(),
            (None, Fault::Kill(_) | Fault::Stop(_)) => "not recovered within 15 s".into(),
            (None, Fault::KillSupervisor) => "processes of the set still run after 20 s".into(),
            (None, _) => "flew on".into(),
        };
        let mut extra = None;
        if matches!(expected, Expected::Flies | Expected::Holds) {
            let promoted = promotions_since(&dir, t0);
            if !promoted.is_empty() {
                observed += &format!("; promoted: {}", promoted.join(", "));
            }
            if up.try_wait().is_some() {
                extra = Some("the set stopped".to_string());
                set_ended = true;
            }
        }
        // the vehicle's fall is the expected outcome, not a deviation to judge
        let worst_cm = worst * 100.0;
        let max_cm = if *expected == Expected::Down {
            f64::INFINITY
        } else {
            a.max_deviation_cm
        };
        let forwarding_after = last.get() == Some(TransmitterPhase::Forwarding);
        if !forwarding_after && !matches!(expected, Expected::Failsafe | Expected::Down) {
            observed += &format!("; the transmitter's last phase {:?}", last.get());
        }
        let (mut pass, mut why) = judge(
            *expected,
            recovery_ms,
            &stages,
            forwarding_after,
            worst_cm,
            max_cm,
        );
        if let Some(x) = extra {
            pass = false;
            why = if why.is_empty() {
                x
            } else {
                format!("{why}; {x}")
            };
        }
        let failsafe = (!stages.is_empty()).then(|| {
            stages
                .iter()
                .map(|p| format!("{p:?}"))
                .collect::<Vec<_>>()
                .join(" → ")
        });
        eprintln!(
            "chaos: {} (expected {expected:?}): {observed}{}, worst {worst_cm:.1} cm{} — {}",
            fault.name(),
            recovery_ms.map_or(String::new(), |ms| format!(" after {ms:.0} ms")),
            failsafe
                .as_ref()
                .map_or(String::new(), |p| format!(", failsafe {p}")),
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
            failsafe,
            pass,
            why,
        });
    }
    drop(acts);
    drop(node);
    drop(truth);
    if !set_ended {
        up.signal(libc::SIGTERM);
        let _ = up.wait_timeout(Duration::from_secs(60));
    }
    if set_ended {
        // nobody took the set down: what the next `dualcam up` does first, remove the dead
        // run's files (this command's own nodes are gone, so the world is unused)
        dualcam_supervisor::stale::clean_stale_runs(&a.out);
    }
    let left = leftovers(&ipc);
    if let Some(r) = &rules {
        let _ = std::fs::remove_file(r);
    }
    let steady = soak.map(|_| flat(&samples));
    report(
        &a,
        &dir,
        &outcomes,
        &skipped,
        &left,
        &samples,
        steady.clone().flatten(),
    )?;
    let failed = outcomes.iter().filter(|o| !o.pass).count();
    if let Some(v) = &steady {
        match v {
            None => bail!(
                "the soak was too short to judge ({} samples, 6 needed): give --soak-minutes at least 6 × --every-s",
                samples.len()
            ),
            Some((false, why)) => bail!("the soak did not stay flat: {why}"),
            Some((true, _)) => {}
        }
    }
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

fn report(
    a: &ChaosArgs,
    dir: &Path,
    outcomes: &[Outcome],
    skipped: &[String],
    left: &[String],
    samples: &[Sample],
    steady: Option<(bool, String)>,
) -> anyhow::Result<()> {
    let json = serde_json::json!({
        "manifest": a.manifest,
        "run": dir,
        "seed": a.seed,
        "max_deviation_cm": a.max_deviation_cm,
        "faults": outcomes,
        "skipped": skipped,
        "soak": a.soak_minutes.map(|m| serde_json::json!({
            "minutes": m,
            "every_s": a.every_s,
            "samples": samples,
            "flat": steady.as_ref().map(|(ok, _)| *ok),
            "why": steady.as_ref().map(|(_, why)| why.clone()),
        })),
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
    if let Some(m) = a.soak_minutes {
        md += &format!(
            "\n## Soak: {m} min, a fault every {} s: {}\n\n| min | processes | RSS MB | fds | /dev/shm files | /dev/shm MB |\n|---|---|---|---|---|---|\n",
            a.every_s,
            match &steady {
                Some((true, _)) => "flat".to_string(),
                Some((false, why)) => format!("NOT flat: {why}"),
                None => "too short to judge".to_string(),
            }
        );
        for s in samples {
            md += &format!(
                "| {:.1} | {} | {:.0} | {} | {} | {:.0} |\n",
                s.t_min, s.processes, s.rss_mb, s.fds, s.shm_files, s.shm_mb
            );
        }
    }
    if !skipped.is_empty() {
        md += &format!(
            "\nNot run, the vehicle being down after a flight controller's fault: {}.\n",
            skipped.join(", ")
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
        assert_eq!(Fault::parse("kill:supervisor"), Ok(Fault::KillSupervisor));
        assert_eq!(
            Fault::parse("slow:tracker-ground"),
            Ok(Fault::Slow("tracker-ground".into()))
        );
        assert_eq!(
            Fault::parse("drop:blobs/ground:0.25"),
            Ok(Fault::Message("blobs/ground".into(), Action::Drop(0.25)))
        );
        assert_eq!(
            Fault::parse("delay:pose:40"),
            Ok(Fault::Message(
                "pose".into(),
                Action::Delay(Duration::from_millis(40))
            ))
        );
        for f in [
            "dup:pose:0.5",
            "delay:pose:40",
            "drop:blobs/ground:0.25",
            "slow:x",
        ] {
            assert_eq!(Fault::parse(f).unwrap().name(), f, "the name parses back");
        }
        for bad in ["kill:", "zap:x", "hog:1", "", "drop:pose", "drop::0.5"] {
            assert!(
                Fault::parse(bad).unwrap_err().contains("kill:SERVICE"),
                "{bad}"
            );
        }
        for (bad, says) in [
            ("drop:pose:2", "probability"),
            ("delay:pose:9000", "milliseconds"),
        ] {
            assert!(Fault::parse(bad).unwrap_err().contains(says), "{bad}");
        }
    }

    #[test]
    fn a_soak_is_flat_unless_a_resource_grows() {
        let at = |i: usize, rss: f64, fds: usize, files: usize| Sample {
            t_min: i as f64,
            processes: 12,
            rss_mb: rss,
            fds,
            shm_files: files,
            shm_mb: 200.0,
        };
        let steady: Vec<Sample> = (0..9)
            .map(|i| at(i, 300.0 + (i % 2) as f64 * 8.0, 400 + i % 3, 90))
            .collect();
        assert_eq!(flat(&steady).map(|v| v.0), Some(true));
        assert!(flat(&steady[..5]).is_none(), "too short to judge");
        let leak: Vec<Sample> = (0..9)
            .map(|i| at(i, 300.0 + 20.0 * i as f64, 400 + 5 * i, 90 + i))
            .collect();
        let (ok, why) = flat(&leak).unwrap();
        assert!(
            !ok && why.contains("memory")
                && why.contains("descriptors")
                && why.contains("/dev/shm files"),
            "{why}"
        );
    }

    #[test]
    fn a_seed_shuffles_the_same_way_every_time() {
        let f: Vec<Fault> = (0..6).map(|i| Fault::Kill(i.to_string())).collect();
        assert_eq!(order(f.clone(), None), f);
        // the supervisor's kill ends the set: last, whatever the seed
        let mut with_sup = vec![Fault::KillSupervisor];
        with_sup.extend(f.clone());
        for seed in [None, Some(1), Some(7)] {
            assert_eq!(
                order(with_sup.clone(), seed).last(),
                Some(&Fault::KillSupervisor)
            );
        }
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
        let j = |e, ms, stages: &[TransmitterPhase], cm| judge(e, ms, stages, true, cm, 10.0);
        assert!(j(Expected::Standby, Some(40.0), &[], 1.0).0);
        let (ok, why) = j(Expected::Standby, Some(400.0), &[FailsafeHold], 1.0);
        assert!(
            !ok && why.contains("400 ms") && why.contains("FailsafeHold"),
            "{why}"
        );
        // a restart may hold the vehicle in the failsafe, never cut it
        assert!(j(Expected::Restart, Some(300.0), &[FailsafeHold], 2.0).0);
        assert!(!j(Expected::Restart, Some(300.0), &[FailsafeCut], 2.0).0);
        assert!(!j(Expected::Restart, None, &[], 2.0).0);
        assert!(!j(Expected::Flies, None, &[], 12.0).0);
        assert!(j(Expected::Flies, None, &[], 2.0).0);
        assert!(!j(Expected::Flies, None, &[FailsafeHold], 2.0).0);
        // lost messages may make the transmitter hold, never descend
        assert!(j(Expected::Holds, None, &[FailsafeHold], 2.0).0);
        let (ok, why) = j(Expected::Holds, None, &[FailsafeHold, FailsafeDescend], 2.0);
        assert!(!ok && why.contains("descended"), "{why}");
        // and every one leaves the transmitter forwarding
        let (ok, why) = judge(Expected::Holds, None, &[FailsafeHold], false, 2.0, 10.0);
        assert!(!ok && why.contains("forward"), "{why}");
        // the supervisor's kill: the failsafe must be flown, descending before any cut
        let sup = |stages: &[TransmitterPhase], ms| {
            judge(Expected::Failsafe, ms, stages, false, 2.0, 10.0)
        };
        assert!(sup(&[FailsafeHold, FailsafeDescend, FailsafeCut], Some(3000.0)).0);
        assert!(sup(&[FailsafeDescend], Some(3000.0)).0);
        let (ok, why) = sup(&[FailsafeCut], Some(3000.0));
        assert!(!ok && why.contains("without descending"), "{why}");
        let (ok, why) = sup(&[], Some(3000.0));
        assert!(!ok && why.contains("never flew its failsafe"), "{why}");
        let (ok, why) = sup(&[FailsafeDescend], None);
        assert!(!ok && why.contains("still run"), "{why}");
        assert!(!sup(&[FailsafeDescend], Some(16000.0)).0);
        // a flight controller killed: the vehicle is down, said by the set
        assert!(
            judge(
                Expected::Down,
                Some(900.0),
                &[FailsafeHold],
                false,
                80.0,
                f64::INFINITY
            )
            .0
        );
        let (ok, why) = judge(Expected::Down, None, &[], false, 80.0, f64::INFINITY);
        assert!(!ok && why.contains("nothing said"), "{why}");
    }
}
