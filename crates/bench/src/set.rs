//! What the benchmarks that fly a whole set share: starting `dualcam up` on a manifest and
//! finding its run, and the run's truth (the vehicle's distance from its hover).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use dualcam_ipc::{PlantState, names};
use dualcam_runtime::child::ChildGuard;
use dualcam_runtime::{IpcArgs, Qos, open_subscriber};
use dualcam_supervisor::events::{self, Event};
use iceoryx2::prelude::*;

/// A manifest flown with the hover mission.
pub struct HoverSet {
    /// `hover-set.toml` as written, and its text.
    pub path: PathBuf,
    pub text: String,
    /// The manifest, checked (read once).
    pub manifest: dualcam_supervisor::manifest::Manifest,
}

/// Checks `manifest` and writes it into `runs` as `hover-set.toml`, its controller flying
/// the hover mission.
pub fn hover_manifest(manifest: &Path, runs: &Path) -> anyhow::Result<HoverSet> {
    let bin =
        dualcam_supervisor::manifest::binary_dir().context("locating the dualcam executable")?;
    let m = dualcam_supervisor::manifest::load(manifest, &bin)?;
    std::fs::create_dir_all(runs).with_context(|| format!("creating {}", runs.display()))?;
    let text = with_mission(&m.text, "deploy/missions/hover.toml");
    let path = runs.join("hover-set.toml");
    std::fs::write(&path, &text)?;
    Ok(HoverSet {
        path,
        text,
        manifest: m,
    })
}

/// A manifest's text with every `"--mission", "PATH"` argument flying `mission` instead
/// (whatever mission the set flies: sim.toml's, sim-real's Fig. 16).
pub fn with_mission(text: &str, mission: &str) -> String {
    const ARG: &str = "\"--mission\", \"";
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(i) = rest.find(ARG) {
        let (head, tail) = rest.split_at(i + ARG.len());
        out.push_str(head);
        match tail.find('"') {
            Some(end) => {
                out.push_str(mission);
                rest = &tail[end..];
            }
            None => rest = tail,
        }
    }
    out.push_str(rest);
    out
}

/// Now, seconds since the Unix epoch (the latency log's interval stamps).
pub fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// Resident memory of process `pid`, kB (its `/proc/PID/status`), `None` when it is gone.
pub fn rss_kb(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()
}

/// The events of the run in `dir`, each with its CLOCK_MONOTONIC time (s).
pub fn events_of(dir: &Path) -> Vec<(f64, Event)> {
    events::read_run(dir)
}

/// The newest process of `service` in the run `dir`.
pub fn newest_pid(dir: &Path, service: &str) -> Option<u32> {
    events::newest_pid(&events::read_run(dir), service)
}

/// Every process the supervisor of the run in `dir` started (its start and restart events).
pub fn started_pids(dir: &Path) -> Vec<u32> {
    events_of(dir)
        .iter()
        .filter_map(|(_, e)| match e {
            Event::Start { pid, .. } | Event::Restart { pid, .. } => Some(*pid),
            _ => None,
        })
        .collect()
}

/// The iceoryx2 world of the run in `dir` (its `ipc.json`).
pub fn ipc_of_run(dir: &Path) -> anyhow::Result<IpcArgs> {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("ipc.json"))?)?;
    let field = |k: &str| v[k].as_str().map(str::to_string).context(k.to_string());
    Ok(IpcArgs {
        deployment: field("deployment")?,
        iox_root: field("iox_root")?.into(),
        iox_prefix: field("iox_prefix")?,
    })
}

/// A node in the iceoryx2 world of the run in `dir`, and that world.
pub fn join_run(dir: &Path) -> anyhow::Result<(IpcArgs, Node<ipc::Service>)> {
    let ipc = ipc_of_run(dir)?;
    let node = crate::ipc::node(&ipc).context("joining the run's iceoryx2 world")?;
    Ok((ipc, node))
}

/// Starts `dualcam up MANIFEST --runs RUNS` (this executable's) and waits until every
/// service of its run is up; `what` names the start in errors.
pub fn start_up(manifest: &Path, runs: &Path, what: &str) -> anyhow::Result<(ChildGuard, PathBuf)> {
    start_up_with(manifest, runs, what, None)
}

/// [`start_up`] with the runtime's fault shim on, reading `faults` (`dualcam chaos`).
pub fn start_up_with(
    manifest: &Path,
    runs: &Path,
    what: &str,
    faults: Option<&Path>,
) -> anyhow::Result<(ChildGuard, PathBuf)> {
    let mut cmd = Command::new(std::env::current_exe()?);
    match faults {
        Some(f) => cmd.env(dualcam_runtime::fault::FAULTS_ENV, f),
        None => cmd.env_remove(dualcam_runtime::fault::FAULTS_ENV),
    };
    let up = ChildGuard::spawn(
        "dualcam up",
        cmd.arg("up")
            .arg(manifest)
            .arg("--runs")
            .arg(runs)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    )?;
    let t = Instant::now();
    let suffix = format!("-{}", up.pid());
    let dir = loop {
        if let Some(d) = std::fs::read_to_string(runs.join("latest"))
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
}

/// Waits until `service`'s standby is ready (after a promotion a new one is started).
pub fn wait_standby(dir: &Path, service: &str) -> anyhow::Result<()> {
    let t = Instant::now();
    loop {
        let mut ready = false;
        for (_, e) in events_of(dir) {
            match e {
                Event::StandbyReady { service: s, .. } if s == service => ready = true,
                Event::Promoted { service: s, .. } | Event::StandbyExit { service: s, .. }
                    if s == service =>
                {
                    ready = false
                }
                _ => {}
            }
        }
        if ready {
            return Ok(());
        }
        if t.elapsed() > Duration::from_secs(30) {
            bail!("{service}'s standby was not ready within 30 s");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The run's truth stream and the hover error of its newest state.
pub struct Truth {
    sub: dualcam_runtime::EventSubscriber<PlantState>,
    _node: Node<ipc::Service>,
}

impl Truth {
    /// Joins the run in `dir`.
    pub fn of_run(dir: &Path) -> anyhow::Result<Self> {
        let (ipc, node) = join_run(dir)?;
        let sub = open_subscriber(&node, &ipc.deployment, names::PLANT, Qos::STREAM, None)?;
        Ok(Self { sub, _node: node })
    }

    /// The largest hover error (m, from (0, 0, 1)) of the states waiting.
    pub fn worst(&self) -> Option<f64> {
        let mut w: Option<f64> = None;
        self.sub.drain(|s| {
            let e = (s.position[0].powi(2) + s.position[1].powi(2) + (s.position[2] - 1.0).powi(2))
                .sqrt();
            w = Some(w.map_or(e, |x| x.max(e)));
        });
        w
    }

    /// The largest hover error over the next `d`.
    pub fn watch(&self, d: Duration) -> f64 {
        let mut worst = 0.0f64;
        let t = Instant::now();
        while t.elapsed() < d {
            if let Some(e) = self.worst() {
                worst = worst.max(e);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        worst
    }

    /// Waits until the vehicle holds within 5 cm of the hover for a second.
    pub fn settle(&self, timeout: Duration) -> anyhow::Result<()> {
        self.settle_within(0.05, timeout)
    }

    /// Waits until the vehicle holds within `within` m of the hover for a second (a set with
    /// the realism on holds its hover less tightly).
    pub fn settle_within(&self, within: f64, timeout: Duration) -> anyhow::Result<()> {
        let start = Instant::now();
        let mut near: Option<Instant> = None;
        while start.elapsed() < timeout {
            match self.worst() {
                Some(e) if e > within => near = None,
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
        bail!(
            "the vehicle did not settle within {:.0} cm of its hover within {timeout:?} (a set with the realism on: raise --settle-cm)",
            within * 100.0
        )
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_mission_argument_is_replaced() {
        let text = "args = [\"--controller\", \"pd\", \"--mission\", \"deploy/missions/fig16.toml\", \"--x\"]\nargs = [\"--mission\", \"a.toml\"]\n";
        assert_eq!(
            super::with_mission(text, "h.toml"),
            "args = [\"--controller\", \"pd\", \"--mission\", \"h.toml\", \"--x\"]\nargs = [\"--mission\", \"h.toml\"]\n"
        );
        assert_eq!(super::with_mission("no mission", "h.toml"), "no mission");
    }
}
