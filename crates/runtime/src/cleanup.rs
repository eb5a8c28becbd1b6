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

/// Lists every file (not directory) under `root`. A symbolic link is listed as a file (so
/// removing it removes the link), never followed: nothing outside the root is ever reached.
pub fn root_files(root: &Path) -> Vec<String> {
    fn walk(p: &Path, out: &mut Vec<String>) {
        let Ok(dir) = std::fs::read_dir(p) else {
            return;
        };
        for e in dir.filter_map(|e| e.ok()) {
            let path = e.path();
            // the entry's own type: a link to a directory is not a directory
            if e.file_type().is_ok_and(|t| t.is_dir()) {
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
    // a root that is a link (or not a directory) is not ours to walk: only the link goes
    if std::fs::symlink_metadata(root).is_ok_and(|m| !m.is_dir()) {
        if !shared_default && std::fs::remove_file(root).is_ok() {
            out.removed_root.push(root.to_string_lossy().into_owned());
        }
        return out;
    }
    for f in root_files(root) {
        let ours = Path::new(&f)
            .file_name()
            .is_some_and(|n| n.to_string_lossy().starts_with(ipc.prefix()));
        if (!shared_default || ours) && std::fs::remove_file(&f).is_ok() {
            out.removed_root.push(f);
        }
    }
    if !shared_default {
        remove_empty_root(root);
    }
    out
}

/// Removes a private iceoryx2 root's directories once they are empty (`remove_dir` refuses
/// anything still holding files): for an observer (`dualcam top`) that outlived its set,
/// whose own node kept `nodes/` alive when the supervisor cleaned up.
pub fn remove_empty_root(root: &Path) {
    for sub in ["services", "nodes"] {
        let _ = std::fs::remove_dir(root.join(sub));
    }
    let _ = std::fs::remove_dir(root);
}

/// Creates `path` as a new directory of this user's alone (mode 0700), refusing anything
/// already there (a directory, a file, a symbolic link: `mkdir` does not follow a link) and
/// checking the result's owner and mode.
pub fn create_private_dir(path: &Path) -> std::io::Result<()> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
    std::fs::DirBuilder::new().mode(0o700).create(path)?;
    let meta = std::fs::symlink_metadata(path)?;
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    if !meta.is_dir() || meta.uid() != me || meta.permissions().mode() & 0o077 != 0 {
        return Err(std::io::Error::other(format!(
            "{} is not a private directory of uid {me} after its creation",
            path.display()
        )));
    }
    Ok(())
}

/// A new private directory `<parent>/<stem><random>` (see [`create_private_dir`]); the random
/// part makes its name unpredictable, so no other user can prepare it.
pub fn new_private_dir(parent: &Path, stem: &str) -> std::io::Result<std::path::PathBuf> {
    let mut last = None;
    for _ in 0..16 {
        let path = parent.join(format!("{stem}{:016x}", random_u64()));
        match create_private_dir(&path) {
            Ok(()) => return Ok(path),
            Err(e) => last = Some(e),
        }
    }
    Err(last.unwrap_or_else(|| std::io::Error::other("no private directory")))
}

/// 64 random bits from the kernel.
pub fn random_u64() -> u64 {
    let mut b = [0u8; 8];
    // SAFETY: getrandom writes at most 8 bytes into the 8-byte buffer.
    let n = unsafe { libc::getrandom(b.as_mut_ptr().cast(), 8, 0) };
    if n != 8 {
        // never in practice; the time still makes the name hard to guess in advance
        return crate::now_ns() ^ u64::from(std::process::id()).rotate_left(32);
    }
    u64::from_ne_bytes(b)
}

#[cfg(test)]
mod private_dir_tests {
    use super::*;

    #[test]
    fn a_private_dir_refuses_a_prepared_path_and_clean_up_never_follows_a_link() {
        use std::os::unix::fs::PermissionsExt;
        let t = tempfile::tempdir().unwrap();
        // a prepared directory, a prepared link: refused
        let pre = t.path().join("pre");
        std::fs::create_dir(&pre).unwrap();
        assert!(create_private_dir(&pre).is_err());
        let victim = t.path().join("victim");
        std::fs::create_dir(&victim).unwrap();
        std::fs::write(victim.join("precious"), b"keep").unwrap();
        let link = t.path().join("link");
        std::os::unix::fs::symlink(&victim, &link).unwrap();
        assert!(create_private_dir(&link).is_err());
        // a new one is 0700
        let root = new_private_dir(t.path(), "dualcam-up-").unwrap();
        let mode = std::fs::metadata(&root).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o700);
        // a link planted inside a root: removed as a link, its target untouched
        std::fs::create_dir(root.join("services")).unwrap();
        std::os::unix::fs::symlink(&victim, root.join("services/evil")).unwrap();
        let ipc = crate::IpcArgs::isolated("privtest", root.clone());
        remove_deployment_files(&ipc);
        assert!(victim.join("precious").is_file(), "the target was reached");
        assert!(!root.exists());
        // a root that is itself a link: only the link goes
        let ipc = crate::IpcArgs::isolated("privtest", link.clone());
        remove_deployment_files(&ipc);
        assert!(victim.join("precious").is_file());
        assert!(std::fs::symlink_metadata(&link).is_err());
    }
}
