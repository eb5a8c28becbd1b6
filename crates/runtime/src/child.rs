//! Child processes that are always reaped: a guard that stops its process on drop
//! (SIGTERM, then SIGKILL after a grace period) and waits for it, so that neither a test nor
//! a launcher can leave a process behind.

use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

/// Marks every descriptor from 3 up close-on-exec, for a `pre_exec` closure: a spawned
/// process then inherits only its stdin, stdout and stderr. iceoryx2 opens its event sockets
/// and shared-memory files without close-on-exec, so without this every service the
/// supervisor starts held the supervisor's own (a soak measured the set's descriptors and
/// /dev/shm files growing with every restart: each new process inherited more, and the
/// kernel could free no dead node's memory while a child still held it).
///
/// Async-signal-safe (one `close_range(2)`, or `fcntl(2)` per descriptor where the kernel
/// has no `CLOSE_RANGE_CLOEXEC`), as a `pre_exec` closure must be.
pub fn cloexec_inherited() {
    const CLOSE_RANGE_CLOEXEC: libc::c_uint = 1 << 2;
    // SAFETY: close_range and fcntl take plain integers and touch only this process's table.
    unsafe {
        if libc::syscall(
            libc::SYS_close_range,
            3 as libc::c_uint,
            libc::c_uint::MAX,
            CLOSE_RANGE_CLOEXEC,
        ) == 0
        {
            return;
        }
        for fd in 3..4096 {
            let flags = libc::fcntl(fd, libc::F_GETFD);
            if flags >= 0 && flags & libc::FD_CLOEXEC == 0 {
                libc::fcntl(fd, libc::F_SETFD, flags | libc::FD_CLOEXEC);
            }
        }
    }
}

/// A spawned process that is terminated and reaped when dropped.
#[derive(Debug)]
pub struct ChildGuard {
    child: Option<Child>,
    name: String,
}

impl ChildGuard {
    /// Spawns `cmd`; `name` is used in messages.
    pub fn spawn(name: &str, cmd: &mut Command) -> std::io::Result<Self> {
        let child = cmd.spawn().map_err(|e| {
            std::io::Error::new(
                e.kind(),
                format!("starting {name} ({:?}): {e}", cmd.get_program()),
            )
        })?;
        Ok(Self {
            child: Some(child),
            name: name.into(),
        })
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, |c| c.id())
    }

    /// The name given at spawn.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Mutable access to the std child (for its pipes).
    pub fn inner(&mut self) -> Option<&mut Child> {
        self.child.as_mut()
    }

    /// Sends `signal` to the process (if it has not been reaped).
    pub fn signal(&self, signal: i32) {
        if let Some(c) = &self.child {
            // SAFETY: kill() with a pid we spawned and have not reaped yet.
            unsafe { libc::kill(c.id() as i32, signal) };
        }
    }

    /// Reaps the process if it has exited, without blocking.
    pub fn try_wait(&mut self) -> Option<ExitStatus> {
        let status = self.child.as_mut()?.try_wait().ok().flatten()?;
        self.child = None;
        Some(status)
    }

    /// Waits up to `timeout` for the process to exit by itself.
    pub fn wait_timeout(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let start = Instant::now();
        loop {
            if let Some(s) = self.try_wait() {
                return Some(s);
            }
            if self.child.is_none() || start.elapsed() >= timeout {
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// SIGTERM, up to `grace` to exit, then SIGKILL; always reaps. Returns the exit status
    /// and whether SIGKILL was needed.
    pub fn stop(&mut self, grace: Duration) -> Option<(ExitStatus, bool)> {
        self.child.as_ref()?;
        self.signal(libc::SIGTERM);
        if let Some(s) = self.wait_timeout(grace) {
            return Some((s, false));
        }
        let mut c = self.child.take()?;
        let _ = c.kill();
        c.wait().ok().map(|s| (s, true))
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if self.child.is_some() {
            let _ = self.stop(Duration::from_secs(2));
        }
    }
}

#[cfg(test)]
mod cloexec_tests {
    use std::os::unix::process::CommandExt;

    #[test]
    fn a_child_inherits_no_descriptor_but_its_stdio() {
        // a descriptor opened without close-on-exec, as iceoryx2 opens its files
        let f = std::fs::File::open("/proc/self/status").unwrap();
        let fd = std::os::fd::AsRawFd::as_raw_fd(&f);
        // SAFETY: F_SETFD on a descriptor this test owns.
        unsafe { libc::fcntl(fd, libc::F_SETFD, 0) };
        let probe = format!("[ -e /proc/self/fd/{fd} ] && echo inherited || echo closed");
        let run = |cloexec: bool| {
            let mut cmd = std::process::Command::new("/bin/sh");
            cmd.arg("-c").arg(&probe);
            if cloexec {
                // SAFETY: cloexec_inherited is async-signal-safe.
                unsafe {
                    cmd.pre_exec(|| {
                        super::cloexec_inherited();
                        Ok(())
                    });
                }
            }
            String::from_utf8(cmd.output().unwrap().stdout).unwrap()
        };
        assert_eq!(
            run(false).trim(),
            "inherited",
            "the probe sees a leaked descriptor"
        );
        assert_eq!(run(true).trim(), "closed");
        drop(f);
    }
}
