//! A warm standby's gate.
//!
//! A process started with `--standby` (see [`crate::service::CommonArgs`]) runs as its active
//! twin does, on the same inputs, so that its state (an estimator's filter) is warm, but
//! publishes nothing but its heartbeat: every [`EventPublisher`](crate::EventPublisher) send
//! of the process is a no-op while the gate is shut. The supervisor opens it by naming the
//! process's pid on `supervisor/promote` ([`dualcam_ipc::Promote`]); from the next input on
//! the process publishes as the active one did.
//!
//! The gate is one flag for the whole process (a standby *process* is silent, every thread
//! of it), read with one relaxed load per send: an active process pays nothing else.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use dualcam_ipc::Promote;

static MUTED: AtomicBool = AtomicBool::new(false);
static SUPPRESSED: AtomicU64 = AtomicU64::new(0);

/// Whether this process is a standby (its sends are suppressed). A service whose work only
/// feeds its outputs (a tracker) skips that work while it is.
pub fn muted() -> bool {
    MUTED.load(Ordering::Relaxed)
}

/// Shuts the gate: this process is a standby from now on.
pub fn mute() {
    MUTED.store(true, Ordering::Relaxed);
}

/// Opens the gate: this process publishes from now on.
pub fn unmute() {
    MUTED.store(false, Ordering::Relaxed);
}

/// Counts one suppressed send (the publishers do).
pub(crate) fn suppressed_one() {
    SUPPRESSED.fetch_add(1, Ordering::Relaxed);
}

/// Sends suppressed while this process was a standby.
pub fn suppressed() -> u64 {
    SUPPRESSED.load(Ordering::Relaxed)
}

/// Whether one of `promotions` names the process `pid`.
pub fn names(promotions: &[Promote], pid: u32) -> Option<Promote> {
    promotions.iter().rev().find(|p| p.pid == pid).copied()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_a_promotion_of_this_pid_opens_the_gate() {
        let p = |pid, id| Promote {
            pid,
            id,
            stamp_ns: 0,
        };
        assert_eq!(names(&[p(10, 1), p(11, 2)], 12), None);
        assert_eq!(names(&[p(10, 1), p(12, 2)], 12), Some(p(12, 2)));
        assert_eq!(names(&[], 12), None);
    }
}
