//! What a run leaves when its supervisor dies without its way down (SIGKILL, OOM, power):
//! the iceoryx2 root and the /dev/shm files of the run's prefix. `dualcam up` calls
//! [`clean_stale_runs`] on its runs directory before it starts, so a new run needs no manual
//! clean-up. A run counts as stale when it has no `summary.json`, its supervisor's pid (from
//! `ipc.json`) no longer runs, and no process started by that supervisor is left (an orphaned
//! transmitter may still be flying its failsafe: such a run is left for the next start). A
//! finished run's root that an observer kept (its empty `nodes/`) goes at the same time.

use std::path::Path;

use dualcam_runtime::IpcArgs;
use dualcam_runtime::supervision::SUPERVISOR_PID_ENV;

use crate::events::Event;

/// Processes started by supervisor `pid` that still run (from their environment).
pub fn processes_of(supervisor: u32) -> Vec<u32> {
    let want = format!("{SUPERVISOR_PID_ENV}={supervisor}");
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    dir.filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/environ"))
                .is_ok_and(|env| env.split(|&b| b == 0).any(|v| v == want.as_bytes()))
        })
        .collect()
}

/// Whether `root` is what `dualcam up` makes for a run's iceoryx2 world: a directory named
/// `dualcam-up-…` right under the temp directory, this user's, not a link.
fn is_run_root(root: &Path) -> bool {
    root.parent() == Some(std::env::temp_dir().as_path())
        && root
            .file_name()
            .is_some_and(|n| n.to_string_lossy().starts_with("dualcam-up-"))
        && std::fs::symlink_metadata(root).map_or(true, |m| {
            use std::os::unix::fs::MetadataExt;
            // SAFETY: geteuid has no preconditions.
            m.is_dir() && m.uid() == unsafe { libc::geteuid() }
        })
}

/// A finished run's iceoryx2 root, when an observer (`dualcam topic`, `dualcam tx`, a test's
/// node) outlived the set: its supervisor removed what it could, and the observer's node kept
/// `nodes/` until it ended, leaving the empty directories. Only empty directories go
/// (`remove_dir` refuses anything else), so a world still in use is never touched.
fn remove_finished_root(run: &Path) {
    let Some(root) = std::fs::read_to_string(run.join("ipc.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["iox_root"].as_str().map(std::path::PathBuf::from))
    else {
        return;
    };
    if root.exists() && is_run_root(&root) {
        dualcam_runtime::cleanup::remove_empty_root(&root);
    }
}

/// Removes the leftovers of every stale run under `runs`, and the empty iceoryx2 roots of
/// finished ones; returns the events to log.
pub fn clean_stale_runs(runs: &Path) -> Vec<Event> {
    let mut out = Vec::new();
    let Ok(dir) = std::fs::read_dir(runs) else {
        return out;
    };
    for entry in dir.filter_map(|e| e.ok()) {
        let run = entry.path();
        // only directories of this user (not links), never finished ones
        let mine = std::fs::symlink_metadata(&run).is_ok_and(|m| {
            use std::os::unix::fs::MetadataExt;
            // SAFETY: geteuid has no preconditions.
            m.is_dir() && m.uid() == unsafe { libc::geteuid() }
        });
        if !mine || run.join("abandoned.json").exists() {
            continue;
        }
        if run.join("summary.json").exists() {
            remove_finished_root(&run);
            continue;
        }
        let Ok(text) = std::fs::read_to_string(run.join("ipc.json")) else {
            continue;
        };
        let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) else {
            continue;
        };
        let (Some(pid), Some(deployment), Some(root), Some(prefix)) = (
            v["supervisor_pid"].as_u64().map(|p| p as u32),
            v["deployment"].as_str(),
            v["iox_root"].as_str(),
            v["iox_prefix"].as_str(),
        ) else {
            continue;
        };
        if pid == std::process::id() || dualcam_runtime::proc::exists(pid) {
            continue;
        }
        // what a supervisor writes, and nothing else: a root under the temp directory named
        // as `dualcam up` names it, owned by this user, and a dualcam prefix
        let root_ok = is_run_root(Path::new(root));
        if !root_ok || !prefix.starts_with("iox2_dc") || prefix.len() < 10 {
            out.push(Event::Warning {
                message: format!(
                    "run {}: its ipc.json names root {root:?} and prefix {prefix:?}, which dualcam up \
                     does not make; left alone",
                    run.display()
                ),
            });
            continue;
        }
        let name = run
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        let left = processes_of(pid);
        if !left.is_empty() {
            out.push(Event::Warning {
                message: format!(
                    "run {name}: its supervisor (pid {pid}) died and its processes {left:?} still run; \
                     its files are left until they end"
                ),
            });
            continue;
        }
        let ipc = IpcArgs {
            deployment: deployment.to_string(),
            iox_root: root.into(),
            iox_prefix: prefix.to_string(),
        };
        let removed = dualcam_runtime::cleanup::remove_deployment_files(&ipc);
        let files = removed.removed_shm.len() + removed.removed_root.len();
        let _ = std::fs::write(
            run.join("abandoned.json"),
            serde_json::json!({
                "supervisor_pid": pid,
                "removed_shm": removed.removed_shm,
                "removed_root": removed.removed_root,
            })
            .to_string(),
        );
        out.push(Event::CleanedStaleRun {
            run: name,
            supervisor_pid: pid,
            files,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_whose_supervisor_died_is_cleaned_once_and_a_finished_or_live_one_never() {
        let runs = tempfile::tempdir().unwrap();
        // a pid that does not run: a child that has been reaped
        let mut c = std::process::Command::new("true").spawn().unwrap();
        let dead = c.id();
        c.wait().unwrap();
        let prefix = format!("iox2_dcstaletest{}_", std::process::id());
        let shm = format!("/dev/shm/{prefix}x");
        std::fs::write(&shm, b"").unwrap();
        let root = dualcam_runtime::cleanup::new_private_dir(&std::env::temp_dir(), "dualcam-up-")
            .unwrap();
        std::fs::create_dir_all(root.join("services")).unwrap();
        let ipc = |pid: u32| {
            serde_json::json!({"deployment": "t", "iox_root": root, "iox_prefix": prefix, "supervisor_pid": pid})
                .to_string()
        };
        for (name, pid, finished) in [
            ("dead", dead, false),
            ("live", std::process::id(), false),
            ("done", dead, true),
        ] {
            let d = runs.path().join(name);
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(d.join("ipc.json"), ipc(pid)).unwrap();
            if finished {
                std::fs::write(d.join("summary.json"), "{}").unwrap();
            }
        }
        let events = clean_stale_runs(runs.path());
        assert_eq!(events.len(), 1, "{events:?}");
        assert!(
            matches!(&events[0], Event::CleanedStaleRun { run, supervisor_pid, files } if run == "dead" && *supervisor_pid == dead && *files >= 1),
            "{events:?}"
        );
        assert!(!Path::new(&shm).exists());
        assert!(!root.exists());
        assert!(runs.path().join("dead/abandoned.json").is_file());
        assert!(clean_stale_runs(runs.path()).is_empty(), "cleaned once");
    }

    #[test]
    fn a_finished_runs_empty_root_goes_and_one_still_holding_files_stays() {
        let runs = tempfile::tempdir().unwrap();
        let new_root = || {
            dualcam_runtime::cleanup::new_private_dir(&std::env::temp_dir(), "dualcam-up-").unwrap()
        };
        // left by an observer's node: empty nodes/ and services/
        let (empty, busy) = (new_root(), new_root());
        for r in [&empty, &busy] {
            std::fs::create_dir_all(r.join("nodes")).unwrap();
            std::fs::create_dir_all(r.join("services")).unwrap();
        }
        std::fs::create_dir_all(busy.join("nodes/a-live-node")).unwrap();
        // a root elsewhere is never a run's
        let elsewhere = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(elsewhere.path().join("nodes")).unwrap();
        for (name, root) in [
            ("a", &empty),
            ("b", &busy),
            ("c", &elsewhere.path().to_path_buf()),
        ] {
            let d = runs.path().join(name);
            std::fs::create_dir_all(&d).unwrap();
            let ipc = serde_json::json!({"deployment": "t", "iox_root": root, "iox_prefix": "iox2_dcx", "supervisor_pid": 1});
            std::fs::write(d.join("ipc.json"), ipc.to_string()).unwrap();
            std::fs::write(d.join("summary.json"), "{}").unwrap();
        }
        assert!(clean_stale_runs(runs.path()).is_empty());
        assert!(!empty.exists());
        assert!(busy.join("nodes/a-live-node").is_dir());
        assert!(elsewhere.path().join("nodes").is_dir());
        std::fs::remove_dir_all(&busy).unwrap();
    }
}
