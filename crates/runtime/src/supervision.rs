//! Knowing whether the supervisor that started this process still runs.
//!
//! `dualcam up` passes its pid in [`SUPERVISOR_PID_ENV`] to every service it starts. Most
//! services also get a parent-death signal from the kernel; the transmitter does not, because
//! it must not simply vanish from the radio link: it asks [`Supervision::orphaned`] on its tick
//! and, once its supervisor is gone, flies its failsafe to the end before it exits.

/// The environment variable holding the supervisor's pid.
pub const SUPERVISOR_PID_ENV: &str = "DUALCAM_SUPERVISOR_PID";

/// The CLOCK_MONOTONIC ns at which the supervisor spawned the process: a service logs its
/// start-up's phases from it (exec and the dynamic loader, its own start, the node, the
/// ports), so that where a cold start's time goes is measured, not guessed.
pub const SPAWNED_ENV: &str = "DUALCAM_SPAWNED_NS";

/// This process's supervisor, if it was started by one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Supervision {
    supervisor: Option<u32>,
}

impl Supervision {
    /// From [`SUPERVISOR_PID_ENV`]; unsupervised when absent or not a pid.
    pub fn from_env() -> Self {
        Self {
            supervisor: std::env::var(SUPERVISOR_PID_ENV)
                .ok()
                .and_then(|v| v.parse().ok())
                .filter(|&p: &u32| p > 1),
        }
    }

    /// Started by a supervisor.
    pub fn supervised(&self) -> bool {
        self.supervisor.is_some()
    }

    /// The supervisor is gone: this process was re-parented (to init or a subreaper).
    pub fn orphaned(&self) -> bool {
        // SAFETY: getppid has no preconditions and cannot fail.
        let parent = unsafe { libc::getppid() } as u32;
        self.supervisor.is_some_and(|s| s != parent)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_process_is_orphaned_only_when_its_parent_is_not_the_named_supervisor() {
        // SAFETY: getppid has no preconditions.
        let parent = unsafe { libc::getppid() } as u32;
        let ours = Supervision {
            supervisor: Some(parent),
        };
        assert!(ours.supervised() && !ours.orphaned());
        let gone = Supervision {
            supervisor: Some(parent.wrapping_add(1).max(2)),
        };
        assert!(gone.orphaned());
        let none = Supervision { supervisor: None };
        assert!(!none.supervised() && !none.orphaned());
    }
}
