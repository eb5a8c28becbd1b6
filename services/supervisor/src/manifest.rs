//! The launch manifest (TOML), checked whole before anything starts.
//!
//! ```toml
//! [deployment]
//! name = "sim"                  # iceoryx2 deployment: the namespace of every service name
//! heartbeat-deadline-ms = 1000  # default for every service
//! shutdown-timeout-ms = 3000    # SIGTERM, then SIGKILL after this
//! ready-timeout-ms = 10000      # longest wait for a service's first heartbeat
//! failsafe-timeout-ms = 15000   # after a failure: longest wait for the transmitter's cut
//! cpu-dma-latency-us = 0        # optional: hold the CPUs' wake-up latency (PM QoS) this low
//!
//! [[service]]
//! name = "camera-ground"        # unique; also the log file's name
//! binary = "dualcam-camera"     # a bare name is looked up beside `dualcam`
//! args = ["--camera", "ground"] # relative paths in args are relative to the repository;
//!                               # `{run}` becomes the run's directory
//! instance = "camera@ground"    # the heartbeat instance that says the service is alive
//! core = 0                      # optional: pin to this core
//! priority = 40                 # optional: SCHED_FIFO priority 1–99
//! restart = "on-failure"        # always | on-failure | never
//! max-restarts = 5
//! backoff-ms = 200              # first restart delay, doubling each time
//! after = ["tracker-ground"]    # start after these are ready
//! heartbeat-deadline-ms = 500   # optional: overrides the deployment's
//! restart-window-ms = 60000     # failures older than this leave the restart budget
//! critical = true               # ended and not restarted: the set stops as failed
//! ends-set = false              # its successful exit ends the run (a replay's player)
//! host = "ground"               # optional: the host it runs on (a set split across hosts;
//!                               # then every service names one, and `dualcam up MANIFEST
//!                               # --host NAME` starts NAME's part)
//!
//! [record]                      # optional: record every run (as dualcam up --record)
//! frames = "all"                # all | every:N | none (the images; headers always)
//! compress = "zstd"             # none | lz4 | zstd
//! ```
//!
//! Errors name the file, the service and the field: unknown keys, a missing binary, a
//! dependency cycle, a duplicate name, an `after` naming no service, a core this machine does
//! not have, a priority outside 1–99.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use dualcam_schemas::settings::{Compress, FramePolicy};
use serde::Deserialize;

/// `[deployment]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Deployment {
    pub name: String,
    #[serde(default = "default_deadline")]
    pub heartbeat_deadline_ms: u64,
    #[serde(default = "default_shutdown")]
    pub shutdown_timeout_ms: u64,
    #[serde(default = "default_ready")]
    pub ready_timeout_ms: u64,
    /// While the set runs, hold `/dev/cpu_dma_latency` at this bound, µs (see `qos`).
    pub cpu_dma_latency_us: Option<u32>,
    /// After a failure, the longest wait for the transmitter's failsafe to reach its cut
    /// (hold plus descent) before the rest of the set is stopped, ms.
    #[serde(default = "default_failsafe_timeout")]
    pub failsafe_timeout_ms: u64,
    /// After a swap, how long the old generation stays warm in shadow while the new one must
    /// keep the flight envelope (a violation switches back), ms; 0: none, the old one is
    /// stopped at the switch.
    #[serde(default = "default_probation")]
    pub probation_ms: u64,
    /// The flight envelope's bounds (see `envelope`; each defaults to its documented value).
    pub envelope_max_tilt_deg: Option<f64>,
    pub envelope_max_rate_deg_s: Option<f64>,
    pub envelope_max_error_m: Option<f64>,
    pub envelope_max_growth_m_s: Option<f64>,
}

impl Deployment {
    /// The flight envelope: the defaults, with what the manifest sets.
    pub fn envelope(&self) -> crate::envelope::EnvelopeLimits {
        let d = crate::envelope::EnvelopeLimits::default();
        crate::envelope::EnvelopeLimits {
            max_tilt_deg: self.envelope_max_tilt_deg.unwrap_or(d.max_tilt_deg),
            max_rate_deg_s: self.envelope_max_rate_deg_s.unwrap_or(d.max_rate_deg_s),
            max_error_m: self.envelope_max_error_m.unwrap_or(d.max_error_m),
            max_growth_m_s: self.envelope_max_growth_m_s.unwrap_or(d.max_growth_m_s),
        }
    }
}

fn default_probation() -> u64 {
    10_000
}

fn default_failsafe_timeout() -> u64 {
    15_000
}

fn default_deadline() -> u64 {
    1000
}
fn default_shutdown() -> u64 {
    3000
}
fn default_ready() -> u64 {
    10_000
}
fn default_max_restarts() -> u32 {
    5
}
fn default_backoff() -> u64 {
    200
}

/// Restart policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Restart {
    Always,
    OnFailure,
    Never,
}

/// One `[[service]]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct ServiceSpec {
    pub name: String,
    pub binary: String,
    #[serde(default)]
    pub args: Vec<String>,
    pub instance: Option<String>,
    pub core: Option<usize>,
    pub priority: Option<u8>,
    #[serde(default = "default_restart")]
    pub restart: Restart,
    #[serde(default = "default_max_restarts")]
    pub max_restarts: u32,
    #[serde(default = "default_backoff")]
    pub backoff_ms: u64,
    #[serde(default)]
    pub after: Vec<String>,
    pub heartbeat_deadline_ms: Option<u64>,
    /// Failures older than this no longer count against `max_restarts` (the budget decays,
    /// as systemd's StartLimitIntervalSec), ms.
    #[serde(default = "default_restart_window")]
    pub restart_window_ms: u64,
    /// The set cannot fly without it: when it ends and is not restarted (its policy, or its
    /// budget), the set stops as failed.
    #[serde(default = "default_critical")]
    pub critical: bool,
    /// Its successful exit ends the run, as `--duration` would (a replay's player at the
    /// end of its recording).
    #[serde(default)]
    pub ends_set: bool,
    /// The host it runs on, when the set is split across hosts.
    pub host: Option<String>,
    /// Warm standbys kept beside the running process (0 or 1; controllers, the estimator
    /// and the trackers): promoted the moment the active process dies or hangs.
    #[serde(default)]
    pub standby: u32,
    /// For a Python service (`binary = "python"`, its script the first of `args`): the
    /// dualcam service it plays (`controller`), so the supervisor starts, restarts and swaps
    /// it as that one.
    pub role: Option<String>,
}

fn default_restart_window() -> u64 {
    60_000
}
fn default_critical() -> bool {
    true
}

fn default_restart() -> Restart {
    Restart::OnFailure
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct File {
    deployment: Deployment,
    #[serde(default)]
    service: Vec<ServiceSpec>,
    record: Option<RecordSection>,
}

/// `[record]`: record every run of this manifest (as `dualcam up --record`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct RecordSection {
    #[serde(default = "default_frames")]
    frames: String,
    #[serde(default = "default_compress")]
    compress: String,
}

fn default_frames() -> String {
    "all".into()
}
fn default_compress() -> String {
    "zstd".into()
}

/// What a recording keeps (`[record]`, or `dualcam up --record --frames … --compress …`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Record {
    /// Which frames' images.
    pub frames: FramePolicy,
    /// Chunk compression.
    pub compress: Compress,
}

/// A service, checked and resolved.
#[derive(Debug, Clone)]
pub struct Service {
    pub spec: ServiceSpec,
    /// The binary's absolute path (for a Python service, the interpreter).
    pub binary: PathBuf,
    /// A Python service's program (absolute), run by `binary`; its own arguments follow.
    pub script: Option<PathBuf>,
    /// The dualcam binary this service plays (`dualcam-controller`): its binary's file name,
    /// or for a Python service the binary of its `role`. A swap that changes the binary (Rust
    /// to Python and back) keeps it.
    pub role: String,
    /// The heartbeat instance to watch.
    pub instance: String,
    /// The heartbeat deadline, ms.
    pub deadline_ms: u64,
}

impl Service {
    /// A service of `binary`, playing the binary it is.
    pub fn new(spec: ServiceSpec, binary: PathBuf, instance: String, deadline_ms: u64) -> Self {
        let role = binary
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        Self {
            spec,
            binary,
            script: None,
            role,
            instance,
            deadline_ms,
        }
    }

    /// Whether this service plays the binary `name` (by file name, wherever it lies; a
    /// Python service by its role).
    pub fn runs(&self, name: &str) -> bool {
        self.role == name
    }

    /// The program as a user reads it: the binary, or the interpreter and its script.
    pub fn program(&self) -> String {
        match &self.script {
            Some(s) => format!("{} {}", self.binary.display(), s.display()),
            None => self.binary.display().to_string(),
        }
    }

    /// The program and the arguments before the shared ones: the binary, or the interpreter
    /// and its script.
    pub fn command(&self) -> std::process::Command {
        let mut cmd = std::process::Command::new(&self.binary);
        if let Some(s) = &self.script {
            // unbuffered: the service's log lines and its summary reach its log as written
            cmd.arg("-u").arg(s);
        }
        cmd
    }
}

/// The roles a Python service may play, and the binary each stands for: a controller is
/// started, restarted and swapped as `dualcam-controller`; a `service` (a filter between
/// two stages, say) is a process of its own, restarted on its policy.
pub const PYTHON_ROLES: [(&str, &str); 2] = [
    ("controller", "dualcam-controller"),
    ("service", "python-service"),
];

/// Whether a manifest's `binary` names a Python interpreter.
pub fn is_python(binary: &str) -> bool {
    matches!(binary, "python" | "python3")
}

/// The interpreter a Python service runs on: `$DUALCAM_PYTHON`, the repository's virtual
/// environment beside the binaries (`target/pyenv`, where `deploy/setup.sh` installs the
/// `dualcam` package and iceoryx2's binding), else `python3` on the `PATH`.
pub fn python_interpreter(bin_dir: &Path) -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("DUALCAM_PYTHON") {
        return Some(PathBuf::from(p));
    }
    let venv = bin_dir.join("../pyenv/bin/python");
    if venv.is_file() {
        return Some(venv);
    }
    std::env::var_os("PATH").and_then(|path| {
        std::env::split_paths(&path)
            .map(|d| d.join("python3"))
            .find(|p| p.is_file())
    })
}

/// A checked manifest: services in start order.
#[derive(Debug, Clone)]
pub struct Manifest {
    pub path: PathBuf,
    pub text: String,
    pub deployment: Deployment,
    pub services: Vec<Service>,
    /// `[record]`, when the manifest asks for every run to be recorded.
    pub record: Option<Record>,
    /// The host whose part this is ([`Manifest::part`]); `None` for a set on one host.
    pub host: Option<String>,
    /// The other hosts' services ([`Manifest::part`] takes them out of `services`).
    pub remote: Vec<Service>,
}

/// The name the recorder has in a set.
pub const RECORDER: &str = "recorder";

/// The name of the live view's service when `dualcam up --view` adds it.
pub const VIEWER: &str = "viewer";

impl Manifest {
    /// The hosts the services name, sorted (empty for a set on one host).
    pub fn hosts(&self) -> Vec<String> {
        let all: BTreeSet<&str> = self
            .services
            .iter()
            .chain(&self.remote)
            .filter_map(|s| s.spec.host.as_deref())
            .collect();
        all.into_iter().map(str::to_string).collect()
    }

    /// `host`'s part of a set split across hosts: its services, in start order, with every
    /// `after` that names another host's service dropped (a host cannot wait on another's
    /// start; the bridge between them carries the data once both run). The other hosts'
    /// services move to `remote`. A set on one host is refused a `host`, a split one is
    /// refused none: both by name, with what to write instead.
    pub fn part(mut self, host: Option<&str>) -> Result<Manifest, ManifestError> {
        let hosts = self.hosts();
        let refuse = |message: String| ManifestError {
            file: self.path.display().to_string(),
            line: 0,
            service: None,
            key: "host".into(),
            message,
        };
        match host {
            None if hosts.is_empty() => Ok(self),
            None => Err(refuse(format!(
                "the set is split across the hosts {}: start each host's part on that host with `dualcam up {} --host NAME`",
                hosts.join(", "),
                self.path.display()
            ))),
            Some(h) if hosts.is_empty() => Err(refuse(format!(
                "--host {h}: no service names a host, the whole set runs on one; leave out --host"
            ))),
            Some(h) if !hosts.iter().any(|x| x == h) => Err(refuse(format!(
                "--host {h}: the set's hosts are {}; give one of them",
                hosts.join(", ")
            ))),
            Some(h) => {
                let (mine, remote): (Vec<Service>, Vec<Service>) = self
                    .services
                    .into_iter()
                    .partition(|s| s.spec.host.as_deref() == Some(h));
                let here: BTreeSet<String> = mine.iter().map(|s| s.spec.name.clone()).collect();
                self.services = mine
                    .into_iter()
                    .map(|mut s| {
                        s.spec.after.retain(|a| here.contains(a));
                        s
                    })
                    .collect();
                self.remote = remote;
                self.host = Some(h.to_string());
                Ok(self)
            }
        }
    }

    /// Adds the recorder to the set, first (so it records from the start and stops last),
    /// not critical (the vehicle flies on if it fails), restarted on failure. `topics` are
    /// the set's published topics; `attach` the files its arguments name.
    pub fn add_recorder(
        &mut self,
        r: &Record,
        topics: &[String],
        attach: &[String],
        extra: &[String],
        bin_dir: &Path,
    ) -> Result<(), ManifestError> {
        let mut args = vec![
            "--frames".to_string(),
            r.frames.to_string(),
            "--compress".into(),
            r.compress.as_str().into(),
        ];
        if !topics.is_empty() {
            args.push("--topics".into());
            args.push(topics.join(","));
        }
        for a in attach {
            args.push("--attach".into());
            args.push(a.clone());
        }
        args.extend(extra.iter().cloned());
        let (spec, binary) =
            self.observer(RECORDER, "dualcam-recorder", args, bin_dir, "record")?;
        // every other service starts once it is up, so that it records from the first message
        for s in &mut self.services {
            if s.spec.after.is_empty() {
                s.spec.after.push(RECORDER.into());
            }
        }
        self.insert(0, spec, binary);
        Ok(())
    }

    /// Adds the live view (`dualcam-viewer` with `args`) to the end of the set: not critical,
    /// restarted on failure, started with the rest (it waits for nobody and nobody for it).
    pub fn add_viewer(&mut self, args: Vec<String>, bin_dir: &Path) -> Result<(), ManifestError> {
        let (spec, binary) = self.observer(VIEWER, "dualcam-viewer", args, bin_dir, "view")?;
        let at = self.services.len();
        self.insert(at, spec, binary);
        Ok(())
    }

    /// The spec of an observer service added in code (recorder, viewer): not critical (the
    /// vehicle flies on if it fails), and in the background, so slow to beat on a busy
    /// machine without being hung. Refused when the name is taken or the binary is missing.
    fn observer(
        &self,
        name: &str,
        binary: &str,
        args: Vec<String>,
        bin_dir: &Path,
        verb: &str,
    ) -> Result<(ServiceSpec, PathBuf), ManifestError> {
        let refuse = |key: &str, message: String| ManifestError {
            file: self.path.display().to_string(),
            line: 0,
            service: Some(name.into()),
            key: key.into(),
            message,
        };
        if self.services.iter().any(|s| s.spec.name == name) {
            return Err(refuse(
                "name",
                format!("a service is already called {name}; rename it to {verb} this set"),
            ));
        }
        let binary = bin_dir.join(binary);
        if !binary.is_file() {
            return Err(refuse(
                "binary",
                format!(
                    "{} does not exist (build the workspace: cargo build --release --workspace --bins)",
                    binary.display()
                ),
            ));
        }
        let mut spec = ServiceSpec::new(name, &binary, args, name);
        spec.critical = false;
        spec.heartbeat_deadline_ms = Some(self.deployment.heartbeat_deadline_ms.max(5000));
        Ok((spec, binary))
    }

    /// Inserts a service built in code (not read from the file) at `index` of the start
    /// order; its `after` must name services before it.
    pub fn insert(&mut self, index: usize, spec: ServiceSpec, binary: PathBuf) {
        let instance = spec.instance.clone().unwrap_or_else(|| spec.name.clone());
        let deadline_ms = spec
            .heartbeat_deadline_ms
            .unwrap_or(self.deployment.heartbeat_deadline_ms);
        self.services.insert(
            index.min(self.services.len()),
            Service::new(spec, binary, instance, deadline_ms),
        );
    }
}

impl ServiceSpec {
    /// A service with the manifest's defaults (restarted on failure, critical).
    pub fn new(name: &str, binary: &Path, args: Vec<String>, instance: &str) -> Self {
        Self {
            name: name.into(),
            binary: binary.display().to_string(),
            args,
            instance: Some(instance.into()),
            core: None,
            priority: None,
            restart: default_restart(),
            max_restarts: default_max_restarts(),
            backoff_ms: default_backoff(),
            after: Vec::new(),
            heartbeat_deadline_ms: None,
            restart_window_ms: default_restart_window(),
            critical: default_critical(),
            ends_set: false,
            host: None,
            standby: 0,
            role: None,
        }
    }
}

/// The binaries a warm standby can be kept for: a second process beside the active one
/// takes the same inputs (a device, a serial port or a listening socket could not be opened
/// twice).
pub const STANDBY_BINARIES: [&str; 3] =
    ["dualcam-controller", "dualcam-estimator", "dualcam-tracker"];

/// Where bare binary names are looked up: beside the running executable.
pub fn binary_dir() -> Option<PathBuf> {
    std::env::current_exe()
        .ok()?
        .parent()
        .map(Path::to_path_buf)
}

/// A manifest that cannot be used: the file, the line, the service and key when there are
/// ones, and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("manifest {file}:{line}: {}{key}{}{message}", service.as_ref().map_or(String::new(), |s| format!("service {s:?}: ")), if key.is_empty() { "" } else { ": " })]
pub struct ManifestError {
    /// The manifest file.
    pub file: String,
    /// 1-based line; 0 for the file as a whole.
    pub line: usize,
    /// The `[[service]]` the error is in, if it is in one.
    pub service: Option<String>,
    /// The key (`deployment.ready-timeout-ms`, `binary`), or empty.
    pub key: String,
    /// What is wrong and what to write instead.
    pub message: String,
}

/// Reads and checks a manifest; `bin_dir` is where bare binary names are found.
pub fn load(path: &Path, bin_dir: &Path) -> Result<Manifest, ManifestError> {
    let text = std::fs::read_to_string(path).map_err(|e| ManifestError {
        file: path.display().to_string(),
        line: 0,
        service: None,
        key: String::new(),
        message: format!("cannot read it: {e}"),
    })?;
    parse(path, &text, bin_dir)
}

/// Parses and checks a manifest text.
pub fn parse(path: &Path, text: &str, bin_dir: &Path) -> Result<Manifest, ManifestError> {
    let shown = path.display().to_string();
    let file: File = dualcam_model::config::parse(text, &shown).map_err(|e| ManifestError {
        file: e.file,
        line: e.line,
        service: None,
        key: e.key,
        message: e.message,
    })?;
    // an error in a [[service]], at the line of its key (or of its header)
    let err = |service: &str, field: &str, msg: String| {
        let i = file
            .service
            .iter()
            .position(|s| s.name == service)
            .unwrap_or(0);
        ManifestError {
            file: shown.clone(),
            line: dualcam_model::config::line_of(text, &format!("service[{i}].{field}")),
            service: Some(service.to_string()),
            key: field.to_string(),
            message: msg,
        }
    };
    // an error of the file or its [deployment]
    let whole = |key: &str, msg: String| ManifestError {
        file: shown.clone(),
        line: dualcam_model::config::line_of(text, key),
        service: None,
        key: key.to_string(),
        message: msg,
    };
    dualcam_runtime::validate_name("deployment.name", &file.deployment.name)
        .map_err(|e| whole("deployment.name", e.to_string()))?;
    if file.service.is_empty() {
        return Err(whole("", "no [[service]]".into()));
    }
    // the deployment name goes into every iceoryx2 file name, with the supervisor's pid and
    // a random tag: keep the whole within iceoryx2's limits
    if file.deployment.name.len() > MAX_DEPLOYMENT_LEN {
        return Err(whole(
            "deployment.name",
            format!(
                "{:?} is {} characters; use at most {MAX_DEPLOYMENT_LEN}",
                file.deployment.name,
                file.deployment.name.len()
            ),
        ));
    }
    if file.service.len() > dualcam_ipc::MAX_SERVICES {
        return Err(whole(
            "",
            format!(
                "{} services; a set holds at most {} (the status table's size)",
                file.service.len(),
                dualcam_ipc::MAX_SERVICES
            ),
        ));
    }
    let d = &file.deployment;
    for (field, v, lo, hi) in [
        (
            "heartbeat-deadline-ms",
            d.heartbeat_deadline_ms,
            100,
            60_000,
        ),
        ("shutdown-timeout-ms", d.shutdown_timeout_ms, 10, 600_000),
        ("ready-timeout-ms", d.ready_timeout_ms, 100, 600_000),
        ("failsafe-timeout-ms", d.failsafe_timeout_ms, 0, 600_000),
        ("probation-ms", d.probation_ms, 0, 600_000),
    ] {
        if !(lo..=hi).contains(&v) {
            return Err(whole(
                &format!("deployment.{field}"),
                format!("{v} must be {lo}..={hi}"),
            ));
        }
    }
    for (field, v, lo, hi) in [
        ("envelope-max-tilt-deg", d.envelope_max_tilt_deg, 1.0, 80.0),
        (
            "envelope-max-rate-deg-s",
            d.envelope_max_rate_deg_s,
            1.0,
            2000.0,
        ),
        ("envelope-max-error-m", d.envelope_max_error_m, 0.01, 100.0),
        (
            "envelope-max-growth-m-s",
            d.envelope_max_growth_m_s,
            0.01,
            100.0,
        ),
    ] {
        if let Some(v) = v
            && !(lo..=hi).contains(&v)
        {
            return Err(whole(
                &format!("deployment.{field}"),
                format!("{v} must be {lo}..={hi}"),
            ));
        }
    }
    let cores = core_affinity::get_core_ids().map_or(0, |c| c.len());
    let mut names = BTreeSet::new();
    let mut services = BTreeMap::new();
    for s in &file.service {
        if s.name.is_empty()
            || !s
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '@')
        {
            return Err(err(
                &s.name,
                "name",
                "use letters, digits, -, _ and @".into(),
            ));
        }
        if s.name.len() > dualcam_ipc::NAME_BYTES {
            return Err(err(
                &s.name,
                "name",
                format!(
                    "{} characters; use at most {} (it travels in the status table)",
                    s.name.len(),
                    dualcam_ipc::NAME_BYTES
                ),
            ));
        }
        if let Some(i) = &s.instance
            && (i.is_empty() || i.len() > dualcam_ipc::NAME_BYTES || i.contains('\0'))
        {
            return Err(err(
                &s.name,
                "instance",
                format!("{i:?}: 1 to {} characters, no NUL", dualcam_ipc::NAME_BYTES),
            ));
        }
        if let Some(a) = s.args.iter().find(|a| a.contains('\0')) {
            return Err(err(
                &s.name,
                "args",
                format!("{a:?} holds a NUL byte, which no process argument can carry"),
            ));
        }
        if !names.insert(s.name.clone()) {
            return Err(err(&s.name, "name", "defined twice".into()));
        }
        if let Some(h) = &s.host
            && !valid_host(h)
        {
            return Err(err(
                &s.name,
                "host",
                format!("{h:?}: a host is 1 to 32 of letters, digits and -"),
            ));
        }
        if s.host.is_none()
            && let Some(other) = file.service.iter().find(|o| o.host.is_some())
        {
            return Err(err(
                &s.name,
                "host",
                format!(
                    "service {:?} names its host, so the set is split across hosts: name this one's host too",
                    other.name
                ),
            ));
        }
        let python = python_service(s, bin_dir).map_err(|(key, msg)| err(&s.name, key, msg))?;
        let binary = if let Some((interpreter, _, _)) = &python {
            interpreter.clone()
        } else if s.binary.contains('/') {
            PathBuf::from(&s.binary)
        } else {
            bin_dir.join(&s.binary)
        };
        if python.is_none() && s.role.is_some() {
            return Err(err(
                &s.name,
                "role",
                format!(
                    "a role is for a Python service (binary = \"python\"); {} plays itself: drop the role",
                    s.binary
                ),
            ));
        }
        if !binary.is_file() {
            return Err(err(
                &s.name,
                "binary",
                format!(
                    "{} does not exist (build the workspace: cargo build --release --workspace --bins)",
                    binary.display()
                ),
            ));
        }
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&binary).map_or(0, |m| m.permissions().mode());
            if mode & 0o111 == 0 {
                return Err(err(
                    &s.name,
                    "binary",
                    format!("{} is not executable (chmod +x it)", binary.display()),
                ));
            }
        }
        if let Some(c) = s.core
            && c >= cores
        {
            return Err(err(
                &s.name,
                "core",
                format!(
                    "core {c} does not exist; this machine has cores 0..{}",
                    cores.saturating_sub(1)
                ),
            ));
        }
        if let Some(p) = s.priority
            && !(1..=99).contains(&p)
        {
            return Err(err(
                &s.name,
                "priority",
                format!("{p}: SCHED_FIFO priorities are 1..=99"),
            ));
        }
        if s.max_restarts > 1000 || s.backoff_ms == 0 || s.backoff_ms > 60_000 {
            return Err(err(
                &s.name,
                "max-restarts/backoff-ms",
                "max-restarts at most 1000, backoff-ms 1..=60000".into(),
            ));
        }
        if !(1_000..=86_400_000).contains(&s.restart_window_ms) {
            return Err(err(
                &s.name,
                "restart-window-ms",
                format!("{}: must be 1000..=86400000 (a day)", s.restart_window_ms),
            ));
        }
        let deadline_ms = s
            .heartbeat_deadline_ms
            .unwrap_or(file.deployment.heartbeat_deadline_ms);
        if !(100..=60_000).contains(&deadline_ms) {
            return Err(err(
                &s.name,
                "heartbeat-deadline-ms",
                format!("{deadline_ms}: must be 100..=60000 (heartbeats come every 100 ms)"),
            ));
        }
        if s.standby > 1 {
            return Err(err(
                &s.name,
                "standby",
                format!(
                    "{}: one warm standby per service is kept (standby = 1)",
                    s.standby
                ),
            ));
        }
        if s.standby == 1 {
            let file = match &python {
                Some((_, _, role)) => role,
                None => binary.file_name().and_then(|f| f.to_str()).unwrap_or(""),
            };
            if !STANDBY_BINARIES.contains(&file) {
                return Err(err(
                    &s.name,
                    "standby",
                    format!(
                        "{file} cannot have a warm standby (only {}): a device or a link is opened once, so restart it instead",
                        STANDBY_BINARIES.join(", ")
                    ),
                ));
            }
            if s.restart == Restart::Never {
                return Err(err(
                    &s.name,
                    "standby",
                    "a standby replaces a process that ends, and restart = \"never\" says it must not be replaced; drop one of the two".into(),
                ));
            }
        }
        let instance = s.instance.clone().unwrap_or_else(|| s.name.clone());
        let mut service = Service::new(s.clone(), binary.clone(), instance.clone(), deadline_ms);
        if let Some((_, script, role)) = python {
            // the script is the program, not an argument: a swap or a restart keeps it apart
            service.spec.args.remove(0);
            service.script = Some(script);
            service.role = role.to_string();
        }
        let file = service.role.as_str();
        if let Some(want) = expected_instance(file, &service.spec.args)
            && want != instance
        {
            return Err(err(
                &s.name,
                "instance",
                format!(
                    "{instance:?}: {file} with these args sends its heartbeat as {want:?}; set instance = {want:?} (else the supervisor waits for a heartbeat that never comes)"
                ),
            ));
        }
        services.insert(s.name.clone(), service);
    }
    for s in &file.service {
        for a in &s.after {
            if !services.contains_key(a) {
                return Err(err(
                    &s.name,
                    "after",
                    format!("{a:?} is not a service of this manifest"),
                ));
            }
        }
    }
    // topological order (Kahn), keeping file order among the ready ones; a cycle is an error
    let mut order = Vec::new();
    let mut done: BTreeSet<String> = BTreeSet::new();
    while order.len() < file.service.len() {
        let next = file
            .service
            .iter()
            .find(|s| !done.contains(&s.name) && s.after.iter().all(|a| done.contains(a)));
        match next {
            Some(s) => {
                done.insert(s.name.clone());
                order.push(services[&s.name].clone());
            }
            None => {
                return Err(whole(
                    "",
                    format!(
                        "the `after` dependencies form a cycle: {}",
                        find_cycle(&file.service, &done).join(" → ")
                    ),
                ));
            }
        }
    }
    let record = match &file.record {
        None => None,
        Some(r) => Some(Record {
            frames: r
                .frames
                .parse()
                .map_err(|e: String| whole("record.frames", e))?,
            compress: r
                .compress
                .parse()
                .map_err(|e: String| whole("record.compress", e))?,
        }),
    };
    Ok(Manifest {
        path: path.to_path_buf(),
        text: text.to_string(),
        deployment: file.deployment,
        services: order,
        record,
        host: None,
        remote: Vec::new(),
    })
}

/// A Python service's interpreter, its script (absolute) and the binary its role plays.
type PythonService = (PathBuf, PathBuf, &'static str);

/// A Python service's interpreter, script and role; `None` for any other binary; the key and
/// the reason when it cannot run.
fn python_service(
    s: &ServiceSpec,
    bin_dir: &Path,
) -> Result<Option<PythonService>, (&'static str, String)> {
    if !is_python(&s.binary) {
        return Ok(None);
    }
    let interpreter = python_interpreter(bin_dir).ok_or((
        "binary",
        "no Python interpreter: run deploy/setup.sh (it makes target/pyenv) or set DUALCAM_PYTHON"
            .to_string(),
    ))?;
    if !interpreter.is_file() {
        return Err((
            "binary",
            format!(
                "the Python interpreter {} does not exist (DUALCAM_PYTHON names it, or run deploy/setup.sh for target/pyenv)",
                interpreter.display()
            ),
        ));
    }
    let script = s.args.first().filter(|a| a.ends_with(".py")).ok_or((
        "args",
        "a Python service's first argument is its script (args = [\"python/examples/pd.py\", …])"
            .to_string(),
    ))?;
    let path = std::path::absolute(script).map_err(|e| ("args", format!("{script}: {e}")))?;
    if !path.is_file() {
        return Err((
            "args",
            format!("the script {} does not exist", path.display()),
        ));
    }
    let roles = || PYTHON_ROLES.map(|(r, _)| r).join(", ");
    let role = match s.role.as_deref() {
        None => {
            return Err((
                "role",
                format!(
                    "a Python service names the service it plays: role = one of {}",
                    roles()
                ),
            ));
        }
        Some(r) => PYTHON_ROLES
            .iter()
            .find(|(name, _)| *name == r)
            .map(|(_, b)| *b)
            .ok_or((
                "role",
                format!("{r:?} is not a role a Python service plays ({})", roles()),
            ))?,
    };
    Ok(Some((interpreter, path, role)))
}

/// A host's name: 1 to 32 of `[A-Za-z0-9-]` (it goes into Zenoh keys and status tables).
pub fn valid_host(h: &str) -> bool {
    !h.is_empty() && h.len() <= 32 && h.chars().all(|c| c.is_ascii_alphanumeric() || c == '-')
}

/// The heartbeat instance a dualcam service binary uses with `args` (`None` for other
/// binaries, whose instance the manifest must give).
pub fn expected_instance(binary: &str, args: &[String]) -> Option<String> {
    let value = |flag: &str| -> Option<String> {
        args.iter().enumerate().find_map(|(i, a)| {
            if a == flag {
                args.get(i + 1).cloned()
            } else {
                a.strip_prefix(&format!("{flag}=")).map(str::to_string)
            }
        })
    };
    match binary {
        "dualcam-camera" => Some(format!("camera@{}", value("--camera")?)),
        "dualcam-tracker" => Some(format!("tracker@{}", value("--camera")?)),
        "dualcam-controller" => Some(format!(
            "controller@{}",
            value("--generation").unwrap_or_else(|| "1".into())
        )),
        "dualcam-transmitter" => Some(value("--instance").unwrap_or_else(|| "transmitter".into())),
        "dualcam-estimator" => Some("estimator".into()),
        "dualcam-plant" => Some("plant".into()),
        "dualcam-robot" => Some("robot".into()),
        "dualcam-recorder" => Some("recorder".into()),
        "dualcam-player" => Some("player".into()),
        "dualcam-viewer" => Some("viewer".into()),
        "dualcam-bridge" => Some(format!("bridge@{}", value("--host")?)),
        _ => None,
    }
}

/// The longest deployment name: iceoryx2's prefix holds it with the pid and a random tag.
pub const MAX_DEPLOYMENT_LEN: usize = 24;

/// One cycle among the services not yet ordered (`done` holds the ordered ones), as names,
/// the first repeated at the end: following any unordered service's first unordered `after`
/// must come back to a service already on the path.
fn find_cycle(services: &[ServiceSpec], done: &BTreeSet<String>) -> Vec<String> {
    let by_name: BTreeMap<&str, &ServiceSpec> =
        services.iter().map(|s| (s.name.as_str(), s)).collect();
    let Some(mut cur) = services.iter().find(|s| !done.contains(&s.name)) else {
        return Vec::new();
    };
    let mut path: Vec<&str> = Vec::new();
    loop {
        if let Some(at) = path.iter().position(|n| *n == cur.name) {
            let mut cycle: Vec<String> = path[at..].iter().map(|n| n.to_string()).collect();
            cycle.push(cur.name.clone());
            return cycle;
        }
        path.push(&cur.name);
        let Some(next) = cur
            .after
            .iter()
            .find(|a| !done.contains(*a))
            .and_then(|a| by_name.get(a.as_str()))
        else {
            return path.iter().map(|n| n.to_string()).collect();
        };
        cur = next;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bin_dir() -> tempfile::TempDir {
        let d = tempfile::tempdir().unwrap();
        use std::os::unix::fs::PermissionsExt;
        for b in ["a", "b", "dualcam-camera", "dualcam-tracker"] {
            std::fs::write(d.path().join(b), "").unwrap();
            std::fs::set_permissions(d.path().join(b), std::fs::Permissions::from_mode(0o755))
                .unwrap();
        }
        std::fs::write(d.path().join("noexec"), "").unwrap();
        d
    }

    const HEAD: &str = "[deployment]\nname = \"t\"\n";

    #[test]
    fn services_come_in_dependency_order() {
        let d = bin_dir();
        let text = format!(
            "{HEAD}[[service]]\nname = \"x\"\nbinary = \"a\"\nafter = [\"y\"]\n[[service]]\nname = \"y\"\nbinary = \"b\"\n"
        );
        let m = parse(Path::new("m.toml"), &text, d.path()).unwrap();
        let order: Vec<&str> = m.services.iter().map(|s| s.spec.name.as_str()).collect();
        assert_eq!(order, ["y", "x"]);
        assert_eq!(m.services[0].deadline_ms, 1000);
    }

    #[test]
    fn a_split_set_starts_each_hosts_part_and_refuses_a_missing_host() {
        let d = bin_dir();
        let text = format!(
            "{HEAD}[[service]]\nname = \"x\"\nbinary = \"a\"\nhost = \"ground\"\n\
             [[service]]\nname = \"y\"\nbinary = \"b\"\nhost = \"vehicle\"\nafter = [\"x\"]\n\
             [[service]]\nname = \"z\"\nbinary = \"b\"\nhost = \"ground\"\nafter = [\"x\", \"y\"]\n"
        );
        let m = parse(Path::new("m.toml"), &text, d.path()).unwrap();
        assert_eq!(m.hosts(), ["ground", "vehicle"]);
        let g = m.clone().part(Some("ground")).unwrap();
        let names: Vec<&str> = g.services.iter().map(|s| s.spec.name.as_str()).collect();
        assert_eq!(names, ["x", "z"]);
        // z waits for x (same host), not for y (the vehicle's)
        assert_eq!(g.services[1].spec.after, ["x"]);
        assert_eq!(g.remote.len(), 1);
        assert_eq!(g.host.as_deref(), Some("ground"));
        let v = m.clone().part(Some("vehicle")).unwrap();
        assert_eq!(v.services.len(), 1);
        assert!(v.services[0].spec.after.is_empty());
        let e = m.clone().part(None).unwrap_err().to_string();
        assert!(
            e.contains("ground, vehicle") && e.contains("--host NAME"),
            "{e}"
        );
        let e = m.part(Some("moon")).unwrap_err().to_string();
        assert!(
            e.contains("--host moon") && e.contains("ground, vehicle"),
            "{e}"
        );
        // one host: --host is refused
        let one = format!("{HEAD}[[service]]\nname = \"x\"\nbinary = \"a\"\n");
        let m = parse(Path::new("m.toml"), &one, d.path()).unwrap();
        assert!(m.hosts().is_empty());
        assert!(m.clone().part(None).is_ok());
        assert!(
            m.part(Some("ground"))
                .unwrap_err()
                .to_string()
                .contains("leave out --host")
        );
    }

    #[test]
    fn a_standby_is_kept_only_for_what_can_run_twice() {
        let d = bin_dir();
        let svc = |binary: &str, extra: &str| {
            format!("{HEAD}[[service]]\nname = \"x\"\nbinary = \"{binary}\"\n{extra}")
        };
        let m = parse(
            Path::new("m.toml"),
            &svc("dualcam-tracker", "standby = 1\n"),
            d.path(),
        )
        .unwrap();
        assert_eq!(m.services[0].spec.standby, 1);
        let m = parse(Path::new("m.toml"), &svc("a", ""), d.path()).unwrap();
        assert_eq!(m.services[0].spec.standby, 0, "none unless asked");
        for (text, want) in [
            (
                svc("dualcam-camera", "standby = 1\n"),
                "dualcam-camera cannot have a warm standby",
            ),
            (
                svc("dualcam-tracker", "standby = 2\n"),
                "one warm standby per service",
            ),
            (
                svc("dualcam-tracker", "standby = 1\nrestart = \"never\"\n"),
                "restart = \"never\"",
            ),
        ] {
            let e = parse(Path::new("m.toml"), &text, d.path())
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("service \"x\": standby") && e.contains(want),
                "{e}"
            );
        }
    }

    #[test]
    fn errors_name_the_file_service_and_field() {
        let d = bin_dir();
        let cases = [
            (
                format!("{HEAD}[[service]]\nname = \"x\"\nbinary = \"a\"\ncolour = 1\n"),
                "unknown field `colour`",
            ),
            (
                format!("{HEAD}[[service]]\nname = \"x\"\nbinary = \"zz\"\n"),
                "service \"x\": binary",
            ),
            (
                format!(
                    "{HEAD}[[service]]\nname = \"x\"\nbinary = \"a\"\n[[service]]\nname = \"x\"\nbinary = \"b\"\n"
                ),
                "defined twice",
            ),
            (
                format!(
                    "{HEAD}[[service]]\nname = \"x\"\nbinary = \"a\"\nafter = [\"y\"]\n[[service]]\nname = \"y\"\nbinary = \"b\"\nafter = [\"x\"]\n"
                ),
                "cycle: x → y → x",
            ),
            (
                format!("{HEAD}[[service]]\nname = \"x\"\nbinary = \"a\"\nafter = [\"q\"]\n"),
                "service \"x\": after",
            ),
            (
                format!("{HEAD}[[service]]\nname = \"x\"\nbinary = \"a\"\ncore = 9999\n"),
                "core 9999 does not exist",
            ),
            (
                format!("{HEAD}[[service]]\nname = \"x\"\nbinary = \"a\"\npriority = 0\n"),
                "priority",
            ),
            (
                format!(
                    "{HEAD}[[service]]\nname = \"x\"\nbinary = \"a\"\nrestart = \"sometimes\"\n"
                ),
                "unknown variant",
            ),
            (HEAD.to_string(), "no [[service]]"),
            (
                format!("{HEAD}[[service]]\nname = \"x\"\nbinary = \"noexec\"\n"),
                ":5: service \"x\": binary: ",
            ),
            (
                format!("{HEAD}[[service]]\nname = \"x\"\nbinary = \"noexec\"\n"),
                "is not executable",
            ),
            (
                format!("{HEAD}[[service]]\nname = \"x\"\nbinary = \"a\"\nargs = [\"a\\u0000b\"]\n"),
                "NUL",
            ),
            (
                format!("{HEAD}[[service]]\nname = \"{}\"\nbinary = \"a\"\n", "n".repeat(300)),
                "use at most 32",
            ),
            (
                "[deployment]\nname = \"a-very-long-deployment-name-x\"\n[[service]]\nname = \"x\"\nbinary = \"a\"\n".to_string(),
                "deployment.name",
            ),
            (
                "[deployment]\nname = \"t\"\nready-timeout-ms = 0\n[[service]]\nname = \"x\"\nbinary = \"a\"\n".to_string(),
                "bad.toml:3: deployment.ready-timeout-ms: 0",
            ),
            (
                "[deployment]\nname = \"t\"\nshutdown-timeout-ms = 9200000000000000000\n[[service]]\nname = \"x\"\nbinary = \"a\"\n".to_string(),
                "deployment.shutdown-timeout-ms",
            ),
            (
                format!("{HEAD}[[service]]\nname = \"x\"\nbinary = \"a\"\nrestart-window-ms = 0\n"),
                "restart-window-ms",
            ),
            (
                format!("{HEAD}[[service]]\nname = \"x\"\nbinary = \"a\"\nhost = \"gr ound\"\n"),
                "service \"x\": host: \"gr ound\"",
            ),
            (
                format!(
                    "{HEAD}[[service]]\nname = \"x\"\nbinary = \"a\"\nhost = \"g\"\n[[service]]\nname = \"y\"\nbinary = \"b\"\n"
                ),
                "service \"y\": host: service \"x\" names its host",
            ),
            (
                format!("{HEAD}[[service]]\nname = \"cam\"\nbinary = \"dualcam-camera\"\nargs = [\"--camera\", \"ground\"]\n"),
                "set instance = \"camera@ground\"",
            ),
        ];
        for (text, want) in cases {
            let e = parse(Path::new("bad.toml"), &text, d.path())
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("manifest bad.toml") && e.contains(want),
                "{text}\n→ {e}"
            );
        }
    }
}
