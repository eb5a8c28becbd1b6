//! Which processes may command the vehicle.
//!
//! A `ControlCommand` says which generation sent it, but anyone who can open the service can
//! publish one. The transmitter therefore takes commands only from its parent (a test or tool
//! driving it by hand) and from its parent's other children: under `dualcam up`, the
//! controllers the supervisor started. iceoryx2 records in each sample which publisher sent
//! it and the pid of the process that created that publisher's node; a publisher is checked
//! once (its parent read from /proc) and the verdict kept, so the per-command cost is a
//! lookup in a small fixed table. A stray publisher of the same user (a test tool, a process
//! of another set run by hand) is refused and counted; this is no defence against a hostile
//! process of the same user, which could write the shared memory directly. Other users are
//! kept out by the owner-only shared memory.

use dualcam_runtime::Origin;

/// Publishers remembered (more are checked again when they come back).
const REMEMBERED: usize = 16;

/// The check and its verdicts.
#[derive(Debug, Clone)]
pub struct Senders {
    parent: u32,
    verdicts: [(u128, bool); REMEMBERED],
    len: usize,
    next: usize,
    /// Commands refused for their origin.
    pub refused: u64,
}

impl Senders {
    /// Commands are taken from `parent` and its children.
    pub fn new(parent: u32) -> Self {
        Self {
            parent,
            verdicts: [(0, false); REMEMBERED],
            len: 0,
            next: 0,
            refused: 0,
        }
    }

    /// Whether a command from `origin` may be forwarded; `parent_of` reads a process's parent.
    /// Never allocates.
    pub fn allowed(&mut self, origin: Origin, parent_of: impl Fn(u32) -> Option<u32>) -> bool {
        let known = self.verdicts[..self.len]
            .iter()
            .find(|(p, _)| *p == origin.publisher)
            .map(|(_, ok)| *ok);
        let ok = known.unwrap_or_else(|| {
            let ok = origin
                .pid
                .is_some_and(|pid| pid == self.parent || parent_of(pid) == Some(self.parent));
            if !ok {
                tracing::warn!(
                    publisher = format!("{:x}", origin.publisher),
                    pid = ?origin.pid,
                    parent = self.parent,
                    "commands from a process this transmitter's parent did not start are refused"
                );
            }
            let slot = if self.len < REMEMBERED {
                self.len += 1;
                self.len - 1
            } else {
                self.next = (self.next + 1) % REMEMBERED;
                self.next
            };
            self.verdicts[slot] = (origin.publisher, ok);
            ok
        });
        if !ok {
            self.refused += 1;
        }
        ok
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_come_from_the_parent_or_its_children_only_and_each_publisher_is_checked_once() {
        let lookups = std::cell::Cell::new(0);
        let parent_of = |pid: u32| {
            lookups.set(lookups.get() + 1);
            match pid {
                200 | 201 => Some(100), // the supervisor's controllers
                300 => Some(1),         // a process started from elsewhere
                _ => None,
            }
        };
        let mut s = Senders::new(100);
        let from = |publisher: u128, pid: u32| Origin {
            publisher,
            pid: Some(pid),
        };
        assert!(s.allowed(from(1, 200), parent_of));
        assert!(s.allowed(from(1, 200), parent_of));
        assert_eq!(lookups.get(), 1, "a known publisher is not looked up again");
        assert!(s.allowed(from(2, 100), parent_of), "the parent itself");
        assert!(!s.allowed(from(3, 300), parent_of), "a stray publisher");
        assert!(!s.allowed(from(3, 300), parent_of));
        assert!(!s.allowed(
            Origin {
                publisher: 4,
                pid: None
            },
            parent_of
        ));
        assert_eq!(s.refused, 3);
        // more publishers than remembered: the oldest verdicts make room, checks go on
        for p in 10..40u128 {
            assert!(s.allowed(from(p, 201), parent_of));
        }
        assert!(!s.allowed(from(3, 300), parent_of));
    }
}
