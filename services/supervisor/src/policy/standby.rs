//! Warm standbys (`standby = 1` on a manifest service): the policy's rules, no I/O.
//!
//! - A standby is started once its service is up (a controller's takes the running one's
//!   state, as a swap's new generation does, so the active must be flying first), and again
//!   whenever it ends; a standby that keeps dying backs off and, past the service's
//!   `max_restarts` within its window, is given up (logged; the service flies on without).
//! - It is **ready** from its first heartbeat. It must keep beating within the service's
//!   deadline, else it is killed and replaced; the active is never touched for it.
//! - The moment the active process **exits** (reaped, not a heartbeat timeout) or is found
//!   **hung**, a ready standby is promoted: it becomes the service's process at once (the
//!   driver switches the transmitter to a controller's generation, or opens a muted
//!   standby's gate), the hung one is killed, and a new standby is started. The exit counts
//!   against the restart budget as a restart would; a requested restart does not.
//! - Without a ready standby the service is restarted as before.
//! - A swap's success replaces the standby (it was restored from the old generation).
//! - On the way down standbys are stopped with everything else.

use std::time::Instant;

use dualcam_ipc::Heartbeat;

use super::{Action, ExitInfo, Policy, SpawnFailed, State};
use crate::events::{Event, RestartReason};

/// After a standby is promoted for a stall, a stall of the promoted process within this time
/// is not acted on (reported once): the new process stalling at once means the stall follows
/// the stage's messages (lost, as `dualcam chaos drop:` loses them, or never sent upstream),
/// not a stuck process, and promoting again would only kill healthy processes and spend the
/// restart budget. An exit or a missed heartbeat deadline is never held off.
pub const STALL_HOLDOFF: std::time::Duration = std::time::Duration::from_secs(2);

/// Where a service's standby is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StandbyState {
    /// None is kept (not asked for, given up, or the set is stopping).
    #[default]
    Off,
    /// One is to be started at `at` (once the active is up).
    Wanted { at: Instant },
    /// A spawn was asked for.
    Spawning,
    /// Started, no heartbeat yet.
    Starting { since: Instant },
    /// Beating: promotable.
    Ready,
    /// Killed (hung) or asked to end; its exit is awaited.
    Stopping,
}

/// A service's warm standby.
#[derive(Debug, Clone, Default)]
pub struct StandbySlot {
    pub state: StandbyState,
    pub pid: Option<u32>,
    /// A controller's generation (0 for other services).
    pub generation: u32,
    pub last_beat: Option<Instant>,
    pub beat: Option<Heartbeat>,
    /// From its start to its first heartbeat, ms (the current standby's).
    pub ready_ms: Option<f64>,
    /// Frames its newest output is behind the active's (a controller's commands; set by the
    /// driver, which sees them).
    pub lag_frames: Option<i32>,
    /// When its recent failures happened (its own crash-loop budget).
    pub failures: std::collections::VecDeque<Instant>,
}

impl StandbySlot {
    /// Whether it can take over now.
    pub fn ready(&self) -> bool {
        self.state == StandbyState::Ready && self.pid.is_some()
    }
}

impl Policy {
    /// Standbys' part of [`Policy::tick`]: start the wanted ones, catch the hung ones.
    pub(super) fn tick_standbys(&mut self, now: Instant) {
        for i in 0..self.slots.len() {
            let s = &self.slots[i];
            match s.standby.state {
                StandbyState::Wanted { at }
                    if now >= at && s.state == State::Up && !s.swapping && s.beat.is_some() =>
                {
                    let generation = if s.plan.controller {
                        let active = s.beat.map_or(1, |b| b.generation.max(1));
                        let g = (active + 1).max(s.next_generation);
                        self.slots[i].next_generation = g + 1;
                        g
                    } else {
                        0
                    };
                    let s = &mut self.slots[i];
                    s.standby.state = StandbyState::Spawning;
                    s.standby.generation = generation;
                    self.actions.push(Action::SpawnStandby {
                        service: i,
                        generation,
                    });
                }
                StandbyState::Starting { since }
                    if now.duration_since(since) > self.ready_timeout =>
                {
                    self.kill_standby(i, now, "sent no heartbeat within the ready timeout");
                }
                StandbyState::Ready
                    if s.standby
                        .last_beat
                        .is_some_and(|t| now.duration_since(t) > s.plan.deadline) =>
                {
                    self.kill_standby(i, now, "stopped sending heartbeats");
                }
                _ => {}
            }
        }
    }

    fn kill_standby(&mut self, i: usize, now: Instant, why: &str) {
        let s = &mut self.slots[i];
        s.standby.state = StandbyState::Stopping;
        let Some(pid) = s.standby.pid else {
            return;
        };
        let since = s.standby.last_beat.or(s.started).unwrap_or(now);
        let e = Event::Warning {
            message: format!(
                "the standby of {} (pid {pid}) {why} ({} ms); killing and replacing it",
                s.plan.name,
                now.duration_since(since).as_millis()
            ),
        };
        self.log(e);
        self.actions.push(Action::Signal {
            service: i,
            pid,
            signal: libc::SIGKILL,
        });
    }

    /// A heartbeat of a standby; false when `hb` is no standby's.
    pub(super) fn on_standby_beat(&mut self, hb: &Heartbeat, now: Instant) -> bool {
        let Some(i) = self
            .slots
            .iter()
            .position(|s| s.standby.pid == Some(hb.pid))
        else {
            return false;
        };
        let s = &mut self.slots[i];
        s.standby.beat = Some(*hb);
        if s.standby.state == StandbyState::Stopping {
            return true;
        }
        s.standby.last_beat = Some(now);
        if let StandbyState::Starting { since } = s.standby.state {
            s.standby.state = StandbyState::Ready;
            let after_ms = now.duration_since(since).as_secs_f64() * 1e3;
            s.standby.ready_ms = Some(after_ms);
            let e = Event::StandbyReady {
                service: s.plan.name.clone(),
                pid: hb.pid,
                generation: s.standby.generation,
                after_ms,
            };
            self.log(e);
        }
        true
    }

    /// The result of an [`Action::SpawnStandby`].
    pub fn on_standby_spawned(&mut self, i: usize, result: Result<u32, SpawnFailed>, now: Instant) {
        let s = &mut self.slots[i];
        if s.standby.state != StandbyState::Spawning {
            return;
        }
        match result {
            Ok(pid) => {
                s.standby.pid = Some(pid);
                s.standby.state = StandbyState::Starting { since: now };
                s.standby.last_beat = None;
                s.standby.beat = None;
                s.standby.ready_ms = None;
                s.standby.lag_frames = None;
                let e = Event::StandbyStart {
                    service: s.plan.name.clone(),
                    pid,
                    generation: s.standby.generation,
                };
                self.log(e);
            }
            Err(error) => {
                let name = s.plan.name.clone();
                self.log(Event::Warning {
                    message: format!("the standby of {name} could not be started: {error}"),
                });
                self.standby_failed(i, now);
            }
        }
    }

    /// A standby's process ended (reaped): another is started after a backoff.
    pub fn on_standby_exit(&mut self, i: usize, exit: &ExitInfo, now: Instant) {
        let s = &mut self.slots[i];
        let pid = s.standby.pid.take().unwrap_or(0);
        let e = Event::StandbyExit {
            service: s.plan.name.clone(),
            pid,
            status: exit.status.clone(),
        };
        self.log(e);
        if self.stopping || self.slots[i].standby.state == StandbyState::Off {
            self.slots[i].standby.state = StandbyState::Off;
            return;
        }
        self.standby_failed(i, now);
    }

    /// Counts a standby's failure; a new one is wanted after the service's backoff (doubling),
    /// or none any more past its budget.
    fn standby_failed(&mut self, i: usize, now: Instant) {
        let s = &mut self.slots[i];
        s.standby.pid = None;
        s.standby.failures.push_back(now);
        while s
            .standby
            .failures
            .front()
            .is_some_and(|&t| now.duration_since(t) > s.plan.restart_window)
        {
            s.standby.failures.pop_front();
        }
        let n = s.standby.failures.len() as u32;
        if n > s.plan.max_restarts {
            s.standby.state = StandbyState::Off;
            let message = format!(
                "the standby of {} failed {n} times within {:.0} s: none is kept any more (the service runs on without)",
                s.plan.name,
                s.plan.restart_window.as_secs_f64()
            );
            self.log(Event::Warning { message });
            return;
        }
        let delay = s.plan.backoff.saturating_mul(1u32 << (n - 1).min(16));
        s.standby.state = StandbyState::Wanted { at: now + delay };
    }

    /// Promotes service `i`'s ready standby, if it has one: it becomes the service's process
    /// (the driver carries out [`Action::Promote`]); true when it did.
    pub(super) fn promote(&mut self, i: usize, reason: RestartReason, now: Instant) -> bool {
        if self.stopping || !self.slots[i].standby.ready() {
            return false;
        }
        let s = &mut self.slots[i];
        let from_pid = s.pid.unwrap_or(0);
        let pid = s.standby.pid.take().unwrap_or(0);
        let generation = s.standby.generation;
        s.produced_before += s.beat.take().map_or(0, |b| b.produced);
        s.beat = s.standby.beat.take();
        if let Some(b) = &s.beat {
            s.plan.instance = b.instance_name();
        }
        s.pid = Some(pid);
        s.alive = true;
        s.started = Some(now);
        s.last_beat = s.standby.last_beat.take().or(Some(now));
        s.state = State::Up;
        s.promotions += 1;
        s.standby.state = StandbyState::Wanted { at: now };
        let e = Event::Promoted {
            service: s.plan.name.clone(),
            pid,
            from_pid,
            generation,
            reason,
        };
        self.log(e);
        self.actions.push(Action::Promote {
            service: i,
            pid,
            generation,
        });
        true
    }

    /// Service `i`'s stage is `behind` frames behind its upstream (see [`crate::stall`]):
    /// when a standby is ready, the stuck process is killed and the standby promoted at
    /// once, as for a hang; true when it was. Without a standby nothing is done here (the
    /// heartbeat deadline still holds).
    pub fn on_stalled(&mut self, i: usize, behind: u64, now: Instant) -> bool {
        let s = &self.slots[i];
        if self.stopping || s.state != State::Up || !s.standby.ready() {
            return false;
        }
        let Some(pid) = s.pid else {
            return false;
        };
        if let Some(t) = s.stall_promoted_at
            && now.saturating_duration_since(t) < STALL_HOLDOFF
        {
            if !s.stall_held {
                let message = format!(
                    "{} stalled again {:.0} ms after its standby took over for a stall: the stall follows the stage's messages, not its process; stalls are held off for {:.0} s (its exit and heartbeat deadline still count)",
                    s.plan.name,
                    now.saturating_duration_since(t).as_secs_f64() * 1e3,
                    STALL_HOLDOFF.as_secs_f64()
                );
                self.slots[i].stall_held = true;
                self.log(Event::Warning { message });
            }
            return false;
        }
        let e = Event::Stalled {
            service: s.plan.name.clone(),
            pid,
            behind_frames: behind,
        };
        self.log(e);
        self.slots[i].hangs += 1;
        self.actions.push(Action::Signal {
            service: i,
            pid,
            signal: libc::SIGKILL,
        });
        if !self.count_failure(i, now) {
            return true;
        }
        let promoted = self.promote(i, RestartReason::Stalled, now);
        if promoted {
            let s = &mut self.slots[i];
            s.stall_promoted_at = Some(now);
            s.stall_held = false;
        }
        promoted
    }

    /// A swap of service `i` is done: its standby took the old generation's state, so it is
    /// replaced; returns its pid for the driver to stop.
    pub fn replace_standby(&mut self, i: usize, now: Instant) -> Option<u32> {
        let s = &mut self.slots[i];
        if s.standby.state == StandbyState::Off {
            return None;
        }
        let pid = s.standby.pid.take();
        s.standby.state = StandbyState::Wanted { at: now };
        s.standby.beat = None;
        s.standby.last_beat = None;
        s.standby.lag_frames = None;
        pid
    }
}
