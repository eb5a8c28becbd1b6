//! Helpers of the integration tests.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use dualcam_ipc::{Actuation, ControlCommand, PlantState, PoseEstimate, names};
use dualcam_runtime::child::ChildGuard;
use dualcam_runtime::{IpcArgs, Qos, open_subscriber};
use dualcam_supervisor::events::Event;
use iceoryx2::prelude::*;

/// The Python of the tests' virtual environment (deploy/setup.sh installs the mcap and
/// pymavlink packages there).
pub fn python() -> PathBuf {
    let p = repo().join("target/pyenv/bin/python");
    assert!(
        p.is_file(),
        "{} is missing: deploy/setup.sh installs the tests' Python packages there",
        p.display()
    );
    p
}

/// The path of a workspace binary, built beside `dualcam`.
pub fn bin(name: &str) -> PathBuf {
    let dualcam = PathBuf::from(env!("CARGO_BIN_EXE_dualcam"));
    let path = dualcam.with_file_name(name);
    assert!(
        path.is_file(),
        "{} is missing: build every binary of the workspace in this profile first \
         (cargo build --release --workspace --bins)",
        path.display()
    );
    path
}

/// One test's isolated iceoryx2 world: its own deployment, prefix and root (a temp dir),
/// and a directory for the children's logs.
pub struct TestWorld {
    pub ipc: IpcArgs,
    pub dir: tempfile::TempDir,
}

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// Held by the tests that load the CPU hardest (a recorded set writing every frame) and by
/// those that judge timing (the swaps' shadow deadlines), so that the two never share this
/// machine's two cores.
static HEAVY: Mutex<()> = Mutex::new(());

/// The file where `deploy/test.sh` collects the tests that could not run here.
pub const SKIPS_ENV: &str = "DUALCAM_TEST_SKIPS";

/// This test cannot run on this machine (`reason` says why and what it needs): said on
/// stderr and appended to the file in [`SKIPS_ENV`], which `deploy/test.sh` counts and
/// prints at the end, so that a test that returns early is never a silent pass. The caller
/// returns after it.
pub fn skip(reason: &str) {
    let name = std::thread::current()
        .name()
        .unwrap_or("an unnamed test")
        .to_string();
    eprintln!("skipped: {reason}");
    if let Some(path) = std::env::var_os(SKIPS_ENV) {
        record_skip(std::path::Path::new(&path), &name, reason);
    }
}

/// Appends one skip, `NAME: REASON` on its own line, to `path`.
fn record_skip(path: &std::path::Path, name: &str, reason: &str) {
    use std::io::Write;
    if let Ok(mut f) = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
    {
        let _ = writeln!(f, "{name}: {}", reason.replace('\n', " "));
    }
}

#[test]
fn skips_are_recorded_one_per_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("skips");
    record_skip(&path, "a::b", "needs root");
    record_skip(&path, "c::d", "no dora\nhere");
    assert_eq!(
        std::fs::read_to_string(&path).unwrap(),
        "a::b: needs root\nc::d: no dora here\n"
    );
}

/// Takes [`HEAVY`] (a test that panicked while holding it does not poison the others).
pub fn heavy() -> std::sync::MutexGuard<'static, ()> {
    HEAVY.lock().unwrap_or_else(|e| e.into_inner())
}

impl TestWorld {
    pub fn new(tag: &str) -> Self {
        let dir = tempfile::Builder::new()
            .prefix(&format!("dualcam-test-{tag}-"))
            .tempdir()
            .expect("creating a temp dir");
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let name = format!("{tag}{}x{n}", std::process::id());
        let ipc = IpcArgs::isolated(&name, dir.path().join("iox2"));
        Self { ipc, dir }
    }

    /// Starts `binary` with this world's iceoryx2 arguments plus `args`; stderr goes to a
    /// log file of the world, stdout is piped.
    pub fn spawn(&self, name: &str, binary: &str, args: &[&str]) -> ChildGuard {
        let log = std::fs::File::create(self.dir.path().join(format!("{name}.log")))
            .expect("creating a log file");
        ChildGuard::spawn(
            name,
            Command::new(bin(binary))
                .args(self.ipc.to_args())
                .args(args)
                .stdin(Stdio::null())
                .stdout(Stdio::piped())
                .stderr(log),
        )
        .expect("spawning a child")
    }

    /// Every child log of this world, for failure messages.
    pub fn logs(&self) -> String {
        let mut out = String::new();
        if let Ok(dir) = std::fs::read_dir(self.dir.path()) {
            for e in dir.flatten() {
                if e.path().extension().is_some_and(|x| x == "log") {
                    out += &format!(
                        "--- {} ---\n{}\n",
                        e.path().display(),
                        std::fs::read_to_string(e.path()).unwrap_or_default()
                    );
                }
            }
        }
        out
    }

    /// [`wait_until`], with every child log in the failure message.
    pub fn wait(&self, timeout: Duration, what: &str, mut cond: impl FnMut() -> bool) {
        let start = Instant::now();
        while !cond() {
            assert!(
                start.elapsed() < timeout,
                "timed out after {timeout:?} waiting for {what}\n{}",
                self.logs()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Waits until every one of `instances` has sent a heartbeat (its loop runs, so its
    /// subscriptions exist): the condition to start its publishers on, instead of a sleep.
    pub fn wait_beating(&self, instances: &[&str], timeout: Duration) {
        let mut beats = Beats::new(&self.ipc);
        self.wait(timeout, &format!("heartbeats of {instances:?}"), || {
            beats.take();
            instances
                .iter()
                .all(|i| beats.seen.keys().any(|(seen, _)| seen == i))
        });
    }

    /// /dev/shm files of this world's prefix.
    pub fn shm(&self) -> Vec<String> {
        dualcam_runtime::cleanup::shm_files(self.ipc.prefix())
    }
}

impl Drop for TestWorld {
    fn drop(&mut self) {
        dualcam_runtime::cleanup::remove_deployment_files(&self.ipc);
    }
}

/// Polls `cond` every 10 ms until it holds or `timeout` passes; panics naming `what`.
pub fn wait_until(timeout: Duration, what: &str, mut cond: impl FnMut() -> bool) {
    let start = Instant::now();
    while !cond() {
        assert!(
            start.elapsed() < timeout,
            "timed out after {timeout:?} waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Runs a binary to completion with `args` and returns (exit code, stderr).
pub fn run_to_end(binary: &str, args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(bin(binary))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("running a binary");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The committed colour table of the simulated cameras.
pub fn sim_table() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/colors/sim.txt")
}

/// The pose of the quadrotor at trigger `seq`: a slow circle at 1.2 m with some tilt
/// (position m, yaw/pitch/roll rad).
pub fn circling_pose(seq: u64) -> ([f64; 3], [f64; 3]) {
    let t = seq as f64 / 30.0;
    (
        [
            0.2 + 0.1 * t.cos(),
            0.15 + 0.1 * t.sin(),
            1.2 + 0.1 * (0.5 * t).sin(),
        ],
        [0.3 * t, 0.05 * t.sin(), -0.04 * t.cos()],
    )
}

/// Runs `dualcam ARGS`, asserts it succeeded (showing its stderr otherwise), returns stdout.
pub fn dualcam_stdout(args: &[&str]) -> String {
    let out = Command::new(bin("dualcam"))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("running dualcam");
    assert!(
        out.status.success(),
        "dualcam {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs `dualcam ARGS` from the repository (the manifests' relative paths): (success,
/// stdout, stderr).
pub fn dualcam_in(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(bin("dualcam"))
        .args(args)
        .current_dir(repo())
        .stdin(Stdio::null())
        .output()
        .expect("running dualcam");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `dualcam up MANIFEST --duration SECONDS --record --frames none` from the repository,
/// into its own runs directory `runs`, asserting success: the run's directory and stdout.
pub fn recorded_run(runs: &std::path::Path, manifest: &str, seconds: u32) -> (PathBuf, String) {
    let seconds = seconds.to_string();
    let (ok, out, err) = dualcam_in(&[
        "up",
        manifest,
        "--duration",
        &seconds,
        "--record",
        "--frames",
        "none",
        "--runs",
        runs.to_str().unwrap(),
    ]);
    assert!(ok, "{out}{err}");
    let run = std::fs::read_dir(runs)
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.is_dir())
        .expect("the run directory");
    (run, out)
}

/// `dualcam bench view --seconds SECONDS --json` (on `manifest`, or the default set) into
/// the runs directory `runs`, asserting success: its JSON report.
pub fn bench_view_report(
    runs: &std::path::Path,
    manifest: Option<&str>,
    seconds: u32,
) -> serde_json::Value {
    let seconds = seconds.to_string();
    let mut args = vec!["bench", "view", "--seconds", &seconds, "--json"];
    if let Some(m) = manifest {
        args.extend(["--manifest", m]);
    }
    args.extend(["--runs", runs.to_str().unwrap()]);
    let (ok, out, err) = dualcam_in(&args);
    assert!(ok, "dualcam bench view:\n{out}\n{err}");
    let line = out
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .expect("a JSON report");
    serde_json::from_str(line).unwrap()
}

/// [`dualcam_in`], asserting success; stdout and stderr together.
pub fn dualcam_in_repo(args: &[&str]) -> String {
    let (ok, out, err) = dualcam_in(args);
    assert!(ok, "dualcam {args:?}:\n{out}\n{err}");
    format!("{out}{err}")
}

/// Asserts that `seqs` (ascending) has no gap: every pose between the first and the last
/// got its transmitted command. `context` is added to the message.
pub fn assert_consecutive(seqs: &[u64], context: &str) {
    for pair in seqs.windows(2) {
        assert_eq!(
            pair[1],
            pair[0] + 1,
            "a pose without a transmitted command between {} and {}{context}",
            pair[0],
            pair[1]
        );
    }
}

/// `dualcam up --dry-run MANIFEST` from the repository: (success, stdout, stderr).
pub fn dry_run(manifest: &std::path::Path) -> (bool, String, String) {
    let out = std::process::Command::new(bin("dualcam"))
        .args(["up", "--dry-run", manifest.to_str().unwrap()])
        .current_dir(repo())
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The repository root.
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The iceoryx2 world of a `dualcam up` run, from its `ipc.json`.
pub fn ipc_of_run(dir: &std::path::Path) -> IpcArgs {
    let ipc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("ipc.json")).unwrap()).unwrap();
    IpcArgs {
        deployment: ipc["deployment"].as_str().unwrap().into(),
        iox_root: ipc["iox_root"].as_str().unwrap().into(),
        iox_prefix: ipc["iox_prefix"].as_str().unwrap().into(),
    }
}

/// The events of a run so far (`events.log`, typed).
pub fn events_of(dir: &std::path::Path) -> Vec<Event> {
    dualcam_supervisor::events::read_run(dir)
        .into_iter()
        .map(|(_, e)| e)
        .collect()
}

/// The pid of `service`'s newest process (from its start or restart event).
pub fn pid_of(dir: &std::path::Path, service: &str) -> Option<u32> {
    dualcam_supervisor::events::newest_pid(&dualcam_supervisor::events::read_run(dir), service)
}

/// How many ready events `service` has had (its first start and every replacement).
pub fn ready_count(dir: &std::path::Path, service: &str) -> usize {
    events_of(dir)
        .iter()
        .filter(|e| is_ready(e, service))
        .count()
}

/// The vehicle's distance from the hover point of `deploy/missions/hover.toml`, (0, 0, 1) m.
pub fn hover_error(s: &PlantState) -> f64 {
    (s.position[0].powi(2) + s.position[1].powi(2) + (s.position[2] - 1.0).powi(2)).sqrt()
}

/// Whether `e` is the ready event of `service`.
pub fn is_ready(e: &Event, service: &str) -> bool {
    matches!(e, Event::Ready { service: s, .. } if s == service)
}

/// Starts `dualcam up` on `manifest` (written into `runs`) and waits for `last` to be ready;
/// returns the guard and the run directory.
pub fn start_set(runs: &std::path::Path, manifest_text: &str, last: &str) -> (ChildGuard, PathBuf) {
    start_set_within(runs, manifest_text, last, Duration::from_secs(60))
}

/// [`start_set`], waiting up to `ready` for `last` to be ready.
pub fn start_set_within(
    runs: &std::path::Path,
    manifest_text: &str,
    last: &str,
    ready: Duration,
) -> (ChildGuard, PathBuf) {
    let manifest = runs.join("set.toml");
    std::fs::write(&manifest, manifest_text).unwrap();
    let up = ChildGuard::spawn(
        "up",
        Command::new(bin("dualcam"))
            .args([
                "up",
                manifest.to_str().unwrap(),
                "--runs",
                runs.to_str().unwrap(),
            ])
            .current_dir(repo())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    )
    .unwrap();
    let dir = wait_for_run(runs, Duration::from_secs(60));
    wait_event(&dir, ready, &format!("{last} ready"), |e| is_ready(e, last));
    (up, dir)
}

/// The `summary.json` a finished run `dir` holds, parsed.
pub fn run_summary(dir: &std::path::Path) -> serde_json::Value {
    let path = dir.join("summary.json");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}: {text}", path.display()))
}

/// Fails when a service of the finished run `dir` restarted more often than `expected`
/// says (0 for any service it does not name), with what the supervisor saw (events.log's
/// exits, restarts and deadlines) and the tail of that service's log: a restart is a fault
/// to explain, never a count alone.
pub fn assert_restarts(dir: &std::path::Path, expected: &[(&str, u64)]) {
    let summary = run_summary(dir);
    let services = summary["services"].as_array().cloned().unwrap_or_default();
    assert!(
        !services.is_empty(),
        "{}: no services in {summary}",
        dir.display()
    );
    for s in &services {
        let name = s["name"].as_str().unwrap_or("?");
        let want = expected
            .iter()
            .find(|(n, _)| *n == name)
            .map_or(0, |(_, w)| *w);
        if s["restarts"].as_u64() == Some(want) {
            continue;
        }
        let events = std::fs::read_to_string(dir.join("events.log")).unwrap_or_default();
        let seen: Vec<&str> = events
            .lines()
            .filter(|l| {
                l.contains(name)
                    && !l.contains("\"event\":\"ready\"")
                    && !l.contains("\"event\":\"start\"")
            })
            .collect();
        let log = std::fs::read_to_string(dir.join("logs").join(format!("{name}.log")))
            .unwrap_or_default();
        let lines: Vec<&str> = log.lines().collect();
        panic!(
            "{}: {name} restarted {} times, {want} expected: {s}\n--- events.log ({name})\n{}\n--- logs/{name}.log (tail)\n{}",
            dir.display(),
            s["restarts"],
            seen.join("\n"),
            lines[lines.len().saturating_sub(40)..].join("\n")
        );
    }
}

/// Waits for `<runs>/latest` to name a run directory; returns it.
pub fn wait_for_run(runs: &std::path::Path, timeout: Duration) -> PathBuf {
    let mut dir = None;
    wait_until(timeout, "the run directory", || {
        dir = std::fs::read_to_string(runs.join("latest"))
            .ok()
            .map(PathBuf::from)
            .filter(|d| d.join("events.log").is_file());
        dir.is_some()
    });
    dir.unwrap()
}

/// Waits until an event of the run matches `pred`; returns every event so far. `what` names
/// it in the failure message (which lists the events).
pub fn wait_event(
    dir: &std::path::Path,
    timeout: Duration,
    what: &str,
    pred: impl Fn(&Event) -> bool,
) -> Vec<Event> {
    let start = Instant::now();
    loop {
        let events = events_of(dir);
        if events.iter().any(&pred) {
            return events;
        }
        assert!(
            start.elapsed() < timeout,
            "no event {what} within {timeout:?} in\n{}",
            events
                .iter()
                .map(|e| format!("{e:?}"))
                .collect::<Vec<_>>()
                .join("\n")
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// What the collector saw.
#[derive(Default)]
pub struct Seen {
    /// Valid poses by seq.
    pub poses: std::collections::BTreeMap<u64, u8>,
    /// Transmitted commands by seq (every one, to find duplicates).
    pub emitted: std::collections::BTreeMap<u64, Vec<Actuation>>,
    /// Commands by (generation, seq).
    pub cmds: std::collections::BTreeMap<(u32, u64), [f64; 4]>,
    /// Largest distance from the hover point (0, 0, 1) while watching.
    pub worst: f64,
    /// Actuations in a failsafe phase (hold, descend, cut).
    pub failsafe: u64,
    /// Of those, the descending and cut ones (a hold of hover thrust excepted).
    pub failsafe_descent: u64,
}

/// Every valid pose `seen` from a second (30 frames) before seq `first` up to seq `last`
/// was answered by exactly one transmitted command (nine in ten of the span's seqs at least
/// were valid poses), and the transmitted seqs of that span are consecutive.
pub fn assert_flown_once_between(seen: &Seen, first: u64, last: u64) {
    let window: Vec<u64> = seen
        .poses
        .iter()
        .filter(|(q, v)| **v == 1 && **q + 30 >= first && **q <= last)
        .map(|(q, _)| *q)
        .collect();
    assert!(
        window.len() as u64 >= (last - first) * 9 / 10,
        "{} valid poses between seq {first} and {last}",
        window.len()
    );
    for q in &window {
        let n = seen.emitted.get(q).map_or(0, Vec::len);
        assert_eq!(n, 1, "pose {q} was transmitted {n} times");
    }
    let sent: Vec<u64> = seen
        .emitted
        .keys()
        .copied()
        .filter(|q| *q + 30 >= first && *q <= last)
        .collect();
    assert_consecutive(&sent, "");
}

/// Drains poses, commands, actuations and truth into `Seen` on its own thread, so that no
/// sample is lost while the test waits on `dualcam swap`.
pub struct Collector {
    seen: Arc<Mutex<Seen>>,
    /// Set to start measuring `worst`.
    pub watch: Arc<AtomicBool>,
    done: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Collector {
    pub fn start(ipc: IpcArgs) -> Self {
        let seen = Arc::new(Mutex::new(Seen::default()));
        let watch = Arc::new(AtomicBool::new(false));
        let done = Arc::new(AtomicBool::new(false));
        let thread = {
            let (seen, watch, done) = (seen.clone(), watch.clone(), done.clone());
            std::thread::spawn(move || {
                let node = NodeBuilder::new()
                    .config(&ipc.config().unwrap())
                    .create::<ipc::Service>()
                    .unwrap();
                let d = &ipc.deployment;
                let poses =
                    open_subscriber::<PoseEstimate>(&node, d, names::POSE, Qos::STREAM, None)
                        .unwrap();
                let cmds =
                    open_subscriber::<ControlCommand>(&node, d, names::COMMAND, Qos::MULTI, None)
                        .unwrap();
                let acts =
                    open_subscriber::<Actuation>(&node, d, names::ACTUATION, Qos::STREAM, None)
                        .unwrap();
                let truth =
                    open_subscriber::<PlantState>(&node, d, names::PLANT, Qos::STREAM, None)
                        .unwrap();
                while !done.load(Ordering::Relaxed) {
                    {
                        let mut s = seen.lock().unwrap();
                        poses.drain(|p| {
                            s.poses.insert(p.trace.seq, p.valid);
                        });
                        acts.drain(|a| {
                            if a.phase >= dualcam_ipc::TransmitterPhase::FailsafeHold as u8 {
                                s.failsafe += 1;
                            }
                            if a.phase >= dualcam_ipc::TransmitterPhase::FailsafeDescend as u8 {
                                s.failsafe_descent += 1;
                            }
                            if a.trace.capture_ns != 0 {
                                s.emitted.entry(a.trace.seq).or_default().push(*a);
                            }
                        });
                        cmds.drain(|c| {
                            s.cmds.insert((c.generation, c.trace.seq), c.u);
                        });
                        let watching = watch.load(Ordering::Relaxed);
                        truth.drain(|p| {
                            if watching {
                                s.worst = s.worst.max(hover_error(p));
                            }
                        });
                    }
                    std::thread::sleep(Duration::from_millis(2));
                }
            })
        };
        Self {
            seen,
            watch,
            done,
            thread: Some(thread),
        }
    }

    /// What it has seen so far (the collector goes on).
    pub fn snapshot(&self) -> std::sync::MutexGuard<'_, Seen> {
        self.seen.lock().unwrap()
    }

    /// Stops the thread (it leaves the run's iceoryx2 world) and returns what it saw.
    pub fn finish(mut self) -> Seen {
        self.done.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.join().unwrap();
        }
        std::mem::take(&mut *self.seen.lock().unwrap())
    }
}

/// A run's heartbeats, read by the test (to wait for a service to produce, not for a time).
pub struct Beats {
    sub: dualcam_runtime::EventSubscriber<dualcam_ipc::Heartbeat>,
    /// Newest `produced` per (instance, pid).
    seen: std::collections::BTreeMap<(String, u32), u64>,
    _node: Node<ipc::Service>,
}

impl Beats {
    /// Subscribes to the heartbeats of the iceoryx2 world `ipc`. Drop it before the world ends.
    pub fn new(ipc: &IpcArgs) -> Self {
        let node = NodeBuilder::new()
            .config(&ipc.config().unwrap())
            .create::<ipc::Service>()
            .unwrap();
        let sub = open_subscriber(
            &node,
            &ipc.deployment,
            names::HEARTBEAT,
            Qos::HEARTBEAT,
            None,
        )
        .unwrap();
        Self {
            sub,
            seen: Default::default(),
            _node: node,
        }
    }

    /// Subscribes to the heartbeats of the run in `dir`. Drop it before the run ends.
    pub fn of_run(dir: &std::path::Path) -> Self {
        Self::new(&ipc_of_run(dir))
    }

    /// Takes every waiting heartbeat into `seen`.
    fn take(&mut self) {
        let seen = &mut self.seen;
        self.sub.drain(|hb| {
            seen.insert((hb.instance_name(), hb.pid), hb.produced);
        });
    }

    /// The newest `produced` seen of process `pid` of `instance` (0 when none yet).
    pub fn produced(&mut self, instance: &str, pid: u32) -> u64 {
        self.take();
        self.seen
            .get(&(instance.to_string(), pid))
            .copied()
            .unwrap_or(0)
    }

    /// Waits until process `pid` of `instance` (any process when `None`) has produced `n`.
    pub fn wait_produced(&mut self, instance: &str, pid: Option<u32>, n: u64, timeout: Duration) {
        wait_until(timeout, &format!("{instance} to produce {n}"), || {
            self.take();
            self.seen
                .iter()
                .any(|((i, p), &c)| i == instance && pid.is_none_or(|q| q == *p) && c >= n)
        });
    }
}

/// Waits until the vehicle of the run `ipc` has held within 5 cm of the hover point (0, 0, 1)
/// for a second: the climb is over, however long the machine made it take.
pub fn wait_for_hover(ipc: &IpcArgs, timeout: Duration) {
    let node = NodeBuilder::new()
        .config(&ipc.config().unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let truth =
        open_subscriber::<PlantState>(&node, &ipc.deployment, names::PLANT, Qos::STREAM, None)
            .unwrap();
    let mut near_since: Option<Instant> = None;
    wait_until(timeout, "the climb to the hover", || {
        let mut e = None;
        truth.drain(|s| e = Some(hover_error(s)));
        match e {
            Some(e) if e > 0.05 => near_since = None,
            Some(_) => {
                near_since.get_or_insert_with(Instant::now);
            }
            None => {}
        }
        near_since.is_some_and(|t| t.elapsed() > Duration::from_secs(1))
    });
}

/// Zenoh's files in /dev/shm (its shared-memory transport's segments).
pub fn zenoh_shm() -> std::collections::BTreeSet<String> {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.ends_with(".zenoh"))
                .collect()
        })
        .unwrap_or_default()
}

/// The last JSON line of a service's log in run `run`: its summary.
pub fn service_summary(run: &std::path::Path, service: &str) -> serde_json::Value {
    let path = run.join("logs").join(format!("{service}.log"));
    let text = std::fs::read_to_string(&path).unwrap_or_default();
    text.lines()
        .rev()
        .find_map(|l| serde_json::from_str(l.trim()).ok())
        .unwrap_or_else(|| panic!("no summary line in {}:\n{text}", path.display()))
}

/// The record of `service` in a run's `summary.json` (its `services` entry).
pub fn service_report<'a>(summary: &'a serde_json::Value, service: &str) -> &'a serde_json::Value {
    summary["services"]
        .as_array()
        .and_then(|a| a.iter().find(|s| s["name"] == service))
        .unwrap_or_else(|| panic!("no service {service} in the summary {summary}"))
}

/// The topics a Foxglove layout names: image and annotation topics, transform topics (as
/// keys), and the topic part of each plot path.
fn collect_topics(v: &serde_json::Value, out: &mut Vec<String>) {
    match v {
        serde_json::Value::String(s) if s.starts_with('/') => {
            let topic = s.split('.').next().unwrap().to_string();
            if !out.contains(&topic) {
                out.push(topic);
            }
        }
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                if k.starts_with('/') && !out.contains(k) {
                    out.push(k.clone());
                }
                collect_topics(x, out);
            }
        }
        serde_json::Value::Array(a) => a.iter().for_each(|x| collect_topics(x, out)),
        _ => {}
    }
}

/// The topics the shipped Foxglove layout (`deploy/foxglove/dualcam-layout.json`) names:
/// what a live view and a recording must both serve for it to open on either.
pub fn layout_topics() -> Vec<String> {
    let layout: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(repo().join("deploy/foxglove/dualcam-layout.json")).unwrap(),
    )
    .expect("the layout is JSON");
    let mut named = Vec::new();
    collect_topics(&layout, &mut named);
    assert!(named.len() >= 8, "{named:?}");
    named
}
