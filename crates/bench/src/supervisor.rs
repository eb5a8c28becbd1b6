//! `dualcam bench supervisor`: the supervisor's start-up and reaction times on a manifest.
//!
//! It starts `dualcam up MANIFEST` `--starts` times (each a process of its own, as a user runs
//! it) and reads each run's `events.log` (every event carries a CLOCK_MONOTONIC stamp, the
//! clock this command signals by). In each run:
//! - start-up: each service's time from its start to its first heartbeat, and the set's
//!   time until every service is up; any `hung` event during the start is counted (the
//!   figure that must be zero);
//! - SIGSTOP one service (in turn over the restartable ones): the time to its `hung` event,
//!   against its heartbeat deadline (ideally the deadline plus up to one heartbeat period);
//! - SIGKILL another: the time to its replacement's first heartbeat, against what it is made
//!   of (the restart backoff plus the service's own cold start measured in the same run).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use dualcam_runtime::child::ChildGuard;
use dualcam_runtime::now_ns;
use dualcam_supervisor::events::{self, Event};
use dualcam_supervisor::manifest::{self, Restart};

/// Arguments of `dualcam bench supervisor`.
#[derive(Debug, clap::Args)]
pub struct BenchSupervisorArgs {
    /// The manifest.
    #[arg(long, default_value = "deploy/sim.toml")]
    pub manifest: PathBuf,
    /// How many times the set is started.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub starts: u32,
    /// Where the run directories go.
    #[arg(long, default_value = "runs/bench-supervisor")]
    pub runs: PathBuf,
}

fn p50_max(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    (s[s.len() / 2], s[s.len() - 1])
}

/// Waits until an event of the run in `dir` stamped after `after_t` matches; returns its stamp.
fn wait_for(
    dir: &Path,
    after_t: f64,
    timeout: Duration,
    what: &str,
    pred: impl Fn(&Event) -> bool,
) -> anyhow::Result<(f64, Event)> {
    let start = Instant::now();
    loop {
        let text = std::fs::read_to_string(dir.join("events.log")).unwrap_or_default();
        if let Some((t, e)) = events::read(&text)
            .into_iter()
            .find(|(t, e)| *t >= after_t && pred(e))
        {
            return Ok((t, e));
        }
        if start.elapsed() > timeout {
            bail!(
                "no {what} within {:.0} s; see {}",
                timeout.as_secs_f64(),
                dir.join("events.log").display()
            );
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn newest_pid(dir: &Path, service: &str) -> Option<u32> {
    events::newest_pid(&events::read_run(dir), service)
}

fn signal(pid: u32, sig: i32, name: &str) -> anyhow::Result<f64> {
    let t = now_ns() as f64 * 1e-9;
    // SAFETY: kill(2) on a process of the set this command started.
    if unsafe { libc::kill(pid as i32, sig) } != 0 {
        bail!(
            "signal {sig} to {name} (pid {pid}): {}",
            std::io::Error::last_os_error()
        );
    }
    Ok(t)
}

/// Runs `dualcam bench supervisor`.
pub fn run(a: BenchSupervisorArgs) -> anyhow::Result<()> {
    let bin = manifest::binary_dir().context("locating the dualcam executable")?;
    let m = manifest::load(&a.manifest, &bin)?;
    let victims: Vec<&manifest::Service> = m
        .services
        .iter()
        .filter(|s| s.spec.restart != Restart::Never)
        .collect();
    if victims.is_empty() {
        bail!(
            "manifest {}: no restartable service to stop and kill",
            a.manifest.display()
        );
    }
    std::fs::create_dir_all(&a.runs).with_context(|| format!("creating {}", a.runs.display()))?;
    let names: Vec<String> = m.services.iter().map(|s| s.spec.name.clone()).collect();
    let mut ready: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
    let mut set_ready = Vec::new();
    let mut hung_at_start = 0usize;
    let mut stop_to_hung = Vec::new();
    let mut stop_ratio = Vec::new();
    let mut kill_to_beat = Vec::new();
    let mut kill_ratio = Vec::new();
    let dualcam = std::env::current_exe().context("locating dualcam")?;
    for i in 0..a.starts as usize {
        let mut up = ChildGuard::spawn(
            "dualcam up",
            Command::new(&dualcam)
                .args(["up", &a.manifest.to_string_lossy(), "--runs"])
                .arg(&a.runs)
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::null()),
        )?;
        let t0 = now_ns() as f64 * 1e-9;
        let start = Instant::now();
        let dir = loop {
            let latest = std::fs::read_to_string(a.runs.join("latest")).ok();
            if let Some(d) = latest.map(PathBuf::from)
                && d.to_string_lossy().ends_with(&format!("-{}", up.pid()))
            {
                break d;
            }
            if start.elapsed() > Duration::from_secs(30) {
                bail!("start {i}: no run directory");
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        wait_for(&dir, t0, Duration::from_secs(120), "set ready", |e| {
            matches!(e, Event::SetReady { .. })
        })
        .with_context(|| format!("start {i}"))?;
        let text = std::fs::read_to_string(dir.join("events.log"))?;
        for (_, e) in events::read(&text) {
            match e {
                Event::Ready {
                    service, after_ms, ..
                } => {
                    if let Some(k) = names.iter().position(|n| *n == service) {
                        ready[k].push(after_ms);
                    }
                }
                Event::SetReady { after_ms, .. } => set_ready.push(after_ms),
                Event::Hung { .. } => hung_at_start += 1,
                _ => {}
            }
        }
        // SIGSTOP: the time to its hung event
        let v = victims[i % victims.len()];
        let name = v.spec.name.clone();
        let pid = newest_pid(&dir, &name).context("the stopped service's pid")?;
        let t = signal(pid, libc::SIGSTOP, &name)?;
        let (th, _) = wait_for(
            &dir,
            t,
            Duration::from_secs(60),
            &format!("hung {name}"),
            |e| matches!(e, Event::Hung { service, pid: p, .. } if *service == name && *p == pid),
        )?;
        stop_to_hung.push((th - t) * 1e3);
        stop_ratio.push((th - t) * 1e3 / v.deadline_ms as f64);
        wait_for(
            &dir,
            th,
            Duration::from_secs(60),
            &format!("{name} up again"),
            |e| matches!(e, Event::Ready { service, .. } if *service == name),
        )?;
        // SIGKILL: the time to the replacement's first heartbeat
        let k = victims[(i + victims.len() / 2) % victims.len()];
        let name = k.spec.name.clone();
        let pid = newest_pid(&dir, &name).context("the killed service's pid")?;
        let t = signal(pid, libc::SIGKILL, &name)?;
        let (tr, _) = wait_for(
            &dir,
            t,
            Duration::from_secs(60),
            &format!("{name} up again"),
            |e| matches!(e, Event::Ready { service, pid: p, .. } if *service == name && *p != pid),
        )?;
        kill_to_beat.push((tr - t) * 1e3);
        let own_start = ready[names.iter().position(|n| *n == name).unwrap_or(0)]
            .last()
            .copied()
            .unwrap_or(0.0);
        kill_ratio.push((tr - t) * 1e3 / (k.spec.backoff_ms as f64 + own_start));
        up.signal(libc::SIGTERM);
        up.wait_timeout(Duration::from_secs(60))
            .with_context(|| format!("start {i}: dualcam up did not end"))?;
        eprintln!(
            "start {}/{}: set ready {:.0} ms, SIGSTOP→hung {:.0} ms, SIGKILL→first heartbeat {:.0} ms",
            i + 1,
            a.starts,
            set_ready.last().unwrap_or(&f64::NAN),
            stop_to_hung.last().unwrap_or(&f64::NAN),
            kill_to_beat.last().unwrap_or(&f64::NAN)
        );
    }
    println!(
        "dualcam bench supervisor: {} starts of {}",
        a.starts,
        a.manifest.display()
    );
    println!("start-up, from a process's start to its first heartbeat (p50 / max):");
    for (k, n) in names.iter().enumerate() {
        let (p50, max) = p50_max(&ready[k]);
        println!("  {n:<18} {p50:>7.0} ms / {max:>7.0} ms");
    }
    let (p50, max) = p50_max(&set_ready);
    println!("  {:<18} {p50:>7.0} ms / {max:>7.0} ms", "every service up");
    println!("hung events during the starts: {hung_at_start}");
    let (p50, max) = p50_max(&stop_to_hung);
    let (r50, rmax) = p50_max(&stop_ratio);
    println!(
        "SIGSTOP → hung event: p50 {p50:.0} ms, max {max:.0} ms ({r50:.2}× / {rmax:.2}× the heartbeat deadline)"
    );
    let (p50, max) = p50_max(&kill_to_beat);
    let (r50, rmax) = p50_max(&kill_ratio);
    println!(
        "SIGKILL → the replacement's first heartbeat: p50 {p50:.0} ms, max {max:.0} ms \
         ({r50:.2}× / {rmax:.2}× its backoff plus its own cold start)"
    );
    if hung_at_start > 0 {
        bail!("{hung_at_start} hung event(s) during start-up");
    }
    Ok(())
}
