//! Helpers shared by subcommands.

use std::path::PathBuf;

use anyhow::{Context, bail};

/// The path of a sibling binary of this executable (all workspace binaries are built into
/// one directory).
pub fn sibling_binary(name: &str) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the dualcam executable")?;
    let dir = exe
        .parent()
        .context("the dualcam executable has no parent directory")?;
    let path = dir.join(name);
    if !path.is_file() {
        bail!(
            "binary {} not found next to {}; build all binaries with \
             `cargo build --release --workspace --bins`",
            path.display(),
            exe.display()
        );
    }
    Ok(path)
}

/// A per-run iceoryx2 setup: deployment `<kind>-<pid>`, its own prefix, and a root under
/// /tmp, so a run never meets another's services.
pub fn isolated_ipc(kind: &str) -> dualcam_runtime::IpcArgs {
    let name = format!("{kind}-{}", std::process::id());
    let root = PathBuf::from(format!("/tmp/dualcam-{name}/"));
    dualcam_runtime::IpcArgs::isolated(&name, root)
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
