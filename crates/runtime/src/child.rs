//! Child processes that are always reaped: a guard that stops its process on drop
//! (SIGTERM, then SIGKILL after a grace period) and waits for it, so that neither a test nor
//! a launcher can leave a process behind.

use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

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
