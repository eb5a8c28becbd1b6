//! Command-line arguments every service shares: where its iceoryx2 resources live, and
//! which core and priority it runs at. Each value is checked where it is parsed, so a bad
//! one ends the process with a message naming the value and the allowed range.

use std::path::PathBuf;

use iceoryx2::prelude::*;

use crate::RuntimeError;

/// Longest deployment name or prefix accepted.
pub const MAX_NAME_LEN: usize = 40;

/// Where a process's iceoryx2 resources live. Two deployments (or two tests) with different
/// values never see each other's services.
#[derive(Debug, Clone, clap::Args)]
pub struct IpcArgs {
    /// Deployment name: the namespace of every service name (`dualcam/<deployment>/…`).
    #[arg(long, env = "DUALCAM_DEPLOYMENT", default_value = "default", value_parser = parse_name)]
    pub deployment: String,

    /// iceoryx2 root directory for service and node records (absolute path).
    #[arg(long, env = "DUALCAM_IOX_ROOT", default_value = "/tmp/iceoryx2/", value_parser = parse_root)]
    pub iox_root: PathBuf,

    /// Prefix of every iceoryx2 file in /dev/shm and the root ([A-Za-z0-9_.-], up to 40).
    #[arg(long, env = "DUALCAM_IOX_PREFIX", default_value = "iox2_dualcam_", value_parser = parse_name)]
    pub iox_prefix: String,
}

impl Default for IpcArgs {
    fn default() -> Self {
        Self {
            deployment: "default".into(),
            iox_root: PathBuf::from("/tmp/iceoryx2/"),
            iox_prefix: "iox2_dualcam_".into(),
        }
    }
}

impl IpcArgs {
    /// Arguments for an isolated run: deployment `name`, its own prefix, and `root`.
    pub fn isolated(name: &str, root: PathBuf) -> Self {
        Self {
            deployment: name.into(),
            iox_root: root,
            iox_prefix: format!("iox2_dc{name}_"),
        }
    }

    /// The root directory, with a trailing slash as iceoryx2 expects.
    pub fn root_path(&self) -> String {
        let mut s = self.iox_root.to_string_lossy().into_owned();
        if !s.ends_with('/') {
            s.push('/');
        }
        s
    }

    /// The prefix.
    pub fn prefix(&self) -> &str {
        &self.iox_prefix
    }

    /// The arguments as they would be passed to a child process.
    pub fn to_args(&self) -> Vec<String> {
        vec![
            "--deployment".into(),
            self.deployment.clone(),
            "--iox-root".into(),
            self.root_path(),
            "--iox-prefix".into(),
            self.iox_prefix.clone(),
        ]
    }

    /// The iceoryx2 configuration: defaults with this prefix and root.
    pub fn config(&self) -> Result<Config, RuntimeError> {
        validate_name("deployment", &self.deployment)?;
        validate_name("iceoryx2 prefix", &self.iox_prefix)?;
        let mut config = Config::default();
        config.global.prefix = FileName::new(self.iox_prefix.as_bytes()).map_err(|e| {
            RuntimeError::InvalidArgument(format!(
                "iceoryx2 prefix {:?} is not a valid file name ({e:?})",
                self.iox_prefix
            ))
        })?;
        let root = self.root_path();
        let path = Path::new(root.as_bytes()).map_err(|e| {
            RuntimeError::InvalidArgument(format!(
                "iceoryx2 root {root:?} is not a valid path ({e:?})"
            ))
        })?;
        config.global.set_root_path(&path);
        Ok(config)
    }
}

/// Checks a deployment name or prefix: 1 to 40 of `[A-Za-z0-9_.-]`.
pub fn validate_name(what: &str, s: &str) -> Result<(), RuntimeError> {
    let ok_char = |c: char| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.');
    if s.is_empty() || s.len() > MAX_NAME_LEN || !s.chars().all(ok_char) {
        return Err(RuntimeError::InvalidArgument(format!(
            "{what} {s:?} is invalid: use 1 to {MAX_NAME_LEN} characters of A-Z a-z 0-9 _ . -"
        )));
    }
    Ok(())
}

/// The longest duration any command takes in seconds: a year.
pub const MAX_SECONDS: f64 = 31_536_000.0;

/// A clap value parser for a duration in seconds: a finite number in (0, a year].
pub fn parse_seconds(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a number of seconds"))?;
    if !(v.is_finite() && v > 0.0 && v <= MAX_SECONDS) {
        return Err(format!(
            "{s}: give a number of seconds above 0 and at most {MAX_SECONDS} (a year)"
        ));
    }
    Ok(v)
}

/// A clap value parser for a duration in milliseconds: a finite number in [0, an hour].
pub fn parse_millis(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a number of milliseconds"))?;
    if !(v.is_finite() && (0.0..=3_600_000.0).contains(&v)) {
        return Err(format!(
            "{s}: give a number of milliseconds from 0 to 3600000 (an hour)"
        ));
    }
    Ok(v)
}

fn parse_name(s: &str) -> Result<String, String> {
    validate_name("value", s).map_err(|e| e.to_string())?;
    Ok(s.to_string())
}

fn parse_root(s: &str) -> Result<PathBuf, String> {
    let p = PathBuf::from(s);
    if !p.is_absolute() {
        return Err(format!("{s:?} is not an absolute path"));
    }
    if s.len() > 200 || p.components().any(|c| c == std::path::Component::ParentDir) {
        return Err(format!(
            "{s:?}: use an absolute path of at most 200 bytes without '..'"
        ));
    }
    Ok(p)
}

/// Core and real-time priority of a service.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RtArgs {
    /// Pin the process to this core (0 .. number of cores − 1).
    #[arg(long, value_parser = parse_core)]
    pub core: Option<usize>,

    /// Run under SCHED_FIFO at this priority (1..=99).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=99))]
    pub priority: Option<u8>,
}

impl RtArgs {
    /// Checks the values again (for callers that build `RtArgs` without clap).
    pub fn validate(&self) -> Result<(), RuntimeError> {
        if let Some(core) = self.core {
            parse_core(&core.to_string()).map_err(RuntimeError::InvalidArgument)?;
        }
        if let Some(p) = self.priority
            && !(1..=99).contains(&p)
        {
            return Err(RuntimeError::InvalidArgument(format!(
                "priority {p} is out of range: SCHED_FIFO priorities are 1..=99"
            )));
        }
        Ok(())
    }

    /// The arguments as they would be passed to a child process.
    pub fn to_args(&self) -> Vec<String> {
        let mut v = Vec::new();
        if let Some(c) = self.core {
            v.extend(["--core".to_string(), c.to_string()]);
        }
        if let Some(p) = self.priority {
            v.extend(["--priority".to_string(), p.to_string()]);
        }
        v
    }
}

/// Number of cores this process may run on.
pub fn core_count() -> usize {
    core_affinity::get_core_ids().map_or(1, |v| v.len().max(1))
}

fn parse_core(s: &str) -> Result<usize, String> {
    let n = core_count();
    let core: usize = s.parse().map_err(|_| {
        format!(
            "{s:?} is not a core number (this machine has cores 0..={})",
            n - 1
        )
    })?;
    if core >= n {
        return Err(format!(
            "core {core} does not exist (this machine has {n}: 0..={})",
            n - 1
        ));
    }
    Ok(core)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_are_bounded_finite_numbers() {
        assert_eq!(parse_seconds("2.5"), Ok(2.5));
        for bad in ["1e300", "inf", "NaN", "-1", "0", "x"] {
            assert!(parse_seconds(bad).is_err(), "{bad}");
        }
        assert_eq!(parse_millis("0"), Ok(0.0));
        for bad in ["1e300", "-0.5", "nan", "3600001"] {
            assert!(parse_millis(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn names_are_checked() {
        assert!(validate_name("d", "sim-1.a_b").is_ok());
        assert!(validate_name("d", "").is_err());
        assert!(validate_name("d", "has/slash").is_err());
        assert!(validate_name("d", &"x".repeat(41)).is_err());
    }

    #[test]
    fn cores_beyond_the_machine_are_refused() {
        let n = core_count();
        assert!(parse_core("0").is_ok());
        let err = parse_core(&n.to_string()).unwrap_err();
        assert!(err.contains("does not exist"), "{err}");
        assert!(parse_core("-1").is_err());
    }

    #[test]
    fn root_must_be_absolute_without_parent_components() {
        assert!(parse_root("/tmp/x/").is_ok());
        assert!(parse_root("tmp/x").is_err());
        assert!(parse_root("/tmp/../etc").is_err());
    }

    #[test]
    fn config_takes_prefix_and_root() {
        let a = IpcArgs::isolated("t1", PathBuf::from("/tmp/dc-test-root"));
        let c = a.config().unwrap();
        assert_eq!(c.global.prefix.as_bytes(), b"iox2_dct1_");
        assert_eq!(c.global.root_path().as_bytes(), b"/tmp/dc-test-root/");
    }
}

/// Which camera a process serves, as written on the command line (`ground`, `onboard`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CameraArg {
    /// The ground camera (A1).
    Ground,
    /// The on-board camera (A2).
    Onboard,
}

impl From<CameraArg> for dualcam_ipc::CameraId {
    fn from(c: CameraArg) -> Self {
        match c {
            CameraArg::Ground => Self::Ground,
            CameraArg::Onboard => Self::Onboard,
        }
    }
}

/// A clap value parser for a finite number in `[lo, hi]`: `value_parser = finite_in(1.0, 1e3)`.
pub fn finite_in(lo: f64, hi: f64) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync {
    move |s: &str| match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && (lo..=hi).contains(&v) => Ok(v),
        _ => Err(format!("{s:?}: give a number from {lo} to {hi}")),
    }
}

#[cfg(test)]
mod range_tests {
    #[test]
    fn finite_in_refuses_what_is_outside_or_not_a_number() {
        let p = super::finite_in(1.0, 10.0);
        assert_eq!(p("2.5"), Ok(2.5));
        for bad in ["0.5", "11", "nan", "inf", "x", ""] {
            assert!(p(bad).is_err(), "{bad}");
        }
    }
}
