//! Finding a running set (`<runs>/latest`, a run's `ipc.json`) and talking to its
//! supervisor's control service (iceoryx2 request-response): the requests of `dualcam
//! status`, `restart`, `stop`, `swap`, `top` and of the benchmarks, and waiting for a set.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Args;
use dualcam_ipc::{SupervisorOp, SupervisorRequest, SupervisorResponse, fixed_name, names};
use dualcam_runtime::IpcArgs;
use iceoryx2::prelude::*;

/// Which run to talk to.
#[derive(Debug, Args)]
pub struct RunArg {
    /// The run directory (default: the latest under --runs).
    #[arg(long, global = true)]
    pub run: Option<PathBuf>,
    /// Parent of the run directories.
    #[arg(long, global = true, default_value = "runs")]
    pub runs: PathBuf,
}

/// The run directory: `run` when given, else the one `<runs>/latest` names.
pub fn run_dir(run: Option<&Path>, runs: &Path) -> anyhow::Result<PathBuf> {
    match run {
        Some(d) => Ok(d.to_path_buf()),
        None => {
            let latest = runs.join("latest");
            Ok(PathBuf::from(
                std::fs::read_to_string(&latest).with_context(|| {
                    format!(
                        "no run: {} is missing (start one with dualcam up)",
                        latest.display()
                    )
                })?,
            ))
        }
    }
}

/// What a run's `ipc.json` says: its iceoryx2 world, its supervisor, where it ran.
pub struct RunInfo {
    /// The run directory.
    pub dir: PathBuf,
    /// Its iceoryx2 world.
    pub ipc: IpcArgs,
    /// Its supervisor's pid.
    pub supervisor_pid: Option<u32>,
    /// The directory `dualcam up` ran in (absent in runs of an older dualcam).
    pub workdir: Option<PathBuf>,
}

impl RunInfo {
    /// Whether the run's supervisor still runs (a zombie does not: `dualcam up --top`
    /// reaps its child only after top).
    pub fn running(&self) -> bool {
        self.supervisor_pid
            .is_some_and(dualcam_runtime::proc::running)
    }

    /// Refuses a run whose set has stopped: an observer joining it would only make a dead
    /// world's files again.
    pub fn require_running(&self) -> anyhow::Result<()> {
        if self.running() {
            return Ok(());
        }
        anyhow::bail!(
            "the run {} is not running (its supervisor is gone); start one with dualcam up",
            self.dir.display()
        )
    }

    /// An observer's end, its node dropped: if the set stopped meanwhile, the files its
    /// node made in the set's world (the root in the temp directory, /dev/shm) are removed,
    /// as the supervisor removed its own. Whether it did.
    pub fn tidy_after(&self) -> bool {
        if self.running() {
            return false;
        }
        dualcam_runtime::cleanup::remove_deployment_files(&self.ipc);
        true
    }
}

/// Reads the run's `ipc.json`.
pub fn run_info(run: &RunArg) -> anyhow::Result<RunInfo> {
    let dir = run_dir(run.run.as_deref(), &run.runs)?;
    let path = dir.join("ipc.json");
    let v: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?,
    )
    .with_context(|| format!("{} is not JSON", path.display()))?;
    let field = |k: &str| {
        v[k].as_str()
            .map(str::to_string)
            .with_context(|| format!("{}: no {k}", path.display()))
    };
    Ok(RunInfo {
        ipc: IpcArgs {
            deployment: field("deployment")?,
            iox_root: Path::new(&field("iox_root")?).to_path_buf(),
            iox_prefix: field("iox_prefix")?,
        },
        supervisor_pid: v["supervisor_pid"]
            .as_u64()
            .and_then(|p| u32::try_from(p).ok()),
        workdir: v["workdir"].as_str().map(PathBuf::from),
        dir,
    })
}

fn ipc_of(run: &RunArg) -> anyhow::Result<IpcArgs> {
    Ok(run_info(run)?.ipc)
}

/// A short request (`op` on service `name`, or "" for the set), answered within 5 s.
pub fn ask(run: &RunArg, op: SupervisorOp, name: &str) -> anyhow::Result<SupervisorResponse> {
    let req = SupervisorRequest {
        op: op as u8,
        name: fixed_name(name),
        ..Default::default()
    };
    request(run, req, Duration::from_secs(5), |_| {})
}

/// Sends `req` and waits up to `timeout` for the final answer; progress answers (`more`)
/// go to `progress` as they come.
pub fn request(
    run: &RunArg,
    req: SupervisorRequest,
    timeout: Duration,
    progress: impl FnMut(&SupervisorResponse),
) -> anyhow::Result<SupervisorResponse> {
    ControlClient::open(&ipc_of(run)?)?.request(req, timeout, progress)
}

type Client =
    iceoryx2::port::client::Client<ipc::Service, SupervisorRequest, (), SupervisorResponse, ()>;

/// A client of the supervisor's control service, kept for many requests (`dualcam top`
/// asks twice a second: one node for all of them, not one each).
pub struct ControlClient {
    // the ports before the node they belong to
    client: Client,
    notifier: Option<iceoryx2::port::notifier::Notifier<ipc::Service>>,
    _node: Node<ipc::Service>,
}

impl ControlClient {
    /// Opens the control service of `ipc`'s supervisor.
    pub fn open(ipc: &IpcArgs) -> anyhow::Result<Self> {
        let node = NodeBuilder::new()
            .config(&ipc.config()?)
            .create::<ipc::Service>()
            .map_err(|e| anyhow::anyhow!("creating an iceoryx2 node: {e:?}"))?;
        let sname = names::service(&ipc.deployment, names::SUPERVISOR_CONTROL);
        let service_name = ServiceName::new(&sname).map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let service = node
            .service_builder(&service_name)
            .request_response::<SupervisorRequest, SupervisorResponse>()
            .open()
            .map_err(|e| anyhow::anyhow!("the supervisor's control service {sname} is not there ({e:?}): is dualcam up running?"))?;
        let client = service
            .client_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("creating a client: {e:?}"))?;
        // wakes the supervisor's WaitSet (without it the request is still polled within 20 ms)
        let notifier = node
            .service_builder(&service_name)
            .event()
            .open()
            .ok()
            .and_then(|e| e.notifier_builder().create().ok());
        Ok(Self {
            client,
            notifier,
            _node: node,
        })
    }

    /// Sends `req` and waits up to `timeout` for the final answer; progress answers
    /// (`more`) go to `progress` as they come.
    pub fn request(
        &self,
        req: SupervisorRequest,
        timeout: Duration,
        mut progress: impl FnMut(&SupervisorResponse),
    ) -> anyhow::Result<SupervisorResponse> {
        let pending = self
            .client
            .loan_uninit()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?
            .write_payload(req)
            .send()
            .map_err(|e| anyhow::anyhow!("sending the request: {e:?}"))?;
        if let Some(n) = &self.notifier {
            let _ = n.notify();
        }
        let start = Instant::now();
        loop {
            while let Ok(Some(r)) = pending.receive() {
                if r.more == 1 {
                    progress(&r);
                } else {
                    return Ok(*r);
                }
            }
            if start.elapsed() > timeout {
                bail!(
                    "the supervisor did not answer within {:.0} s",
                    timeout.as_secs_f64()
                );
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

/// Waits up to `timeout` for the run under `runs` whose supervisor is `pid` (its
/// `ipc.json` written and its control service open); `None` when it does not appear, or as
/// soon as `gone` says the supervisor will never write one.
pub fn wait_for_run_of(
    runs: &Path,
    pid: u32,
    timeout: Duration,
    gone: impl FnMut() -> bool,
) -> Option<RunInfo> {
    wait_for_new_run_of(runs, pid, &[], timeout, gone)
}

/// [`wait_for_run_of`], passing over the runs in `known` (earlier runs of the same
/// supervisor process, which also name `pid`).
pub fn wait_for_new_run_of(
    runs: &Path,
    pid: u32,
    known: &[PathBuf],
    timeout: Duration,
    mut gone: impl FnMut() -> bool,
) -> Option<RunInfo> {
    let start = Instant::now();
    let latest = RunArg {
        run: None,
        runs: runs.to_path_buf(),
    };
    loop {
        // the supervisor writes ipc.json before it opens its control service: the run is
        // there once both are
        if let Ok(info) = run_info(&latest)
            && info.supervisor_pid == Some(pid)
            && !known.contains(&info.dir)
            && ControlClient::open(&info.ipc).is_ok()
        {
            return Some(info);
        }
        if gone() || start.elapsed() > timeout {
            return None;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Asks the supervisor of `run` for its status every `every` until every service is up and
/// `also` holds of the answer; past `deadline`, an error: "the set was not `what`".
pub fn wait_for_set(
    run: &RunArg,
    deadline: Instant,
    every: Duration,
    what: &str,
    also: impl Fn(&SupervisorResponse) -> bool,
) -> anyhow::Result<()> {
    loop {
        let r = ask(run, SupervisorOp::Status, "")?;
        let n = (r.count as usize).min(r.services.len());
        if n > 0 && r.services[..n].iter().all(|s| s.state == 2) && also(&r) {
            return Ok(());
        }
        if Instant::now() > deadline {
            anyhow::bail!("the set was not {what}");
        }
        std::thread::sleep(every);
    }
}

/// The last line of a service's log that is a JSON object: its summary line (`Null` when
/// there is none).
pub fn last_json_line(log: &std::path::Path) -> serde_json::Value {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .lines()
        .rev()
        .filter(|l| l.starts_with('{'))
        .find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .unwrap_or_default()
}
