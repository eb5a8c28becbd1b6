//! Running a manifest (`dualcam up`): the driver of the [`Policy`].
//!
//! One loop blocks in an iceoryx2 WaitSet on the heartbeat listener, the control service's
//! event, the data streams it watches (poses, actuations, commands, the transmitter's status;
//! the 200 Hz truth is drained on every wake) and a 20 ms interval. Each wake makes one pass: every heartbeat goes to the
//! policy (or to a swap's new process), children are reaped (waitpid), control requests are
//! answered, a swap is advanced, the policy's clock ticks, and its actions are carried out.
//! There is no sleep in the loop.
//!
//! Each run has a directory `<runs>/<manifest>-<unix time>-<pid>/` holding the manifest as run,
//! `ipc.json` (deployment, iceoryx2 root and prefix, the supervisor's pid, for other `dualcam`
//! commands), `events.log` (JSON lines, see [`crate::events`]), `logs/<service>.log` (stdout
//! and stderr), `latency.hlog` (HdrHistogram interval log of every stage, from the
//! transmitter's actuations) and `summary.json`. The run's iceoryx2 world is its own (prefix
//! and root), so two runs never meet.
//!
//! When the supervisor itself dies (even by SIGKILL), its children follow: the controllers are
//! killed at once by the kernel (parent-death signal), the other services get SIGTERM, and the
//! transmitter, which sees its parent gone, flies its failsafe (hold, descend, cut) before it
//! exits. The next `dualcam up` on the same runs directory removes what such a run left.

use std::collections::BTreeMap;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::rc::Rc;
use std::time::{Duration, Instant};

use dualcam_ipc::{
    Actuation, BlobList, CameraId, ControlCommand, ControllerState, FcStatus, Frame, Heartbeat,
    HostRequest, HostStatus, PlantState, PoseEstimate, Promote, RoverState, TransmitterControl,
    TransmitterStatus, names,
};
use dualcam_runtime::child::ChildGuard;
use dualcam_runtime::latency::Percentiles;
use dualcam_runtime::{
    EventPublisher, EventSubscriber, Input, IpcArgs, Qos, open_publisher, open_subscriber,
};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use serde::Serialize;

use crate::control::{ControlServer, Swapping};
use crate::events::{Event, EventLog};
use crate::manifest::{Manifest, Service};
use crate::metrics::Metrics;
use crate::notify::Notifier;
use crate::policy::{Action, ExitInfo, Policy, ServicePlan, SpawnFailed};

/// How to run.
#[derive(Debug, Clone)]
pub struct UpOptions {
    /// Stop after this long (else at SIGINT/SIGTERM).
    pub duration: Option<Duration>,
    /// Parent of the run directories.
    pub runs: PathBuf,
    /// Working directory of the services (relative paths in their arguments).
    pub workdir: PathBuf,
    /// Print a status line each second and each event's line on stdout.
    pub status_lines: bool,
}

/// One service's record in the summary.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ServiceReport {
    pub name: String,
    /// Produced over every process of this service (across restarts).
    pub produced_total: u64,
    pub pid: u32,
    pub restarts: u32,
    pub hangs: u32,
    pub core_applied: i32,
    pub priority_applied: i32,
    pub cycles: u64,
    pub produced: u64,
    pub dropped: u64,
    /// Deadline misses while the set ran (not those of the way down, once upstream stopped).
    pub deadline_misses: u64,
    /// CPU time (user + system) of the service's last process, s, read before it was
    /// stopped, and as a share of one core over the run.
    pub cpu_s: f64,
    pub cpu_share: f64,
    /// The generation flying at the end (controllers), and swaps done and aborted.
    pub generation: u32,
    pub swaps: u32,
    pub swaps_aborted: u32,
    /// Warm standbys promoted in place of its process (each a failover, not a restart).
    pub promotions: u32,
    /// From its process's start to its first heartbeat, ms (the first start).
    pub ready_ms: Option<f64>,
}

/// What a run did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Summary {
    pub run_dir: PathBuf,
    pub seconds: f64,
    pub stopped_by: String,
    pub services: Vec<ServiceReport>,
    pub poses_compared: u64,
    pub tracking_error_cm_mean: f64,
    pub tracking_error_cm_max: f64,
    pub frames_dropped: u64,
    /// Camera triggers of the plant that a camera never turned into a frame (its process was
    /// down or restarting), summed over the cameras.
    pub frames_lost: u64,
    pub deadline_misses: u64,
    pub latency_us: BTreeMap<String, Percentiles>,
    pub failed: Option<String>,
    /// The CPU wake-up latency request of `[deployment] cpu_dma_latency_us`, if any.
    pub cpu_dma_latency: Option<crate::qos::QosReport>,
    /// Every swap's outcome, in order.
    pub swaps: Vec<SwapOutcome>,
    /// Why the vehicle went down while the set ran (its last fall), if it did.
    pub vehicle_down: Option<String>,
    /// The flight controller's firmware rebooted in flight this many times.
    pub firmware_reboots: u32,
    /// From the supervisor's start until every service was up, ms.
    pub set_ready_ms: Option<f64>,
}

/// One swap, for the summary.
#[derive(Debug, Clone, Default, Serialize)]
pub struct SwapOutcome {
    pub service: String,
    pub done: bool,
    pub message: String,
    pub old_generation: u32,
    pub new_generation: u32,
    pub switch_seq: u64,
    pub shadow_compared: u32,
    pub divergence: [f64; 4],
    pub switch_jump: [f64; 4],
    pub total_ms: f32,
    /// Switched, then switched back on probation (the flight envelope was left).
    pub rolled_back: bool,
    /// The new generation's worst tilt (deg) and distance from its set-point (m) on its
    /// probation, as the poses gave them (none without a probation).
    pub probation_worst_tilt_deg: Option<f64>,
    pub probation_worst_error_m: Option<f64>,
}

/// The signal the kernel sends a service when the supervisor dies: controllers are killed at
/// once (nothing may keep commanding the vehicle unsupervised), the transmitter gets none (it
/// sees its parent gone and flies its failsafe first), the rest are asked to end.
pub fn parent_death_signal(svc: &Service) -> Option<i32> {
    if svc.runs("dualcam-controller") {
        Some(libc::SIGKILL)
    } else if svc.runs("dualcam-transmitter") {
        None
    } else {
        Some(libc::SIGTERM)
    }
}

/// A service's arguments with `{run}` replaced by the run's directory (where the services
/// of one run meet on a path: the simulated head's pty link, say).
pub fn expand_args(args: &[String], run_dir: &Path) -> Vec<String> {
    let dir = run_dir.to_string_lossy();
    args.iter().map(|a| a.replace("{run}", &dir)).collect()
}

/// Starts one process of `svc`, its output appended to `logs/<name>.log`.
pub(crate) fn spawn(
    svc: &Service,
    ipc: &IpcArgs,
    workdir: &Path,
    logs: &Path,
) -> std::io::Result<ChildGuard> {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(logs.join(format!("{}.log", svc.spec.name)))?;
    let mut cmd = svc.command();
    cmd.args(ipc.to_args());
    // where a service finds dualcam's own binaries (a Python controller checks its mission
    // with `dualcam mission`)
    if let Some(d) = crate::manifest::binary_dir() {
        cmd.env("DUALCAM_BIN_DIR", d);
    }
    if let Some(c) = svc.spec.core {
        cmd.args(["--core", &c.to_string()]);
    }
    if let Some(p) = svc.spec.priority {
        cmd.args(["--priority", &p.to_string()]);
    }
    let supervisor = std::process::id();
    // systemd's socket and watchdog are the supervisor's alone
    let run_dir = logs.parent().unwrap_or(logs);
    cmd.args(expand_args(&svc.spec.args, run_dir))
        .current_dir(workdir)
        .env(
            dualcam_runtime::supervision::SUPERVISOR_PID_ENV,
            supervisor.to_string(),
        )
        // the run's directory (the recorder writes its file there)
        .env(dualcam_runtime::RUN_DIR_ENV, logs.parent().unwrap_or(logs))
        .env_remove("NOTIFY_SOCKET")
        .env_remove("WATCHDOG_USEC")
        .env_remove("WATCHDOG_PID")
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log);
    let death = parent_death_signal(svc);
    // SAFETY: the closure runs in the forked child before exec and calls only prctl,
    // close_range/fcntl and getppid, which are async-signal-safe.
    unsafe {
        cmd.pre_exec(move || {
            if let Some(sig) = death
                && libc::prctl(libc::PR_SET_PDEATHSIG, sig as libc::c_ulong) != 0
            {
                return Err(std::io::Error::last_os_error());
            }
            // the service inherits its stdio, none of the supervisor's iceoryx2 files
            dualcam_runtime::child::cloexec_inherited();
            // the supervisor died between fork and prctl: the signal will never come
            if libc::getppid() as u32 != supervisor {
                return Err(std::io::Error::other(
                    "the supervisor died during the start",
                ));
            }
            Ok(())
        });
    }
    cmd.env(
        dualcam_runtime::supervision::SPAWNED_ENV,
        dualcam_runtime::now_ns().to_string(),
    );
    ChildGuard::spawn(&svc.spec.name, &mut cmd)
}

/// A restarted transmitter's arguments: its own, with the state its predecessor last
/// reported (the active generation, arming, and whether the vehicle was in flight, so that
/// its watchdog engages at once) replacing any earlier resume flags.
pub fn resume_args(args: &[String], st: &TransmitterStatus) -> Vec<String> {
    let flying = st.phase >= dualcam_ipc::TransmitterPhase::Forwarding as u8;
    let set = [
        (
            "--active-generation",
            st.active_generation.max(1).to_string(),
        ),
        ("--resume-armed", (st.armed == 1).to_string()),
    ];
    let mut out = crate::swap::successor_args(args, &set);
    // a bare flag: dropped from the old arguments, added again when still true
    out.retain(|a| a != "--resume-flying");
    if flying && st.armed == 1 {
        out.push("--resume-flying".into());
    }
    out
}

/// The ports the supervisor watches.
pub(crate) struct Ports {
    pub beats: EventSubscriber<Heartbeat>,
    pub truth: EventSubscriber<PlantState>,
    /// The robot carrying the ground camera (a marsupial set): its truth puts the plant's
    /// in the robot's frame, where the poses are.
    pub rover: EventSubscriber<RoverState>,
    pub poses: EventSubscriber<PoseEstimate>,
    pub acts: EventSubscriber<Actuation>,
    pub commands: EventSubscriber<ControlCommand>,
    pub tx_control: EventPublisher<TransmitterControl>,
    pub tx_status: EventSubscriber<TransmitterStatus>,
    /// Opens a promoted standby's gate.
    pub promote: EventPublisher<Promote>,
    /// The controllers' states (a probation's set-point).
    pub controller_state: EventSubscriber<ControllerState>,
    /// The flight controller's firmware, as read back (a set with one).
    pub fc_status: EventSubscriber<FcStatus>,
    /// What the stall detector watches besides poses and commands (only when a stage has a
    /// standby): each camera's frames and blob lists.
    pub frames: Vec<(CameraId, EventSubscriber<Frame>)>,
    pub blobs: Vec<(CameraId, EventSubscriber<BlobList>)>,
}

/// A split set's link to the other hosts' supervisors (through the bridges).
pub(crate) struct RemoteLink {
    pub view: crate::remote::Remote,
    pub status_out: EventPublisher<HostStatus>,
    pub status_in: EventSubscriber<HostStatus>,
    pub requests_out: EventPublisher<HostRequest>,
    pub requests_in: EventSubscriber<HostRequest>,
    pub next_publish: Instant,
}

/// How often a split set's supervisor publishes its table.
const HOST_STATUS_PERIOD: Duration = Duration::from_millis(250);
/// Another host is unreachable after this long without its table.
const HOST_STALE_AFTER: Duration = Duration::from_millis(1500);

/// Everything one run holds.
pub(crate) struct Supervisor<'a> {
    pub m: &'a Manifest,
    pub opt: &'a UpOptions,
    pub ipc: &'a IpcArgs,
    pub logs: PathBuf,
    pub events: EventLog,
    pub node: Node<ipc::Service>,
    pub ports: Rc<Ports>,
    /// For one host's part of a split set.
    pub remote: Option<RemoteLink>,
    pub control: Rc<ControlServer>,
    pub policy: Policy,
    /// Each service's current process.
    pub children: Vec<Option<ChildGuard>>,
    /// Each service's warm standby process.
    pub standbys: Vec<Option<ChildGuard>>,
    /// A controller's promotion the transmitter has not acknowledged yet.
    pub failover: Option<crate::failover::Failover>,
    /// The newest command seq seen of each generation (a standby's lag, a failover's frame).
    pub newest_cmd: BTreeMap<u32, u64>,
    /// Promotions sent on `supervisor/promote`.
    pub promotions_sent: u32,
    /// Stalled stages (those with a standby).
    pub stall: crate::stall::StallDetector,
    /// The swap on probation, if any.
    pub probation: Option<crate::probation::Probation>,
    /// What happened to the vehicle.
    pub vehicle: crate::vehicle::VehicleWatch,
    /// Each service as it runs now (a swap changes a controller's arguments and binary).
    pub services: Vec<Service>,
    pub swapping: Option<Swapping>,
    /// Processes that are no longer services, each with when it gets SIGKILL.
    pub retiring: Vec<(ChildGuard, Instant)>,
    pub swaps: Vec<SwapOutcome>,
    pub tx_last: Option<TransmitterStatus>,
    pub metrics: Metrics,
    pub notifier: Notifier,
    pub start: Instant,
    /// Set when the loop must end: `signal`, `dualcam stop`, `duration`.
    pub stop_reason: Option<String>,
}

/// The stage of the loop a service is, for the stall detector (controllers, the estimator,
/// the trackers).
fn stage_of(s: &Service) -> Option<crate::stall::Stage> {
    use crate::stall::Stage;
    if s.runs("dualcam-controller") {
        Some(Stage::Controller)
    } else if s.runs("dualcam-estimator") {
        Some(Stage::Estimator)
    } else if s.runs("dualcam-tracker") {
        let camera = crate::manifest::expected_instance("dualcam-tracker", &s.spec.args)?;
        match camera.strip_prefix("tracker@")? {
            "ground" => Some(Stage::Tracker(CameraId::Ground)),
            "onboard" => Some(Stage::Tracker(CameraId::Onboard)),
            _ => None,
        }
    } else {
        None
    }
}

/// Makes a child's exit interrupt the loop's wait, so that it is reaped (and a standby
/// promoted) at once rather than at the next interval: SIGCHLD gets a handler that does
/// nothing, without `SA_RESTART` (the default disposition ignores the signal and wakes no
/// one); `SA_NOCLDSTOP`, so a stopped child (SIGSTOP) is caught by its heartbeat instead.
fn wake_on_child_exit() -> std::io::Result<()> {
    extern "C" fn nothing(_: libc::c_int) {}
    // SAFETY: a zeroed sigaction is a valid value; the handler is async-signal-safe (it
    // does nothing) and lives for the whole process.
    unsafe {
        let mut sa: libc::sigaction = std::mem::zeroed();
        sa.sa_sigaction = nothing as extern "C" fn(libc::c_int) as libc::sighandler_t;
        sa.sa_flags = libc::SA_NOCLDSTOP;
        libc::sigemptyset(&mut sa.sa_mask);
        if libc::sigaction(libc::SIGCHLD, &sa, std::ptr::null_mut()) != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

/// The loop's interval: control requests, reaping and the policy's clock.
const INTERVAL: Duration = Duration::from_millis(20);

/// Runs the manifest until `duration`, SIGINT/SIGTERM, `dualcam stop`, or a service
/// exhausting its restarts.
pub fn up(m: &Manifest, opt: &UpOptions) -> anyhow::Result<Summary> {
    if m.host.is_none() && !m.hosts().is_empty() {
        // the whole of a split set on one machine would run every host's part here
        let e = m
            .clone()
            .part(None)
            .expect_err("a split set without a host");
        anyhow::bail!("{e}");
    }
    let mut stem = m
        .path
        .file_stem()
        .map_or("run".into(), |s| s.to_string_lossy().into_owned());
    if let Some(h) = &m.host {
        stem = format!("{stem}-{h}");
    }
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default()
        .as_secs();
    std::fs::create_dir_all(&opt.runs)
        .map_err(|e| anyhow::anyhow!("creating the runs directory {}: {e}", opt.runs.display()))?;
    let cleaned = crate::stale::clean_stale_runs(&opt.runs);
    let run_dir = opt
        .runs
        .join(format!("{stem}-{stamp}-{}", std::process::id()));
    // the run's files are its owner's alone
    dualcam_runtime::cleanup::create_private_dir(&run_dir)
        .map_err(|e| anyhow::anyhow!("creating run directory {}: {e}", run_dir.display()))?;
    let logs = run_dir.join("logs");
    std::fs::create_dir(&logs)
        .map_err(|e| anyhow::anyhow!("creating run directory {}: {e}", logs.display()))?;
    std::fs::write(run_dir.join("manifest.toml"), &m.text)?;
    let ipc = private_world(&m.deployment.name)?;
    std::fs::write(
        run_dir.join("ipc.json"),
        serde_json::json!({
            "deployment": ipc.deployment,
            "iox_root": ipc.root_path(),
            "iox_prefix": ipc.prefix(),
            "supervisor_pid": std::process::id(),
            // where the manifest's relative paths resolve (`dualcam topic` asks the binaries
            // for their ports from there)
            "workdir": opt.workdir,
        })
        .to_string(),
    )?;
    // the set's iceoryx2 configuration where iceoryx2's own tools look for one (`config/`
    // of the directory they run in): `cd <run> && iox2 service list` lists the set
    write_iceoryx2_config(&run_dir, &ipc)?;
    let _ = std::fs::write(
        opt.runs.join("latest"),
        run_dir.to_string_lossy().as_bytes(),
    );
    // appended to (O_APPEND), one write a line: the recorder's ring lists its files here too
    let mut events = EventLog::new(
        std::fs::File::options()
            .create(true)
            .append(true)
            .open(run_dir.join("events.log"))?,
        opt.status_lines,
    );
    for e in cleaned {
        events.log(&e);
    }
    let (qos_guard, qos) = match m.deployment.cpu_dma_latency_us {
        Some(us) => {
            let (g, r) = crate::qos::hold(&crate::qos::device(), us);
            events.log(&Event::CpuLatency {
                requested_us: us,
                held: r.error.is_none(),
                effective_us: r.effective_us,
                error: r.error.clone(),
            });
            (g, Some(r))
        }
        None => (None, None),
    };
    let result = Supervisor::new(m, opt, &ipc, &run_dir, logs, events).and_then(Supervisor::run);
    drop(qos_guard);
    dualcam_runtime::cleanup::remove_deployment_files(&ipc);
    let mut summary = result?;
    summary.run_dir = run_dir.clone();
    summary.cpu_dma_latency = qos;
    std::fs::write(
        run_dir.join("summary.json"),
        serde_json::to_string_pretty(&summary)?,
    )?;
    Ok(summary)
}

/// The run's own iceoryx2 world: a new private root (mode 0700, an unpredictable name under
/// the temp directory, never an existing path) and a prefix with a random tag, checked to
/// match no /dev/shm file yet, so no other user of the machine can prepare or pre-empt it.
/// Writes `<run>/config/iceoryx2.toml`: the iceoryx2 configuration of the run's world.
fn write_iceoryx2_config(run_dir: &std::path::Path, ipc: &IpcArgs) -> anyhow::Result<()> {
    let config = ipc.config()?;
    let text = toml::to_string(&config)
        .map_err(|e| anyhow::anyhow!("writing the iceoryx2 configuration as TOML: {e}"))?;
    let dir = run_dir.join("config");
    std::fs::create_dir(&dir).map_err(|e| anyhow::anyhow!("creating {}: {e}", dir.display()))?;
    let path = dir.join("iceoryx2.toml");
    std::fs::write(&path, text).map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
    Ok(())
}

/// How much of the deployment's name goes into the run's iceoryx2 prefix.
const PREFIX_NAME_CHARS: usize = 8;

fn private_world(deployment: &str) -> anyhow::Result<IpcArgs> {
    private_world_tagged(deployment, dualcam_runtime::cleanup::random_u64() as u32)
}

/// [`private_world`] with the prefix's random tag given (tests).
fn private_world_tagged(deployment: &str, tag: u32) -> anyhow::Result<IpcArgs> {
    let root = dualcam_runtime::cleanup::new_private_dir(&std::env::temp_dir(), "dualcam-up-")
        .map_err(|e| {
            anyhow::anyhow!(
                "creating a private iceoryx2 root under {}: {e}",
                std::env::temp_dir().display()
            )
        })?;
    // the deployment's first characters only: iceoryx2 puts the prefix in the path of each
    // event's socket, and a long prefix overflowed it (a 40-character prefix, from an
    // 18-character deployment name, failed with ResourceCreationFailed)
    let short: String = deployment.chars().take(PREFIX_NAME_CHARS).collect();
    let mut ipc = IpcArgs::isolated(
        &format!("{short}{}x{tag:08x}", std::process::id()),
        root.clone(),
    );
    ipc.deployment = deployment.to_string();
    let taken = dualcam_runtime::cleanup::shm_files(ipc.prefix());
    if !taken.is_empty() {
        let _ = std::fs::remove_dir(&root);
        anyhow::bail!(
            "/dev/shm already holds {taken:?}, which this run's iceoryx2 names would use: \
             another process prepared them; remove them (and find out who made them), then start again"
        );
    }
    Ok(ipc)
}

impl<'a> Supervisor<'a> {
    fn new(
        m: &'a Manifest,
        opt: &'a UpOptions,
        ipc: &'a IpcArgs,
        run_dir: &Path,
        logs: PathBuf,
        mut events: EventLog,
    ) -> anyhow::Result<Self> {
        let node = NodeBuilder::new()
            .name(&NodeName::new("supervisor").map_err(|e| anyhow::anyhow!("{e:?}"))?)
            .config(&ipc.config()?)
            .create::<ipc::Service>()
            .map_err(|e| anyhow::anyhow!("creating the supervisor's iceoryx2 node: {e:?}"))?;
        // the first wait installs iceoryx2's SIGINT/SIGTERM handling
        let _ = node.wait(Duration::ZERO);
        for f in dualcam_runtime::cleanup::restrict_to_owner(ipc.prefix()) {
            events.log(&Event::Warning {
                message: format!("cannot make {f} owner-only"),
            });
        }
        let d = &ipc.deployment;
        let ports = Ports {
            beats: open_subscriber(&node, d, names::HEARTBEAT, Qos::HEARTBEAT, None)?,
            truth: open_subscriber(&node, d, names::PLANT, Qos::STREAM, None)?,
            rover: open_subscriber(&node, d, names::ROVER, Qos::STREAM, None)?,
            poses: open_subscriber(&node, d, names::POSE, Qos::STREAM, None)?,
            acts: open_subscriber(&node, d, names::TRANSMITTED, Qos::STREAM, None)?,
            commands: open_subscriber(&node, d, names::COMMAND, Qos::MULTI, None)?,
            tx_control: open_publisher(&node, d, names::TRANSMITTER_CONTROL, Qos::MULTI)?,
            tx_status: open_subscriber(&node, d, names::TRANSMITTER_STATUS, Qos::LATEST, None)?,
            promote: open_publisher(&node, d, names::SUPERVISOR_PROMOTE, Qos::MULTI)?,
            frames: Vec::new(),
            blobs: Vec::new(),
            fc_status: open_subscriber(&node, d, names::FC_STATUS, Qos::LATEST, None)?,
            controller_state: open_subscriber(
                &node,
                d,
                names::CONTROLLER_STATE,
                Qos::LATEST,
                None,
            )?,
        };
        let stall = crate::stall::StallDetector::new(
            m.services
                .iter()
                .enumerate()
                .filter(|(_, s)| s.spec.standby > 0)
                .filter_map(|(i, s)| Some((i, stage_of(s)?))),
        );
        let mut ports = ports;
        if !stall.is_empty() {
            for c in [CameraId::Ground, CameraId::Onboard] {
                ports.frames.push((
                    c,
                    open_subscriber(&node, d, names::frames(c), Qos::FRAMES, None)?,
                ));
                ports.blobs.push((
                    c,
                    open_subscriber(&node, d, names::blobs(c), Qos::STREAM, None)?,
                ));
            }
        }
        let remote = match &m.host {
            Some(h) => Some(RemoteLink {
                view: crate::remote::Remote::new(h, &m.remote, HOST_STALE_AFTER),
                status_out: open_publisher(&node, d, names::SUPERVISOR_STATUS, Qos::MULTI)?,
                status_in: open_subscriber(&node, d, names::SUPERVISOR_STATUS, Qos::MULTI, None)?,
                requests_out: open_publisher(&node, d, names::SUPERVISOR_REMOTE, Qos::MULTI)?,
                requests_in: open_subscriber(&node, d, names::SUPERVISOR_REMOTE, Qos::MULTI, None)?,
                next_publish: Instant::now(),
            }),
            None => None,
        };
        let control = ControlServer::open(&node, d)?;
        let mut metrics = Metrics::new(
            m.services.len(),
            &run_dir.join("latency.hlog"),
            &format!("dualcam up {}", m.path.display()),
        )?;
        if m.services.iter().any(|s| s.runs("dualcam-robot")) {
            metrics.expect_robot();
        }
        let now = Instant::now();
        let policy = Policy::new(
            ServicePlan::of(m),
            Duration::from_millis(m.deployment.ready_timeout_ms),
            Duration::from_millis(m.deployment.shutdown_timeout_ms),
            now,
        );
        let n = m.services.len();
        Ok(Self {
            m,
            opt,
            ipc,
            logs,
            events,
            node,
            ports: Rc::new(ports),
            remote,
            control: Rc::new(control),
            policy,
            children: (0..n).map(|_| None).collect(),
            standbys: (0..n).map(|_| None).collect(),
            failover: None,
            newest_cmd: BTreeMap::new(),
            promotions_sent: 0,
            stall,
            probation: None,
            vehicle: Default::default(),
            services: m.services.clone(),
            swapping: None,
            retiring: Vec::new(),
            swaps: Vec::new(),
            tx_last: None,
            metrics,
            notifier: Notifier::from_env(),
            start: now,
            stop_reason: None,
        })
    }

    fn terminated(&self) -> bool {
        matches!(
            self.node.wait(Duration::ZERO),
            Err(iceoryx2::node::NodeWaitFailure::TerminationRequest)
        )
    }

    /// The loop: wait, pass, until something ends the run; then the way down.
    fn run(mut self) -> anyhow::Result<Summary> {
        if let Err(e) = wake_on_child_exit() {
            self.events.log(&Event::Warning {
                message: format!(
                    "a child's exit will be seen at the next interval ({} ms), not at once: SIGCHLD's handler was refused ({e})",
                    INTERVAL.as_millis()
                ),
            });
        }
        if let Some(m) = self.notifier.describe() {
            self.events.log(&Event::Systemd { message: m });
        }
        // the WaitSet borrows the listeners for the whole loop: through clones of the Rcs,
        // so that the pass may borrow the supervisor mutably
        let (ports, control) = (Rc::clone(&self.ports), Rc::clone(&self.control));
        let waitset = WaitSetBuilder::new()
            .create::<ipc::Service>()
            .map_err(|e| anyhow::anyhow!("creating the supervisor's WaitSet: {e:?}"))?;
        // the truth (200 Hz) does not wake the loop: it is drained on every wake, which
        // comes at least every interval
        let listeners = [
            ports.beats.listener(),
            ports.poses.listener(),
            ports.acts.listener(),
            ports.commands.listener(),
            ports.tx_status.listener(),
            control.listener(),
        ];
        let mut guards = Vec::with_capacity(listeners.len() + 1);
        for l in listeners {
            guards.push(
                waitset
                    .attach_notification(l)
                    .map_err(|e| anyhow::anyhow!("attaching a listener to the WaitSet: {e:?}"))?,
            );
        }
        // a guard of its own: its lifetime is not the listeners'
        let interval = waitset
            .attach_interval(INTERVAL)
            .map_err(|e| anyhow::anyhow!("attaching the interval to the WaitSet: {e:?}"))?;
        let mut next_second = self.start + Duration::from_secs(1);
        self.pass(&mut next_second);
        while self.stop_reason.is_none() && self.policy.failed().is_none() {
            let result = waitset
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, INTERVAL);
            // the notifications are consumed whatever woke the loop, so it never spins
            for l in listeners {
                let _ = l.try_wait(|_| {});
            }
            match result {
                Ok(WaitSetRunResult::TerminationRequest) => {
                    self.stop_reason = Some("signal".into());
                }
                Ok(WaitSetRunResult::Interrupt) if self.terminated() => {
                    self.stop_reason = Some("signal".into());
                }
                Ok(_) => {}
                Err(e) => {
                    self.stop_reason = Some("failure".into());
                    self.events.log(&Event::Warning {
                        message: format!("the supervisor's WaitSet failed ({e:?}); stopping"),
                    });
                }
            }
            self.pass(&mut next_second);
            if self.opt.duration.is_some_and(|d| self.start.elapsed() >= d)
                && self.stop_reason.is_none()
            {
                self.stop_reason = Some("duration".into());
            }
            if let Some(done) = self.policy.completed()
                && self.stop_reason.is_none()
            {
                self.stop_reason = Some(format!("{done} completed"));
            }
        }
        drop(interval);
        drop(guards);
        drop(waitset);
        Ok(self.shut_down())
    }

    /// One pass: heartbeats, data, exits, requests, the swap, the policy's clock.
    fn pass(&mut self, next_second: &mut Instant) {
        let now = Instant::now();
        self.take_beats(now);
        let newest = &mut self.newest_cmd;
        let stall = &mut self.stall;
        let active = self.policy.flying_generations();
        let mut note = |c: &ControlCommand| {
            let n = newest.entry(c.generation).or_insert(0);
            *n = (*n).max(c.trace.seq);
            if active.contains(&c.generation) {
                stall.on_command(c.trace.seq);
            }
        };
        if let Some(sw) = self.swapping.as_mut() {
            self.ports.commands.drain(|c| {
                note(c);
                sw.swap.on_command(c);
            });
        } else {
            self.ports.commands.drain(note);
        }
        let mut happened = Vec::new();
        if let Some(st) = self.ports.tx_status.latest() {
            self.tx_last = Some(st);
            happened.extend(self.vehicle.on_transmitter(&st));
        }
        let vehicle = &mut self.vehicle;
        self.ports
            .fc_status
            .drain(|st| happened.extend(vehicle.on_fc(st)));
        self.advance_failover(now);
        self.note_standby_lag();
        let metrics = &mut self.metrics;
        let vehicle = &mut self.vehicle;
        self.ports.rover.drain(|r| metrics.on_rover(r));
        let missing = metrics.robot_missing();
        self.ports.truth.drain(|s| {
            metrics.on_plant_time(s.sim_time_ns);
            // on a robot: the truth as the robot's cameras see it, in R
            if let Some(s) = metrics.seen(s) {
                metrics.on_truth(&s);
                happened.extend(vehicle.on_truth(&s));
            }
        });
        if !missing && metrics.robot_missing() {
            self.events.log(&Event::Warning {
                message: "the set runs a robot (dualcam-robot), but it has published no state through 2 s of the plant's time: the poses are compared with the truth in W, not in the robot's frame (see the robot's log)".into(),
            });
        }
        for h in happened {
            self.events.log(&match h {
                crate::vehicle::Happened::Down { cause } => Event::VehicleDown { cause },
                crate::vehicle::Happened::FirmwareRebooted { detail } => {
                    Event::FirmwareRebooted { detail }
                }
            });
        }
        let stall = &mut self.stall;
        let probation = &mut self.probation;
        let vehicle = &mut self.vehicle;
        self.ports.controller_state.drain(|st| {
            if let Some(pr) = probation.as_mut() {
                pr.on_state(st);
            }
            if active.contains(&st.generation) {
                vehicle.on_controller(st.mode);
            }
        });
        self.ports.poses.drain(|p| {
            metrics.on_pose(p);
            stall.on_pose(p.trace.seq, p.valid == 1);
            if let Some(pr) = probation.as_mut() {
                pr.on_pose(p);
            }
        });
        for (c, sub) in &self.ports.frames {
            sub.drain(|f| stall.on_frame(*c, f.trace.seq));
        }
        for (c, sub) in &self.ports.blobs {
            sub.drain(|b| stall.on_blobs(*c, b.trace.seq));
        }
        for (i, behind) in self.stall.stalled() {
            self.policy.on_stalled(i, behind, now);
        }
        self.ports.acts.drain(|a| metrics.on_actuation(a));
        self.advance_probation(now);
        self.reap(now);
        self.reap_retired(now);
        self.remote_pass(now);
        self.serve_requests(now);
        self.advance_swap();
        self.policy.tick(now);
        self.execute(now);
        self.notifier.keep_alive(now);
        if now >= *next_second {
            *next_second += Duration::from_secs(1);
            if *next_second < now {
                *next_second = now + Duration::from_secs(1);
            }
            if let Some(line) = self.metrics.second(
                &self.policy.slots,
                now,
                self.start.elapsed().as_secs_f64(),
                self.opt.status_lines,
            ) {
                crate::events::console(&line);
            }
        }
    }

    /// A split set: the other hosts' tables in, their requests carried out, this host's
    /// table out.
    fn remote_pass(&mut self, now: Instant) {
        let Some(r) = self.remote.as_mut() else {
            return;
        };
        let mut changes = Vec::new();
        let view = &mut r.view;
        r.status_in
            .drain(|st| changes.extend(view.on_status(st, now)));
        changes.extend(view.poll(now));
        let mut asked = Vec::new();
        r.requests_in.drain(|q| {
            if let Some(name) = crate::remote::accepts(view.me(), q) {
                asked.push((name, dualcam_ipc::name_str(&q.from), q.id));
            }
        });
        if now >= r.next_publish {
            r.next_publish = now + HOST_STATUS_PERIOD;
            let rows = self.metrics.rows(&self.policy.slots);
            let st = r
                .view
                .own_status(std::process::id(), &rows, dualcam_runtime::now_ns());
            let _ = r.status_out.send_copy(st);
        }
        for c in changes {
            self.events.log(&Event::RemoteHost {
                host: c.host,
                reachable: c.reachable,
            });
        }
        for (service, from, id) in asked {
            let (ok, message) = match self.policy.find(&service) {
                Some(i) => match self.policy.request_restart(i, now) {
                    Ok(m) => (true, m),
                    Err(e) => (false, e.to_string()),
                },
                None => (false, format!("no service {service:?} on this host")),
            };
            self.events.log(&Event::RemoteRequest {
                from,
                service,
                id,
                ok,
                message,
            });
        }
    }

    /// Every waiting heartbeat to its service (in any phase) or to a swap's new process.
    pub(crate) fn take_beats(&mut self, now: Instant) {
        let (policy, swapping) = (&mut self.policy, &mut self.swapping);
        self.ports.beats.drain(|hb| {
            if !policy.on_beat(hb, now)
                && let Some(sw) = swapping.as_mut()
                && sw.swap.pid() == hb.pid
            {
                sw.swap.on_beat(hb);
            }
        });
    }

    /// Reaps every child that has ended (standbys first: a promotion needs a live one).
    fn reap(&mut self, now: Instant) {
        for i in 0..self.standbys.len() {
            let Some(status) = self.standbys[i].as_mut().and_then(ChildGuard::try_wait) else {
                continue;
            };
            self.standbys[i] = None;
            self.policy.on_standby_exit(i, &ExitInfo::of(&status), now);
        }
        for i in 0..self.children.len() {
            let Some(status) = self.children[i].as_mut().and_then(ChildGuard::try_wait) else {
                continue;
            };
            self.children[i] = None;
            if self.on_probation(i) {
                // the new generation died on probation: the old one, warm, flies again
                self.roll_back(&format!("generation exited ({status})"), now);
                continue;
            }
            self.policy.on_exit(i, &ExitInfo::of(&status), now);
        }
        self.execute(now);
    }

    /// Carries out the policy's actions (and those they lead to).
    pub(crate) fn execute(&mut self, now: Instant) {
        loop {
            let actions = self.policy.take_actions();
            if actions.is_empty() {
                return;
            }
            for a in actions {
                match a {
                    Action::Spawn { service, reason } => {
                        if reason.is_some() {
                            // the dead process's iceoryx2 resources go before its successor
                            let cleaned = self.node.try_cleanup_dead_nodes();
                            if cleaned.cleanups > 0 {
                                self.events.log(&Event::CleanedDeadNodes {
                                    count: cleaned.cleanups,
                                });
                            }
                        }
                        let mut svc = self.services[service].clone();
                        if reason.is_some()
                            && svc.runs("dualcam-transmitter")
                            && let Some(st) = &self.tx_last
                        {
                            // the flight goes on: the generation, arming and the watchdog
                            svc.spec.args = resume_args(&svc.spec.args, st);
                        }
                        let result = spawn(&svc, self.ipc, &self.opt.workdir, &self.logs);
                        let r = match result {
                            Ok(c) => {
                                let pid = c.pid();
                                self.children[service] = Some(c);
                                Ok(pid)
                            }
                            Err(e) => Err(SpawnFailed {
                                program: svc.program(),
                                reason: e,
                            }),
                        };
                        self.policy.on_spawned(service, r, reason, now);
                    }
                    Action::Signal {
                        service,
                        pid,
                        signal,
                    } => {
                        for c in [&self.children[service], &self.standbys[service]]
                            .into_iter()
                            .flatten()
                        {
                            if c.pid() == pid {
                                c.signal(signal);
                            }
                        }
                    }
                    Action::Log(e) => self.events.log(&e),
                    Action::SetReady => {
                        if let Some(m) = self.notifier.ready(self.policy.slots.len()) {
                            self.events.log(&Event::Systemd { message: m });
                        }
                    }
                    Action::AbortSwap { service, why } => {
                        if let Some(sw) = self.swapping.as_mut()
                            && sw.service == service
                        {
                            sw.swap.old_exited(&why);
                        }
                    }
                    Action::SpawnStandby {
                        service,
                        generation,
                    } => {
                        let r = self.spawn_standby(service, generation);
                        self.policy.on_standby_spawned(service, r, now);
                    }
                    Action::Promote {
                        service,
                        pid,
                        generation,
                    } => self.carry_out_promotion(service, pid, generation, now),
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn run_in_args_becomes_the_run_directory() {
        let args = [
            "--head-sim".to_string(),
            "{run}/evi-d30".into(),
            "plain".into(),
        ];
        assert_eq!(
            expand_args(&args, Path::new("/tmp/r 1")),
            ["--head-sim", "/tmp/r 1/evi-d30", "plain"]
        );
    }

    use super::*;

    #[test]
    fn a_restarted_transmitter_resumes_the_generation_arming_and_the_flight() {
        let st = TransmitterStatus {
            active_generation: 3,
            armed: 1,
            phase: dualcam_ipc::TransmitterPhase::Forwarding as u8,
            ..Default::default()
        };
        let base: Vec<String> = ["--config", "tx.toml"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let a = resume_args(&base, &st);
        assert_eq!(
            a,
            [
                "--config",
                "tx.toml",
                "--active-generation",
                "3",
                "--resume-armed",
                "true",
                "--resume-flying"
            ]
        );
        // restarted again, now disarmed on the ground: no flags pile up
        let st = TransmitterStatus {
            active_generation: 3,
            armed: 0,
            phase: 0,
            ..Default::default()
        };
        let b = resume_args(&a, &st);
        assert_eq!(
            b,
            [
                "--config",
                "tx.toml",
                "--active-generation",
                "3",
                "--resume-armed",
                "false"
            ]
        );
    }

    #[test]
    fn a_run_world_is_private_unpredictable_and_refused_when_its_names_are_taken() {
        use std::os::unix::fs::PermissionsExt;
        let a = private_world("t").unwrap();
        let b = private_world("t").unwrap();
        assert_ne!(a.prefix(), b.prefix(), "the prefix carries a random tag");
        assert_ne!(a.iox_root, b.iox_root);
        for w in [&a, &b] {
            let mode = std::fs::metadata(&w.iox_root).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o700);
            dualcam_runtime::cleanup::remove_deployment_files(w);
        }
        // another process prepared a file under the names this run would use (the
        // global management segment's, say): the run refuses at once, and says why
        let tag = 0x5eed_0001;
        let probe = private_world_tagged("t", tag).unwrap();
        let planted = format!("/dev/shm/{}global_mgmt", probe.prefix());
        dualcam_runtime::cleanup::remove_deployment_files(&probe);
        std::fs::write(&planted, b"").unwrap();
        std::fs::set_permissions(&planted, std::fs::Permissions::from_mode(0o666)).unwrap();
        let e = private_world_tagged("t", tag).unwrap_err().to_string();
        let _ = std::fs::remove_file(&planted);
        assert!(e.contains("another process prepared them"), "{e}");
    }

    /// A long deployment name still gives a world whose event services open (its whole name
    /// in the prefix overflowed the path of the listener's socket).
    #[test]
    fn a_long_deployment_name_still_opens_its_event_services() {
        let name = "a-deployment-with-a-long-name-30";
        let w = private_world(name).unwrap();
        assert!(w.prefix().len() <= 32, "{}", w.prefix());
        assert_eq!(w.deployment, name);
        {
            let node = NodeBuilder::new()
                .config(&w.config().unwrap())
                .create::<ipc::Service>()
                .unwrap();
            let beats = open_subscriber::<dualcam_ipc::Heartbeat>(
                &node,
                &w.deployment,
                names::HEARTBEAT,
                Qos::HEARTBEAT,
                None,
            );
            assert!(beats.is_ok(), "{:?}", beats.err());
        }
        dualcam_runtime::cleanup::remove_deployment_files(&w);
        let _ = std::fs::remove_dir_all(&w.iox_root);
    }
}
