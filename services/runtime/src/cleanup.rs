//! Removing what a deployment leaves behind once all its processes have ended.
//!
//! iceoryx2 removes a service's shared memory when its last port goes, and the resources of a
//! killed process when another node cleans up dead nodes. Two things outlive every process by
//! design: the per-prefix global management segment in /dev/shm and the empty `services/` and
//! `nodes/` directories under the root. The owner of a deployment (the supervisor, a test, the
//! relay demo) calls [`remove_deployment_files`] after reaping its last child, so a run leaves
//! nothing behind. Because every deployment has its own prefix, only its own files match.

use std::path::Path;

use crate::IpcArgs;

/// What [`remove_deployment_files`] removed and what it found still in use.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Leftovers {
    /// /dev/shm files of this prefix that were removed.
    pub removed_shm: Vec<String>,
    /// Files under the root that were removed.
    pub removed_root: Vec<String>,
}

/// Lists /dev/shm entries that start with `prefix`.
pub fn shm_files(prefix: &str) -> Vec<String> {
    let Ok(dir) = std::fs::read_dir("/dev/shm") else {
        return Vec::new();
    };
    let mut v: Vec<String> = dir
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(prefix))
        .collect();
    v.sort();
    v
}

/// Makes every /dev/shm file of `prefix` owner-only (mode 0600). iceoryx2 creates its data
/// segments 0600 but the per-prefix global management segment 0666, which would let another
/// user of the machine write into the node bookkeeping of this deployment; every dualcam
/// process runs as the same user, so 0600 loses nothing. Returns the files it could not
/// change (another owner's), which the caller reports.
pub fn restrict_to_owner(prefix: &str) -> Vec<String> {
    use std::os::unix::fs::PermissionsExt;
    let mut refused = Vec::new();
    for f in shm_files(prefix) {
        let path = Path::new("/dev/shm").join(&f);
        let Ok(meta) = std::fs::metadata(&path) else {
            continue;
        };
        if meta.permissions().mode() & 0o077 != 0
            && std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).is_err()
        {
            refused.push(f);
        }
    }
    refused
}

/// Lists every file (not directory) under `root`.
pub fn root_files(root: &Path) -> Vec<String> {
    fn walk(p: &Path, out: &mut Vec<String>) {
        let Ok(dir) = std::fs::read_dir(p) else {
            return;
        };
        for e in dir.filter_map(|e| e.ok()) {
            let path = e.path();
            if path.is_dir() {
                walk(&path, out);
            } else {
                out.push(path.to_string_lossy().into_owned());
            }
        }
    }
    let mut v = Vec::new();
    walk(root, &mut v);
    v.sort();
    v
}

/// Removes the /dev/shm files of `ipc`'s prefix and the files and directories under its
/// root. Call only when no process of the deployment runs any more.
///
/// The root is removed entirely only when it is not the shared iceoryx2 default
/// (`/tmp/iceoryx2/`); under the default root only files carrying our prefix are removed.
pub fn remove_deployment_files(ipc: &IpcArgs) -> Leftovers {
    let mut out = Leftovers::default();
    for name in shm_files(ipc.prefix()) {
        if std::fs::remove_file(Path::new("/dev/shm").join(&name)).is_ok() {
            out.removed_shm.push(name);
        }
    }
    let root = Path::new(&ipc.iox_root);
    let shared_default = root == Path::new("/tmp/iceoryx2") || root == Path::new("/tmp/iceoryx2/");
    for f in root_files(root) {
        let ours = Path::new(&f)
            .file_name()
            .is_some_and(|n| n.to_string_lossy().starts_with(ipc.prefix()));
        if (!shared_default || ours) && std::fs::remove_file(&f).is_ok() {
            out.removed_root.push(f);
        }
    }
    if !shared_default {
        // empty directories only: remove_dir refuses anything still holding files
        for sub in ["services", "nodes"] {
            let _ = std::fs::remove_dir(root.join(sub));
        }
        let _ = std::fs::remove_dir(root);
    }
    out
}
