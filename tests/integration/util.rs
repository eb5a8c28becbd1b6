//! Helpers of the integration tests.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use dualcam_runtime::IpcArgs;
use dualcam_runtime::child::ChildGuard;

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
