//! Running a manifest: start in dependency order, wait for each service's first heartbeat,
//! reap and restart per policy, replace a service whose heartbeat stops, print a status line
//! a second, shut down in reverse order, and leave nothing behind.
//!
//! Each run has a directory `<runs>/<manifest>-<unix time>/` holding the manifest as run,
//! `ipc.json` (deployment, iceoryx2 root and prefix, for other `dualcam` commands),
//! `events.log`, `logs/<service>.log` (stdout and stderr), `latency.hlog` (HdrHistogram
//! interval log of every stage, from the transmitter's actuations) and `summary.json`. The
//! run's iceoryx2 world is its own (prefix and root), so two runs never meet.

use std::collections::{BTreeMap, VecDeque};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use dualcam_ipc::{
    Actuation, ControlCommand, ControllerKind, Heartbeat, MAX_SERVICES, PlantState, PoseEstimate,
    ServiceStatus, SupervisorOp, SupervisorRequest, SupervisorResponse, TransmitterControl,
    TransmitterStatus, fixed_name, fixed_text, name_str, names, text_str,
};
use dualcam_runtime::child::ChildGuard;
use dualcam_runtime::latency::{Latency, Percentiles};
use dualcam_runtime::{
    EventPublisher, EventSubscriber, IpcArgs, Qos, now_ns, open_publisher, open_subscriber,
};
use iceoryx2::prelude::*;
use serde::Serialize;

use crate::manifest::{Manifest, Restart, Service};
use crate::swap::{self, Action, Swap, SwapPlan};

/// How to run.
#[derive(Debug, Clone)]
pub struct UpOptions {
    /// Stop after this long (else at SIGINT/SIGTERM).
    pub duration: Option<Duration>,
    /// Parent of the run directories.
    pub runs: PathBuf,
    /// Working directory of the services (relative paths in their arguments).
    pub workdir: PathBuf,
    /// Print a status line each second.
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
}

struct Running {
    svc: Service,
    child: Option<ChildGuard>,
    ready: bool,
    last_beat: Option<Instant>,
    beat: Option<Heartbeat>,
    started: Instant,
    restarts: u32,
    hangs: u32,
    next_start: Option<Instant>,
    loop_hz: f32,
    prev_cycles: Option<(u64, Instant)>,
    /// `produced` of the processes of this service that have ended (restarts).
    produced_before: u64,
    swaps: u32,
    swaps_aborted: u32,
    /// The lowest generation a swap may use (generations are never reused, not even those
    /// of aborted swaps).
    next_generation: u32,
}

impl Running {
    /// Takes `hb` when it is this service's current process's heartbeat; returns whether it was.
    fn take_beat(&mut self, hb: &Heartbeat, now: Instant) -> bool {
        let ours = self.is_beat_of(hb, self.child.as_ref().map(ChildGuard::pid));
        if ours {
            self.ready = true;
            self.last_beat = Some(now);
            self.beat = Some(*hb);
        }
        ours
    }

    /// Whether `hb` is the heartbeat of this service's process `pid`.
    fn is_beat_of(&self, hb: &Heartbeat, pid: Option<u32>) -> bool {
        hb.instance_name() == self.svc.instance && pid == Some(hb.pid)
    }

    fn status(&self) -> ServiceStatus {
        let hb = self.beat.unwrap_or_default();
        let state = match (&self.child, self.ready) {
            (Some(_), true) => 2,
            (Some(_), false) => 1,
            (None, _) if self.next_start.is_some() => 3,
            (None, _) => 0,
        };
        ServiceStatus {
            name: fixed_name(&self.svc.spec.name),
            pid: self.child.as_ref().map_or(0, ChildGuard::pid),
            generation: hb.generation,
            state,
            restarts: self.restarts,
            core_applied: hb.core_applied,
            priority_applied: hb.priority_applied,
            loop_hz: self.loop_hz,
            deadline_misses: hb.deadline_misses,
            dropped: hb.dropped,
        }
    }
}

type ControlServer =
    iceoryx2::port::server::Server<ipc::Service, SupervisorRequest, (), SupervisorResponse, ()>;

fn control_server(node: &Node<ipc::Service>, deployment: &str) -> anyhow::Result<ControlServer> {
    let name = names::service(deployment, names::SUPERVISOR_CONTROL);
    let sn = ServiceName::new(&name).map_err(|e| anyhow::anyhow!("service name {name}: {e:?}"))?;
    let service = node
        .service_builder(&sn)
        .request_response::<SupervisorRequest, SupervisorResponse>()
        .max_response_buffer_size(16)
        .open_or_create()
        .map_err(|e| anyhow::anyhow!("opening {name}: {e:?}"))?;
    service
        .server_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("creating the control server on {name}: {e:?}"))
}

struct Events(std::fs::File);

impl Events {
    fn log(&mut self, line: &str) {
        let _ = writeln!(self.0, "{:.3} {line}", now_ns() as f64 * 1e-9);
        tracing::info!("{line}");
    }
}

type ActiveRequest = iceoryx2::active_request::ActiveRequest<
    ipc::Service,
    SupervisorRequest,
    (),
    SupervisorResponse,
    (),
>;

fn respond(req: &ActiveRequest, resp: SupervisorResponse) {
    if let Ok(r) = req.loan_uninit() {
        let _ = r.write_payload(resp).send();
    }
}

/// A swap in progress and the request that asked for it (answered when it ends).
struct Swapping {
    service: usize,
    swap: Swap,
    request: ActiveRequest,
}

/// Checks a swap request and starts the new generation; the error says why not.
fn start_swap(
    req: &SupervisorRequest,
    running: &[Running],
    index: usize,
    ipc: &IpcArgs,
    opt: &UpOptions,
    logs: &Path,
    m: &Manifest,
) -> Result<Swap, String> {
    let r = &running[index];
    let name = &r.svc.spec.name;
    if !r.svc.runs("dualcam-controller") {
        return Err(format!(
            "{name} is not a controller ({}); only dualcam-controller services are swapped",
            r.svc.binary.display()
        ));
    }
    if !running.iter().any(|r| r.svc.runs("dualcam-transmitter")) {
        return Err("this set has no dualcam-transmitter to switch".into());
    }
    let (Some(_), true, Some(hb)) = (&r.child, r.ready, r.beat) else {
        return Err(format!("{name} is not up; swap a running controller"));
    };
    let kind = match req.controller {
        0 => None,
        k => Some(
            ControllerKind::from_u8(k - 1).ok_or_else(|| format!("unknown controller kind {k}"))?,
        ),
    };
    let path_of =
        |field: &[u8; dualcam_ipc::PATH_BYTES], what: &str| -> Result<Option<PathBuf>, String> {
            let p = text_str(field);
            if p.is_empty() {
                return Ok(None);
            }
            let p = PathBuf::from(p);
            if !p.is_absolute() {
                return Err(format!(
                    "the {what} {} is not an absolute path",
                    p.display()
                ));
            }
            if !p.is_file() {
                return Err(format!("the {what} {} does not exist", p.display()));
            }
            Ok(Some(p))
        };
    let binary = path_of(&req.binary, "binary")?;
    if let Some(b) = &binary {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(b)
            .map(|m| m.permissions().mode())
            .unwrap_or(0);
        if mode & 0o111 == 0 {
            return Err(format!("the binary {} is not executable", b.display()));
        }
    }
    let mission = path_of(&req.mission, "mission")?;
    let config = path_of(&req.config, "controller config")?;
    let mut max_divergence = swap::DEFAULT_MAX_DIVERGENCE;
    for (k, v) in req.max_divergence.iter().enumerate() {
        if !v.is_finite() || *v < 0.0 {
            return Err(format!(
                "divergence bound u{} = {v} must be a positive number",
                k + 1
            ));
        }
        if *v > 0.0 {
            max_divergence[k] = *v;
        }
    }
    let plan = SwapPlan {
        binary: binary.clone(),
        shadow_frames: if req.shadow_frames == 0 {
            swap::DEFAULT_SHADOW_FRAMES
        } else {
            req.shadow_frames.min(100_000)
        },
        max_divergence,
    };
    let old = hb.generation.max(1);
    let new = (old + 1).max(r.next_generation);
    let mut set = vec![("--generation", new.to_string())];
    if let Some(k) = kind {
        set.push(("--controller", swap::kind_arg(k).to_string()));
    }
    if let Some(p) = &mission {
        set.push(("--mission", p.to_string_lossy().into_owned()));
    }
    if let Some(p) = &config {
        set.push(("--config", p.to_string_lossy().into_owned()));
    }
    let kept = swap::successor_args(&r.svc.spec.args, &set);
    set.push(("--restore-from", old.to_string()));
    let args = swap::successor_args(&r.svc.spec.args, &set);
    let mut svc = r.svc.clone();
    svc.spec.args = args.clone();
    if let Some(b) = binary {
        svc.binary = b;
    }
    let child = spawn(&svc, ipc, opt, logs)
        .map_err(|e| format!("starting generation {new} ({}): {e}", svc.binary.display()))?;
    Ok(Swap::new(
        plan,
        old,
        new,
        child,
        kept,
        Duration::from_millis(m.deployment.ready_timeout_ms),
    ))
}

/// Advances a swap; `Some` when it has ended (done or aborted) and the request is answered.
fn poll_swap(
    sw: &mut Swapping,
    running: &mut [Running],
    tx: &EventPublisher<TransmitterControl>,
    status: Option<&TransmitterStatus>,
    m: &Manifest,
    events: &mut Events,
) -> Option<SwapOutcome> {
    let grace = Duration::from_millis(m.deployment.shutdown_timeout_ms);
    loop {
        let now = Instant::now();
        let exit = sw
            .swap
            .child
            .as_mut()
            .and_then(ChildGuard::try_wait)
            .map(|s| s.to_string());
        let r = &mut running[sw.service];
        let name = r.svc.spec.name.clone();
        let (done, msg) = match sw.swap.poll(now, exit, status) {
            Action::Wait => return None,
            Action::Transmit {
                request_id,
                op,
                generation,
                from_seq,
            } => {
                let msg = TransmitterControl {
                    request_id,
                    op: op as u8,
                    generation,
                    from_seq,
                };
                if let Err(e) = tx.send_copy(msg) {
                    events.log(&format!("swap {name}: cannot reach the transmitter: {e}"));
                }
                continue;
            }
            Action::Progress(p) => {
                events.log(&format!("swap {name}: {p}"));
                let mut resp = SupervisorResponse {
                    ok: 1,
                    more: 1,
                    message: fixed_text(&p),
                    ..Default::default()
                };
                resp.swap = sw.swap.report;
                respond(&sw.request, resp);
                continue;
            }
            Action::Done(msg) => {
                if let Some(mut old) = r.child.take() {
                    let _ = old.stop(grace);
                }
                r.produced_before += r.beat.take().map_or(0, |b| b.produced);
                r.child = sw.swap.child.take();
                r.ready = true;
                r.last_beat = Some(now);
                r.started = now;
                r.prev_cycles = None;
                r.svc.spec.args = sw.swap.args.clone();
                if let Some(b) = &sw.swap.plan.binary {
                    r.svc.binary = b.clone();
                }
                if !sw.swap.instance.is_empty() {
                    r.svc.instance = sw.swap.instance.clone();
                }
                r.swaps += 1;
                (true, msg)
            }
            Action::Abort(msg) => {
                if let Some(mut c) = sw.swap.child.take() {
                    let _ = c.stop(grace);
                }
                r.swaps_aborted += 1;
                (false, msg)
            }
        };
        events.log(&format!("swap {name}: {msg}"));
        let rep = sw.swap.report;
        let resp = SupervisorResponse {
            ok: u8::from(done),
            message: fixed_text(&msg),
            swap: rep,
            ..Default::default()
        };
        respond(&sw.request, resp);
        return Some(SwapOutcome {
            service: name,
            done,
            message: msg,
            old_generation: rep.old_generation,
            new_generation: rep.new_generation,
            switch_seq: rep.switch_seq,
            shadow_compared: rep.shadow_compared,
            divergence: rep.divergence,
            switch_jump: rep.switch_jump,
            total_ms: rep.total_ms,
        });
    }
}

/// User + system CPU time of a process, s (from /proc/PID/stat), `None` when unreadable.
pub fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // the command name may hold spaces and parentheses: the fields follow the last ')'
    let rest = &stat[stat.rfind(')')? + 1..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    // after ')': state is field 3 of stat(5), so utime (14) and stime (15) are at 11, 12
    let ticks: u64 = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    (hz > 0).then(|| ticks as f64 / hz as f64)
}

fn spawn(
    svc: &Service,
    ipc: &IpcArgs,
    opt: &UpOptions,
    logs: &Path,
) -> std::io::Result<ChildGuard> {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(logs.join(format!("{}.log", svc.spec.name)))?;
    let mut cmd = Command::new(&svc.binary);
    cmd.args(ipc.to_args());
    if let Some(c) = svc.spec.core {
        cmd.args(["--core", &c.to_string()]);
    }
    if let Some(p) = svc.spec.priority {
        cmd.args(["--priority", &p.to_string()]);
    }
    cmd.args(&svc.spec.args)
        .current_dir(&opt.workdir)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log);
    ChildGuard::spawn(&svc.spec.name, &mut cmd)
}

/// Runs the manifest until `duration`, SIGINT/SIGTERM, or a service exhausting its restarts.
pub fn up(m: &Manifest, opt: &UpOptions) -> anyhow::Result<Summary> {
    let stem = m
        .path
        .file_stem()
        .map_or("run".into(), |s| s.to_string_lossy().into_owned());
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default()
        .as_secs();
    let run_dir = opt
        .runs
        .join(format!("{stem}-{stamp}-{}", std::process::id()));
    let logs = run_dir.join("logs");
    std::fs::create_dir_all(&logs)
        .map_err(|e| anyhow::anyhow!("creating run directory {}: {e}", logs.display()))?;
    std::fs::write(run_dir.join("manifest.toml"), &m.text)?;
    let mut ipc = IpcArgs::isolated(
        &format!("{}{}", m.deployment.name, std::process::id()),
        PathBuf::from(format!("/tmp/dualcam-up-{}/", std::process::id())),
    );
    ipc.deployment = m.deployment.name.clone();
    std::fs::write(
        run_dir.join("ipc.json"),
        serde_json::json!({"deployment": ipc.deployment, "iox_root": ipc.root_path(), "iox_prefix": ipc.prefix()}).to_string(),
    )?;
    let _ = std::fs::write(
        opt.runs.join("latest"),
        run_dir.to_string_lossy().as_bytes(),
    );
    let mut events = Events(std::fs::File::create(run_dir.join("events.log"))?);
    let (qos_guard, qos) = match m.deployment.cpu_dma_latency_us {
        Some(us) => {
            let (g, r) = crate::qos::hold(&crate::qos::device(), us);
            match &r.error {
                None => events.log(&format!(
                    "cpu wake-up latency held at {us} µs (effective {} µs)",
                    r.effective_us.map_or("?".into(), |v| v.to_string())
                )),
                Some(e) => events.log(&format!(
                    "warning: cpu wake-up latency of {us} µs not held: {e}; wakes will be slower"
                )),
            }
            (g, Some(r))
        }
        None => (None, None),
    };
    let result = supervise(m, opt, &ipc, &run_dir, &logs, &mut events);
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

fn supervise(
    m: &Manifest,
    opt: &UpOptions,
    ipc: &IpcArgs,
    run_dir: &Path,
    logs: &Path,
    events: &mut Events,
) -> anyhow::Result<Summary> {
    let node = NodeBuilder::new()
        .name(&NodeName::new("supervisor").map_err(|e| anyhow::anyhow!("{e:?}"))?)
        .config(&ipc.config()?)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("creating the supervisor's iceoryx2 node: {e:?}"))?;
    let _ = node.wait(Duration::ZERO);
    for f in dualcam_runtime::cleanup::restrict_to_owner(ipc.prefix()) {
        events.log(&format!("warning: cannot make {f} owner-only"));
    }
    let d = &ipc.deployment;
    let beats: EventSubscriber<Heartbeat> =
        open_subscriber(&node, d, names::HEARTBEAT, Qos::HEARTBEAT, None)?;
    let truth: EventSubscriber<PlantState> =
        open_subscriber(&node, d, names::PLANT, Qos::STREAM, None)?;
    let poses: EventSubscriber<PoseEstimate> =
        open_subscriber(&node, d, names::POSE, Qos::STREAM, None)?;
    let acts: EventSubscriber<Actuation> =
        open_subscriber(&node, d, names::ACTUATION, Qos::STREAM, None)?;
    let server = control_server(&node, d)?;
    let commands: EventSubscriber<ControlCommand> =
        open_subscriber(&node, d, names::COMMAND, Qos::MULTI, None)?;
    let tx_control: EventPublisher<TransmitterControl> =
        open_publisher(&node, d, names::TRANSMITTER_CONTROL, Qos::MULTI)?;
    let tx_status: EventSubscriber<TransmitterStatus> =
        open_subscriber(&node, d, names::TRANSMITTER_STATUS, Qos::LATEST, None)?;
    let mut tx_last: Option<TransmitterStatus> = None;
    let mut swapping: Option<Swapping> = None;
    let mut latency = Latency::with_log(
        now_ns(),
        &run_dir.join("latency.hlog"),
        &format!("dualcam up {}", m.path.display()),
    )
    .map_err(anyhow::Error::msg)?;
    let start = Instant::now();
    let mut running: Vec<Running> = Vec::new();
    let mut summary = Summary::default();
    let mut stopped_by = String::from("duration");
    let mut truth_ring: VecDeque<PlantState> = VecDeque::with_capacity(64);
    let (mut err_sum, mut err_max, mut err_n) = (0.0, 0.0f64, 0u64);
    let mut window: Vec<f64> = Vec::new();
    let mut next_status = Instant::now() + Duration::from_secs(1);

    let terminated = || {
        matches!(
            node.wait(Duration::ZERO),
            Err(iceoryx2::node::NodeWaitFailure::TerminationRequest)
        )
    };
    // start in order, each waiting for its first heartbeat
    for svc in &m.services {
        let child = spawn(svc, ipc, opt, logs)
            .map_err(|e| anyhow::anyhow!("starting {}: {e}", svc.spec.name))?;
        events.log(&format!("start {} pid {}", svc.spec.name, child.pid()));
        let mut r = Running {
            svc: svc.clone(),
            child: Some(child),
            ready: false,
            last_beat: None,
            beat: None,
            started: Instant::now(),
            restarts: 0,
            hangs: 0,
            next_start: None,
            loop_hz: 0.0,
            prev_cycles: None,
            produced_before: 0,
            swaps: 0,
            swaps_aborted: 0,
            next_generation: 0,
        };
        let ready_by = Instant::now() + Duration::from_millis(m.deployment.ready_timeout_ms);
        while !r.ready {
            beats.drain(|hb| {
                r.take_beat(hb, Instant::now());
            });
            if let Some(status) = r.child.as_mut().and_then(ChildGuard::try_wait) {
                summary.failed = Some(format!(
                    "{} exited during start-up ({status}); see {}",
                    r.svc.spec.name,
                    logs.join(format!("{}.log", r.svc.spec.name)).display()
                ));
                break;
            }
            if Instant::now() > ready_by {
                summary.failed = Some(format!(
                    "{} sent no heartbeat within {} ms",
                    r.svc.spec.name, m.deployment.ready_timeout_ms
                ));
                break;
            }
            if terminated() {
                stopped_by = "signal".into();
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let failed = summary.failed.is_some() || stopped_by == "signal";
        if r.ready {
            events.log(&format!(
                "ready {} after {:.0} ms",
                r.svc.spec.name,
                r.started.elapsed().as_secs_f64() * 1e3
            ));
        }
        running.push(r);
        if failed {
            break;
        }
    }

    let mut stop_requested = false;
    let mut last_e2e = (0.0f32, 0.0f32);
    while summary.failed.is_none() && stopped_by != "signal" {
        if opt.duration.is_some_and(|d| start.elapsed() >= d) {
            break;
        }
        if stop_requested {
            stopped_by = "dualcam stop".into();
            break;
        }
        // the control service: status, restart NAME, stop, swap NAME
        while let Ok(Some(req)) = server.receive() {
            let mut resp = SupervisorResponse::default();
            let (ok, msg) = match SupervisorOp::from_u8(req.op) {
                Some(SupervisorOp::Status) => {
                    for (slot, r) in resp
                        .services
                        .iter_mut()
                        .zip(running.iter())
                        .take(MAX_SERVICES)
                    {
                        *slot = r.status();
                    }
                    resp.count = running.len().min(MAX_SERVICES) as u8;
                    resp.e2e_p50_us = last_e2e.0;
                    resp.e2e_p99_us = last_e2e.1;
                    (
                        true,
                        format!(
                            "{} services, {:.0} s",
                            running.len(),
                            start.elapsed().as_secs_f64()
                        ),
                    )
                }
                Some(SupervisorOp::Restart) => {
                    let name = name_str(&req.name);
                    let swapped = swapping
                        .as_ref()
                        .is_some_and(|sw| running[sw.service].svc.spec.name == name);
                    match running.iter_mut().find(|r| r.svc.spec.name == name) {
                        Some(_) if swapped => (
                            false,
                            format!("{name} is being swapped; restart it after the swap"),
                        ),
                        Some(r) => {
                            if let Some(mut c) = r.child.take() {
                                let _ =
                                    c.stop(Duration::from_millis(m.deployment.shutdown_timeout_ms));
                            }
                            r.ready = false;
                            r.next_start = Some(Instant::now());
                            events.log(&format!("restart requested for {name}"));
                            (true, format!("restarting {name}"))
                        }
                        None => (false, format!("no service {name:?} in this set")),
                    }
                }
                Some(SupervisorOp::Stop) => {
                    stop_requested = true;
                    events.log("stop requested");
                    (true, "stopping the set".to_string())
                }
                Some(SupervisorOp::Swap) => {
                    let name = name_str(&req.name);
                    let found = running.iter().position(|r| r.svc.spec.name == name);
                    match (found, &swapping) {
                        (_, Some(sw)) => (
                            false,
                            format!(
                                "a swap of {} is in progress; try again when it ends",
                                running[sw.service].svc.spec.name
                            ),
                        ),
                        (None, _) => (false, format!("no service {name:?} in this set")),
                        (Some(i), None) => match start_swap(&req, &running, i, ipc, opt, logs, m) {
                            Ok(sw) => {
                                running[i].next_generation = sw.new_generation() + 1;
                                events.log(&format!(
                                    "swap {name}: generation {} started (pid {}) with {}",
                                    sw.new_generation(),
                                    sw.pid(),
                                    sw.args.join(" ")
                                ));
                                swapping = Some(Swapping {
                                    service: i,
                                    swap: sw,
                                    request: req,
                                });
                                continue;
                            }
                            Err(e) => {
                                events.log(&format!("swap {name} refused: {e}"));
                                (false, e)
                            }
                        },
                    }
                }
                _ => (false, format!("unknown request op {}", req.op)),
            };
            resp.ok = u8::from(ok);
            resp.message = fixed_text(&msg);
            respond(&req, resp);
        }
        match node.wait(Duration::from_millis(20)) {
            Err(iceoryx2::node::NodeWaitFailure::TerminationRequest) => {
                stopped_by = "signal".into();
                break;
            }
            Err(iceoryx2::node::NodeWaitFailure::Interrupt) if terminated() => {
                stopped_by = "signal".into();
                break;
            }
            _ => {}
        }
        let now = Instant::now();
        beats.drain(|hb| {
            // the first service that owns it takes it
            if !running.iter_mut().any(|r| r.take_beat(hb, now))
                && let Some(sw) = swapping.as_mut()
                && sw.swap.pid() == hb.pid
            {
                sw.swap.on_beat(hb);
            }
        });
        commands.drain(|c| {
            if let Some(sw) = swapping.as_mut() {
                sw.swap.on_command(c);
            }
        });
        if let Some(st) = tx_status.latest() {
            tx_last = Some(st);
        }
        if let Some(sw) = swapping.as_mut()
            && let Some(outcome) =
                poll_swap(sw, &mut running, &tx_control, tx_last.as_ref(), m, events)
        {
            summary.swaps.push(outcome);
            swapping = None;
        }
        truth.drain(|s| {
            truth_ring.push_back(*s);
            if truth_ring.len() > 64 {
                truth_ring.pop_front();
            }
        });
        poses.drain(|p| {
            if p.valid == 1
                && let Some(t) = truth_ring.iter().find(|t| t.sim_time_ns == p.sim_time_ns)
            {
                let e = (0..3)
                    .map(|k| (p.position[k] - t.position[k]).powi(2))
                    .sum::<f64>()
                    .sqrt()
                    * 100.0;
                err_sum += e;
                err_max = err_max.max(e);
                err_n += 1;
                window.push(e);
            }
        });
        acts.drain(|a| {
            if a.trace.capture_ns != 0 {
                latency.record(&a.trace);
            }
        });
        for (idx, r) in running.iter_mut().enumerate() {
            // exited?
            if let Some(status) = r.child.as_mut().and_then(ChildGuard::try_wait) {
                events.log(&format!("exit {} ({status})", r.svc.spec.name));
                if let Some(sw) = swapping.as_mut()
                    && sw.service == idx
                {
                    sw.swap.old_exited(&status.to_string());
                }
                r.child = None;
                r.produced_before += r.beat.take().map_or(0, |b| b.produced);
                r.ready = false;
                let wanted = match r.svc.spec.restart {
                    Restart::Always => true,
                    Restart::OnFailure => !status.success(),
                    Restart::Never => false,
                };
                if wanted {
                    if r.restarts >= r.svc.spec.max_restarts {
                        summary.failed = Some(format!(
                            "{} reached its {} restarts; stopping the set",
                            r.svc.spec.name, r.svc.spec.max_restarts
                        ));
                        events.log(summary.failed.as_deref().unwrap_or_default());
                    } else {
                        let backoff = r
                            .svc
                            .spec
                            .backoff_ms
                            .saturating_mul(1u64 << r.restarts.min(16));
                        r.next_start = Some(now + Duration::from_millis(backoff));
                    }
                }
            }
            // hung?
            if r.ready
                && r.child.is_some()
                && r.last_beat.is_some_and(|t| {
                    now.duration_since(t) > Duration::from_millis(r.svc.deadline_ms)
                })
            {
                events.log(&format!(
                    "hung {}: no heartbeat for {} ms; replacing it",
                    r.svc.spec.name, r.svc.deadline_ms
                ));
                if let Some(mut c) = r.child.take() {
                    c.signal(libc::SIGKILL);
                    let _ = c.wait_timeout(Duration::from_secs(2));
                }
                r.produced_before += r.beat.take().map_or(0, |b| b.produced);
                r.ready = false;
                r.hangs += 1;
                r.next_start = Some(now);
            }
            // due for a (re)start?
            if r.child.is_none() && r.next_start.is_some_and(|t| now >= t) {
                r.next_start = None;
                // the dead process's iceoryx2 resources go before its successor starts
                let cleaned = node.try_cleanup_dead_nodes();
                if cleaned.cleanups > 0 {
                    events.log(&format!(
                        "cleaned {} dead iceoryx2 node(s)",
                        cleaned.cleanups
                    ));
                }
                match spawn(&r.svc, ipc, opt, logs) {
                    Ok(c) => {
                        r.restarts += 1;
                        events.log(&format!(
                            "restart {} pid {} (restart {})",
                            r.svc.spec.name,
                            c.pid(),
                            r.restarts
                        ));
                        r.child = Some(c);
                        r.started = now;
                        r.last_beat = Some(now);
                    }
                    Err(e) => summary.failed = Some(format!("restarting {}: {e}", r.svc.spec.name)),
                }
            }
        }
        if now >= next_status {
            next_status += Duration::from_secs(1);
            let iv = Percentiles::of(latency.interval(5));
            last_e2e = (iv.p50 as f32, iv.p99 as f32);
            for r in running.iter_mut() {
                if let Some(hb) = r.beat {
                    if let Some((c, t)) = r.prev_cycles {
                        let dt = now.duration_since(t).as_secs_f64();
                        if dt > 0.0 && hb.cycles >= c {
                            r.loop_hz = ((hb.cycles - c) as f64 / dt) as f32;
                        }
                    }
                    r.prev_cycles = Some((hb.cycles, now));
                }
            }
            latency.end_interval(now_ns());
            if opt.status_lines {
                let up: Vec<String> = running
                    .iter()
                    .map(|r| {
                        let mark = if r.child.is_some() && r.ready {
                            "up"
                        } else if r.child.is_some() {
                            "starting"
                        } else {
                            "down"
                        };
                        if r.restarts > 0 {
                            format!("{} {mark} (restarts {})", r.svc.spec.name, r.restarts)
                        } else {
                            format!("{} {mark}", r.svc.spec.name)
                        }
                    })
                    .collect();
                let mean = if window.is_empty() {
                    f64::NAN
                } else {
                    window.iter().sum::<f64>() / window.len() as f64
                };
                let e2e = Percentiles::of(latency.total(5));
                println!(
                    "t={:>4.0}s | {} | pose error {:.2} cm ({} poses) | end-to-end p50 {:.0} µs p99 {:.0} µs",
                    start.elapsed().as_secs_f64(),
                    up.join(", "),
                    mean,
                    window.len(),
                    e2e.p50,
                    e2e.p99
                );
            }
            window.clear();
        }
    }
    if let Some(mut sw) = swapping.take() {
        if let Some(mut c) = sw.swap.child.take() {
            let _ = c.stop(Duration::from_millis(m.deployment.shutdown_timeout_ms));
        }
        let msg = format!(
            "swap to generation {} aborted: the set is stopping",
            sw.swap.new_generation()
        );
        events.log(&msg);
        respond(
            &sw.request,
            SupervisorResponse {
                message: fixed_text(&msg),
                swap: sw.swap.report,
                ..Default::default()
            },
        );
    }
    summary.stopped_by = if summary.failed.is_some() {
        "failure".into()
    } else {
        stopped_by
    };
    let grace = Duration::from_millis(m.deployment.shutdown_timeout_ms);
    // after a failure, failsafe first: stop the controllers, so the transmitter sees its
    // commands stop and its watchdog takes the vehicle into the failsafe (hold, descend,
    // cut) before the rest of the set goes
    if summary.failed.is_some() {
        let mut any = false;
        for r in running
            .iter_mut()
            .filter(|r| r.svc.runs("dualcam-controller"))
        {
            if let Some(mut c) = r.child.take() {
                let _ = c.stop(grace);
                any = true;
            }
        }
        if any {
            events.log(
                "failsafe: controllers stopped; the transmitter's watchdog holds and descends",
            );
            std::thread::sleep(Duration::from_millis(500));
        }
    }
    // reverse order, SIGTERM then SIGKILL
    let seconds = start.elapsed().as_secs_f64();
    // deadline misses while the set flew: once upstream services stop, the rest miss their
    // input deadlines on the way down, which says nothing about the run
    let flying_misses: Vec<u64> = running
        .iter()
        .map(|r| r.beat.map_or(0, |b| b.deadline_misses))
        .collect();
    let mut stopped: Vec<(usize, f64, Option<u32>)> = Vec::new();
    for i in (0..running.len()).rev() {
        let r = &mut running[i];
        let cpu_s = r
            .child
            .as_ref()
            .and_then(|c| cpu_seconds(c.pid()))
            .unwrap_or(0.0);
        let pid = r.child.as_ref().map(ChildGuard::pid);
        if let Some(mut c) = r.child.take() {
            match c.stop(grace) {
                Some((status, killed)) => events.log(&format!(
                    "stopped {} ({status}{})",
                    r.svc.spec.name,
                    if killed { ", killed" } else { "" }
                )),
                None => events.log(&format!("stopped {} (not reaped)", r.svc.spec.name)),
            }
        }
        stopped.push((i, cpu_s, pid));
        // a service's last heartbeat, sent on its way out, carries its final counters
        // (the one before may be a heartbeat period of frames behind)
        beats.drain(|hb| {
            for &(j, _, p) in &stopped {
                if running[j].is_beat_of(hb, p) {
                    running[j].beat = Some(*hb);
                }
            }
        });
    }
    for &(i, cpu_s, _) in &stopped {
        let r = &running[i];
        let hb = r.beat.unwrap_or_default();
        let misses = flying_misses[i];
        summary.frames_dropped += hb.dropped;
        summary.deadline_misses += misses;
        summary.services.push(ServiceReport {
            name: r.svc.spec.name.clone(),
            produced_total: r.produced_before + hb.produced,
            pid: hb.pid,
            restarts: r.restarts,
            hangs: r.hangs,
            core_applied: hb.core_applied,
            priority_applied: hb.priority_applied,
            cycles: hb.cycles,
            produced: hb.produced,
            dropped: hb.dropped,
            deadline_misses: misses,
            cpu_s,
            cpu_share: if seconds > 0.0 { cpu_s / seconds } else { 0.0 },
            generation: hb.generation,
            swaps: r.swaps,
            swaps_aborted: r.swaps_aborted,
        });
    }
    summary.services.reverse();
    // frames lost: the plant's triggers against each camera's frames (simulation)
    let total = |bin: &str| -> Vec<u64> {
        summary
            .services
            .iter()
            .zip(m.services.iter())
            .filter(|(_, s)| s.runs(bin))
            .map(|(r, _)| r.produced_total)
            .collect()
    };
    if let Some(&triggers) = total("dualcam-plant").first() {
        summary.frames_lost = total("dualcam-camera")
            .iter()
            .map(|&f| triggers.saturating_sub(f))
            .sum();
    }
    summary.seconds = start.elapsed().as_secs_f64();
    summary.poses_compared = err_n;
    if err_n > 0 {
        summary.tracking_error_cm_mean = err_sum / err_n as f64;
        summary.tracking_error_cm_max = err_max;
    }
    summary.latency_us = latency.summary();
    latency.finish(now_ns()).map_err(anyhow::Error::msg)?;
    drop(beats);
    Ok(summary)
}

#[cfg(test)]
mod tests {
    #[test]
    fn cpu_seconds_reads_this_process() {
        // burn a little CPU, then the reading is positive and not absurd
        let t = std::time::Instant::now();
        let mut x = 0u64;
        while t.elapsed() < std::time::Duration::from_millis(50) {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
        }
        std::hint::black_box(x);
        let s = super::cpu_seconds(std::process::id()).unwrap();
        assert!(s > 0.0 && s < 3600.0, "{s}");
        assert!(super::cpu_seconds(u32::MAX).is_none());
    }
}
