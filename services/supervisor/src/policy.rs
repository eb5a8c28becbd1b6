//! The set and its policy: what the supervisor decides, with no I/O.
//!
//! A [`Policy`] holds one [`Slot`] per service of the manifest and is driven by inputs, each
//! with the time it happened (an injected clock, so that every rule is tested without a
//! process or a sleep):
//!
//! - [`Policy::on_beat`]: a heartbeat. It reaches its service's slot in every phase of the
//!   set (starting, running, a restart, a swap, the way down): a heartbeat is never dropped
//!   because the supervisor was busy with another service.
//! - [`Policy::on_spawned`], [`Policy::on_exit`]: a process started (or could not), ended.
//! - [`Policy::tick`]: time passed; deadlines, start-up timeouts, backoffs and dependencies
//!   are checked.
//! - [`Policy::request_restart`], [`Policy::begin_shutdown`]: the user's requests.
//!
//! The outputs are [`Action`]s (spawn, signal, log an event, tell systemd the set is ready,
//! abort a swap) that the driver (`run.rs`) carries out and reports back.
//!
//! Rules:
//! - A service starts once every service it comes `after` is up (so independent services start
//!   side by side); the set is ready when every service has been up once.
//! - A process with no heartbeat within the ready timeout since it started is hung; during the
//!   set's first start that fails the set (the manifest or the machine is wrong), later it is
//!   killed and replaced.
//! - A process that was up and sends no heartbeat for its deadline is hung: SIGKILL, and it is
//!   replaced at once. This holds in every phase: a transmitter that hangs while the cameras are
//!   still starting is caught.
//! - A process that exits is restarted per its policy (`always`, `on-failure`, `never`): at
//!   once for the first failure within the restart window, then after a backoff that doubles
//!   with each further one; more failures than `max_restarts` (exits and hangs; requested
//!   restarts do not count) stop the set.
//! - The way down stops the controllers first, so that the transmitter's watchdog takes the
//!   vehicle into its failsafe, then the rest in the reverse of the order they started.

use std::time::{Duration, Instant};

use dualcam_ipc::Heartbeat;

use crate::events::{Event, RestartReason};
use crate::manifest::{Manifest, Restart};

mod standby;
pub use standby::{StandbySlot, StandbyState};

/// What the policy needs to know of one service.
#[derive(Debug, Clone, PartialEq)]
pub struct ServicePlan {
    pub name: String,
    /// The heartbeat instance (a swapped controller's changes with its generation).
    pub instance: String,
    pub deadline: Duration,
    pub restart: Restart,
    pub max_restarts: u32,
    pub backoff: Duration,
    /// Failures older than this leave the restart budget.
    pub restart_window: Duration,
    /// The set stops as failed when this service ends for good.
    pub critical: bool,
    /// Indices of the services this one starts after.
    pub after: Vec<usize>,
    /// A controller (stopped first on the way down).
    pub controller: bool,
    /// Its successful exit ends the run (a replay's player at the end of its file).
    pub ends_set: bool,
    /// A warm standby is kept beside it (see [`standby`]).
    pub standby: bool,
}

impl ServicePlan {
    /// The plans of a checked manifest, in its order.
    pub fn of(m: &Manifest) -> Vec<ServicePlan> {
        m.services
            .iter()
            .map(|s| ServicePlan {
                name: s.spec.name.clone(),
                instance: s.instance.clone(),
                deadline: Duration::from_millis(s.deadline_ms),
                restart: s.spec.restart,
                max_restarts: s.spec.max_restarts,
                backoff: Duration::from_millis(s.spec.backoff_ms),
                restart_window: Duration::from_millis(s.spec.restart_window_ms),
                critical: s.spec.critical,
                after: s
                    .spec
                    .after
                    .iter()
                    .filter_map(|a| m.services.iter().position(|o| &o.spec.name == a))
                    .collect(),
                controller: s.runs("dualcam-controller"),
                ends_set: s.spec.ends_set,
                standby: s.spec.standby > 0,
            })
            .collect()
    }
}

/// Why `dualcam restart NAME` was refused ([`Policy::request_restart`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RestartRefused {
    #[error("the set is stopping")]
    Stopping,
    #[error("{0} is being swapped; restart it after the swap")]
    Swapping(String),
    #[error("{0} has no process")]
    NoProcess(String),
    #[error("{0} is not running yet (or already being replaced); try again in a moment")]
    NotYet(String),
}

/// A process that could not be started: its program, and the operating system's reason.
#[derive(Debug, thiserror::Error)]
#[error("{program}: {reason}")]
pub struct SpawnFailed {
    pub program: String,
    pub reason: std::io::Error,
}

/// Why a process is being stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopWhy {
    /// No heartbeat: killed, to be replaced at once.
    Hung,
    /// `dualcam restart`: SIGTERM (SIGKILL after the grace), then replaced.
    Requested,
}

/// Where a service is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Not started: waiting for the services it comes after.
    Pending,
    /// A spawn was asked for; its result is awaited.
    Spawning,
    /// Started, no heartbeat yet.
    Starting { since: Instant },
    /// Sending heartbeats.
    Up,
    /// Signalled; its exit is awaited. `kill_at`: when SIGKILL follows a SIGTERM.
    Stopping {
        why: StopWhy,
        kill_at: Option<Instant>,
    },
    /// Ended; restarted at `until`.
    Backoff { until: Instant },
    /// Ended and not restarted (its policy, a shutdown, or a failed start).
    Down,
}

/// One service's record.
#[derive(Debug, Clone)]
pub struct Slot {
    pub plan: ServicePlan,
    pub state: State,
    /// The current process, or the last one until a successor starts (its final heartbeat,
    /// sent on its way out, still counts).
    pub pid: Option<u32>,
    /// The process has not been reaped.
    pub alive: bool,
    pub last_beat: Option<Instant>,
    /// The current (or last) process's latest heartbeat.
    pub beat: Option<Heartbeat>,
    pub started: Option<Instant>,
    /// Processes started after the first.
    pub restarts: u32,
    /// Exits and hangs (every one, for the report).
    pub failures: u32,
    /// When the failures within the restart window happened (the crash-loop budget).
    pub recent_failures: std::collections::VecDeque<Instant>,
    pub hangs: u32,
    /// `produced` of the processes of this service that have been replaced.
    pub produced_before: u64,
    /// From its first process's start to its first heartbeat, ms (set once: it has been up).
    pub first_ready_ms: Option<f64>,
    /// A hot swap of this service is in progress.
    pub swapping: bool,
    /// Hot swaps done and aborted.
    pub swaps: u32,
    pub swaps_aborted: u32,
    /// The lowest generation a swap may use (never reused, not even an aborted swap's).
    pub next_generation: u32,
    /// When it first started, in the set's start order.
    pub start_order: Option<usize>,
    /// Its warm standby (`standby = 1`).
    pub standby: StandbySlot,
    /// Standbys promoted in place of its process.
    pub promotions: u32,
    /// When a standby was last promoted for a stall (see [`standby::STALL_HOLDOFF`]), and
    /// whether a stall since has been reported as held off.
    pub stall_promoted_at: Option<Instant>,
    pub stall_held: bool,
}

impl Slot {
    fn new(plan: ServicePlan) -> Self {
        Self {
            plan,
            state: State::Pending,
            pid: None,
            alive: false,
            last_beat: None,
            beat: None,
            started: None,
            restarts: 0,
            failures: 0,
            recent_failures: std::collections::VecDeque::new(),
            hangs: 0,
            produced_before: 0,
            first_ready_ms: None,
            swapping: false,
            swaps: 0,
            swaps_aborted: 0,
            next_generation: 0,
            start_order: None,
            standby: StandbySlot::default(),
            promotions: 0,
            stall_promoted_at: None,
            stall_held: false,
        }
    }

    /// It has sent a heartbeat at least once (any process).
    pub fn ever_ready(&self) -> bool {
        self.first_ready_ms.is_some()
    }

    /// Whether `hb` is this slot's current (or last) process's heartbeat.
    pub fn is_beat_of(&self, hb: &Heartbeat) -> bool {
        self.pid == Some(hb.pid) && hb.instance_name() == self.plan.instance
    }

    /// `produced` over every process of this service.
    pub fn produced_total(&self) -> u64 {
        self.produced_before + self.beat.map_or(0, |b| b.produced)
    }
}

/// What the driver must do.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Start the service's process, then report with [`Policy::on_spawned`].
    Spawn {
        service: usize,
        reason: Option<RestartReason>,
    },
    /// Send `signal` to the service's process `pid`.
    Signal {
        service: usize,
        pid: u32,
        signal: i32,
    },
    /// Write this event.
    Log(Event),
    /// Every service is up for the first time (systemd READY).
    SetReady,
    /// The swapped service's running process ended: the swap is off.
    AbortSwap { service: usize, why: String },
    /// Start a warm standby of the service (a controller's as `generation`, restored from
    /// the active one), then report with [`Policy::on_standby_spawned`].
    SpawnStandby { service: usize, generation: u32 },
    /// The standby `pid` is the service's process now: switch the transmitter to its
    /// `generation` (a controller's) or open its gate (`supervisor/promote`); a process of the
    /// service still running (a hung one, already signalled) is retired.
    Promote {
        service: usize,
        pid: u32,
        generation: u32,
    },
}

/// How a process ended.
#[derive(Debug, Clone, PartialEq)]
pub struct ExitInfo {
    pub status: String,
    pub success: bool,
    pub code: Option<i32>,
    pub signal: Option<i32>,
}

impl ExitInfo {
    /// From a reaped process's status.
    pub fn of(s: &std::process::ExitStatus) -> Self {
        use std::os::unix::process::ExitStatusExt;
        Self {
            status: s.to_string(),
            success: s.success(),
            code: s.code(),
            signal: s.signal(),
        }
    }
}

/// The supervisor's decisions over the whole set.
#[derive(Debug)]
pub struct Policy {
    pub slots: Vec<Slot>,
    ready_timeout: Duration,
    grace: Duration,
    created: Instant,
    /// From the policy's creation until every service was up, ms.
    set_ready_ms: Option<f64>,
    stopping: bool,
    failed: Option<String>,
    /// The service whose successful exit ended the run (`ends-set`).
    completed: Option<String>,
    starts: usize,
    actions: Vec<Action>,
}

impl Policy {
    /// A set of `plans`, nothing started; `ready_timeout` bounds a process's wait for its
    /// first heartbeat, `grace` a requested stop before SIGKILL.
    pub fn new(
        plans: Vec<ServicePlan>,
        ready_timeout: Duration,
        grace: Duration,
        now: Instant,
    ) -> Self {
        let slots = plans
            .into_iter()
            .map(|p| {
                let mut s = Slot::new(p);
                if s.plan.standby {
                    s.standby.state = StandbyState::Wanted { at: now };
                }
                s
            })
            .collect();
        Self {
            slots,
            ready_timeout,
            grace,
            created: now,
            set_ready_ms: None,
            stopping: false,
            failed: None,
            completed: None,
            starts: 0,
            actions: Vec::new(),
        }
    }

    /// The actions decided since the last call, in order.
    pub fn take_actions(&mut self) -> Vec<Action> {
        std::mem::take(&mut self.actions)
    }

    /// The `ends-set` service whose successful exit ended the run, if one did.
    pub fn completed(&self) -> Option<&str> {
        self.completed.as_deref()
    }

    /// Why the set must stop, once something made it fail.
    pub fn failed(&self) -> Option<&str> {
        self.failed.as_deref()
    }

    /// Every service has been up once.
    pub fn set_ready(&self) -> bool {
        self.set_ready_ms.is_some()
    }

    /// From the policy's creation until every service was up, ms.
    pub fn set_ready_ms(&self) -> Option<f64> {
        self.set_ready_ms
    }

    /// The generation each controller's process flies (from its heartbeat), as they are.
    pub fn flying_generations(&self) -> Vec<u32> {
        self.slots
            .iter()
            .filter(|s| s.plan.controller)
            .filter_map(|s| s.beat.map(|b| b.generation))
            .collect()
    }

    /// The index of the service named `name`.
    pub fn find(&self, name: &str) -> Option<usize> {
        self.slots.iter().position(|s| s.plan.name == name)
    }

    fn log(&mut self, e: Event) {
        self.actions.push(Action::Log(e));
    }

    fn fail(&mut self, why: String) {
        if self.failed.is_none() {
            self.failed = Some(why);
        }
    }

    /// A heartbeat; returns whether a slot took it (else it may be a swap's new process).
    pub fn on_beat(&mut self, hb: &Heartbeat, now: Instant) -> bool {
        let Some(i) = self.slots.iter().position(|s| s.is_beat_of(hb)) else {
            return self.on_standby_beat(hb, now);
        };
        let s = &mut self.slots[i];
        s.beat = Some(*hb);
        // a process's beats after it was reaped are its final counters, not a sign of life
        if !s.alive {
            return true;
        }
        s.last_beat = Some(now);
        if let State::Starting { since } = s.state {
            s.state = State::Up;
            let after_ms = now.duration_since(since).as_secs_f64() * 1e3;
            s.first_ready_ms.get_or_insert(after_ms);
            let e = Event::Ready {
                service: s.plan.name.clone(),
                pid: hb.pid,
                after_ms,
            };
            self.log(e);
            if self.set_ready_ms.is_none() && self.slots.iter().all(Slot::ever_ready) {
                let after_ms = now.duration_since(self.created).as_secs_f64() * 1e3;
                self.set_ready_ms = Some(after_ms);
                let e = Event::SetReady {
                    services: self.slots.len(),
                    after_ms,
                };
                self.log(e);
                self.actions.push(Action::SetReady);
            }
        }
        true
    }

    /// The result of an [`Action::Spawn`].
    pub fn on_spawned(
        &mut self,
        i: usize,
        result: Result<u32, SpawnFailed>,
        reason: Option<RestartReason>,
        now: Instant,
    ) {
        let first = self.slots[i].start_order.is_none();
        match result {
            Ok(pid) => {
                let starts = self.starts;
                let s = &mut self.slots[i];
                s.produced_before += s.beat.take().map_or(0, |b| b.produced);
                s.pid = Some(pid);
                s.alive = true;
                s.started = Some(now);
                s.last_beat = None;
                s.state = State::Starting { since: now };
                let e = if first {
                    s.start_order = Some(starts);
                    Event::Start {
                        service: s.plan.name.clone(),
                        pid,
                    }
                } else {
                    s.restarts += 1;
                    Event::Restart {
                        service: s.plan.name.clone(),
                        pid,
                        restart: s.restarts,
                        reason: reason.unwrap_or(RestartReason::Exited),
                    }
                };
                if first {
                    self.starts += 1;
                }
                self.log(e);
            }
            Err(error) => {
                let name = self.slots[i].plan.name.clone();
                self.slots[i].state = State::Down;
                self.log(Event::SpawnFailed {
                    service: name.clone(),
                    error: error.to_string(),
                });
                self.fail(format!("starting {name}: {error}"));
            }
        }
    }

    /// The service's process ended (reaped).
    pub fn on_exit(&mut self, i: usize, exit: &ExitInfo, now: Instant) {
        let s = &mut self.slots[i];
        s.alive = false;
        let name = s.plan.name.clone();
        let e = Event::Exit {
            service: name.clone(),
            pid: s.pid.unwrap_or(0),
            status: exit.status.clone(),
            success: exit.success,
            code: exit.code,
            signal: exit.signal,
        };
        let state = s.state;
        let swapping = s.swapping;
        self.log(e);
        if swapping {
            self.actions.push(Action::AbortSwap {
                service: i,
                why: format!("the running generation exited ({})", exit.status),
            });
        }
        if self.stopping {
            self.slots[i].state = State::Down;
            return;
        }
        if self.slots[i].standby.ready() {
            let s = &self.slots[i];
            let reason = match state {
                State::Stopping {
                    why: StopWhy::Requested,
                    ..
                } => Some(RestartReason::Requested),
                State::Stopping {
                    why: StopWhy::Hung, ..
                } => (s.plan.restart != Restart::Never).then_some(RestartReason::Hung),
                _ if exit.success && s.plan.ends_set => None,
                _ => match s.plan.restart {
                    Restart::Always => Some(RestartReason::Exited),
                    Restart::OnFailure => (!exit.success).then_some(RestartReason::Exited),
                    Restart::Never => None,
                },
            };
            if let Some(r) = reason {
                // a failure still counts against the budget: a crash loop is caught as before
                if r != RestartReason::Requested && !self.count_failure(i, now) {
                    return;
                }
                if self.promote(i, r, now) {
                    return;
                }
            }
        }
        match state {
            State::Stopping {
                why: StopWhy::Requested,
                ..
            } => self.respawn(i, RestartReason::Requested),
            // a hung process was killed: its policy decides, as for any exit (`never` is never
            // restarted), and it is replaced at once, without a backoff
            State::Stopping {
                why: StopWhy::Hung, ..
            } => {
                if self.slots[i].plan.restart == Restart::Never {
                    self.end_for_good(i, "it hung and its policy is never to restart it");
                } else if self.count_failure(i, now) {
                    self.respawn(i, RestartReason::Hung);
                }
            }
            State::Starting { .. } if !self.slots[i].ever_ready() && !self.set_ready() => {
                self.slots[i].state = State::Down;
                self.fail(format!(
                    "{name} exited during start-up ({}); see its log",
                    exit.status
                ));
            }
            // its job is done: the run ends, as by `--duration`
            _ if exit.success && self.slots[i].plan.ends_set => {
                self.slots[i].state = State::Down;
                self.log(Event::Down {
                    service: name.clone(),
                });
                self.completed.get_or_insert(name);
            }
            _ => {
                let wanted = match self.slots[i].plan.restart {
                    Restart::Always => true,
                    Restart::OnFailure => !exit.success,
                    Restart::Never => false,
                };
                if !wanted {
                    self.end_for_good(
                        i,
                        &format!(
                            "it exited ({}) and its policy does not restart it",
                            exit.status
                        ),
                    );
                } else if self.count_failure(i, now) {
                    let s = &mut self.slots[i];
                    // the first failure within the window at once (as a hang is: a cold start
                    // is all that stands between the set and flying again), then the backoff,
                    // doubling with each further one
                    let n = s.recent_failures.len() as u32;
                    let delay = match n {
                        0 | 1 => Duration::ZERO,
                        n => s.plan.backoff.saturating_mul(1u32 << (n - 2).min(16)),
                    };
                    s.state = State::Backoff { until: now + delay };
                    let e = Event::Backoff {
                        service: name,
                        delay_ms: delay.as_millis() as u64,
                        failures: s.failures,
                    };
                    self.log(e);
                }
            }
        }
    }

    /// Service `i` ended and is not restarted: down, and the set fails when it is critical.
    fn end_for_good(&mut self, i: usize, why: &str) {
        let s = &mut self.slots[i];
        s.state = State::Down;
        let (name, critical) = (s.plan.name.clone(), s.plan.critical);
        self.log(Event::Down {
            service: name.clone(),
        });
        if critical {
            self.fail(format!(
                "{name} is down: {why}; the set cannot fly without it (critical = true)"
            ));
        }
    }

    /// Counts a failure of service `i` at `now`; false (and the set fails) when more than its
    /// `max_restarts` happened within its restart window (older ones have left the budget).
    fn count_failure(&mut self, i: usize, now: Instant) -> bool {
        let s = &mut self.slots[i];
        s.failures += 1;
        s.recent_failures.push_back(now);
        while s
            .recent_failures
            .front()
            .is_some_and(|&t| now.duration_since(t) > s.plan.restart_window)
        {
            s.recent_failures.pop_front();
        }
        if s.recent_failures.len() as u32 > s.plan.max_restarts {
            s.state = State::Down;
            let (name, failures, max) = (
                s.plan.name.clone(),
                s.recent_failures.len() as u32,
                s.plan.max_restarts,
            );
            let window = s.plan.restart_window.as_secs_f64();
            self.log(Event::GiveUp {
                service: name.clone(),
                failures,
                max_restarts: max,
            });
            self.fail(format!(
                "{name} reached its {max} restarts within {window:.0} s; stopping the set"
            ));
            return false;
        }
        true
    }

    fn respawn(&mut self, i: usize, reason: RestartReason) {
        self.slots[i].state = State::Spawning;
        self.actions.push(Action::Spawn {
            service: i,
            reason: Some(reason),
        });
    }

    fn kill_hung(&mut self, i: usize, now: Instant, starting: bool) {
        let s = &mut self.slots[i];
        let Some(pid) = s.pid else {
            return;
        };
        let since = s.last_beat.or(s.started).unwrap_or(now);
        s.hangs += 1;
        s.state = State::Stopping {
            why: StopWhy::Hung,
            kill_at: None,
        };
        let deadline = if starting {
            self.ready_timeout
        } else {
            s.plan.deadline
        };
        let e = Event::Hung {
            service: s.plan.name.clone(),
            pid,
            silent_ms: now.duration_since(since).as_millis() as u64,
            deadline_ms: deadline.as_millis() as u64,
            starting,
        };
        self.log(e);
        self.actions.push(Action::Signal {
            service: i,
            pid,
            signal: libc::SIGKILL,
        });
        // a ready standby takes over now, not once the hung one is reaped
        if self.slots[i].standby.ready()
            && self.slots[i].plan.restart != Restart::Never
            && self.count_failure(i, now)
        {
            self.promote(i, RestartReason::Hung, now);
        }
    }

    /// Time passed: start what may start, catch what hangs, restart what waited.
    pub fn tick(&mut self, now: Instant) {
        if self.stopping || self.failed.is_some() {
            return;
        }
        for i in 0..self.slots.len() {
            match self.slots[i].state {
                State::Pending => {
                    let deps_up = self.slots[i]
                        .plan
                        .after
                        .iter()
                        .all(|&d| self.slots[d].state == State::Up);
                    if deps_up {
                        self.slots[i].state = State::Spawning;
                        self.actions.push(Action::Spawn {
                            service: i,
                            reason: None,
                        });
                    }
                }
                State::Starting { since } if now.duration_since(since) > self.ready_timeout => {
                    if !self.set_ready() && !self.slots[i].ever_ready() {
                        let name = self.slots[i].plan.name.clone();
                        self.fail(format!(
                            "{name} sent no heartbeat within {} ms of its start",
                            self.ready_timeout.as_millis()
                        ));
                        return;
                    }
                    self.kill_hung(i, now, true);
                }
                State::Up => {
                    let s = &self.slots[i];
                    if s.last_beat
                        .is_some_and(|t| now.duration_since(t) > s.plan.deadline)
                    {
                        self.kill_hung(i, now, false);
                    }
                }
                State::Stopping {
                    why,
                    kill_at: Some(t),
                } if now >= t => {
                    self.slots[i].state = State::Stopping { why, kill_at: None };
                    if let Some(pid) = self.slots[i].pid {
                        self.actions.push(Action::Signal {
                            service: i,
                            pid,
                            signal: libc::SIGKILL,
                        });
                    }
                }
                State::Backoff { until } if now >= until => {
                    self.respawn(i, RestartReason::Exited);
                }
                _ => {}
            }
            if self.failed.is_some() {
                return;
            }
        }
        self.tick_standbys(now);
    }

    /// `dualcam restart NAME`: SIGTERM now, SIGKILL after the grace, then a new process.
    pub fn request_restart(&mut self, i: usize, now: Instant) -> Result<String, RestartRefused> {
        let s = &self.slots[i];
        let name = s.plan.name.clone();
        if self.stopping {
            return Err(RestartRefused::Stopping);
        }
        if s.swapping {
            return Err(RestartRefused::Swapping(name));
        }
        match s.state {
            State::Up | State::Starting { .. } => {
                let Some(pid) = s.pid else {
                    return Err(RestartRefused::NoProcess(name));
                };
                self.slots[i].state = State::Stopping {
                    why: StopWhy::Requested,
                    kill_at: Some(now + self.grace),
                };
                self.log(Event::RestartRequested {
                    service: name.clone(),
                });
                self.actions.push(Action::Signal {
                    service: i,
                    pid,
                    signal: libc::SIGTERM,
                });
                Ok(format!("restarting {name}"))
            }
            State::Backoff { .. } | State::Down => {
                self.log(Event::RestartRequested {
                    service: name.clone(),
                });
                self.respawn(i, RestartReason::Requested);
                Ok(format!("starting {name}"))
            }
            State::Pending | State::Spawning | State::Stopping { .. } => {
                Err(RestartRefused::NotYet(name))
            }
        }
    }

    /// A swap of service `i` began (true) or ended (false).
    pub fn set_swapping(&mut self, i: usize, on: bool) {
        self.slots[i].swapping = on;
    }

    /// A swap of service `i` is done: process `pid` (heartbeat `instance`) is now the service.
    pub fn swapped(&mut self, i: usize, pid: u32, instance: &str, now: Instant) {
        let s = &mut self.slots[i];
        s.produced_before += s.beat.take().map_or(0, |b| b.produced);
        s.pid = Some(pid);
        s.alive = true;
        s.plan.instance = instance.to_string();
        s.state = State::Up;
        s.last_beat = Some(now);
        s.started = Some(now);
        s.swapping = false;
    }

    /// The set stops: nothing is started or restarted any more, and exits are final.
    pub fn begin_shutdown(&mut self) {
        self.stopping = true;
    }

    /// The order of the way down: the controllers first (so the transmitter's watchdog takes
    /// over while it still runs), then the rest in the reverse of their start order.
    pub fn shutdown_order(&self) -> (Vec<usize>, Vec<usize>) {
        let mut started: Vec<(usize, usize)> = self
            .slots
            .iter()
            .enumerate()
            .filter_map(|(i, s)| s.start_order.map(|o| (o, i)))
            .collect();
        started.sort_unstable();
        let (controllers, rest): (Vec<usize>, Vec<usize>) = started
            .iter()
            .rev()
            .map(|&(_, i)| i)
            .partition(|&i| self.slots[i].plan.controller);
        (controllers, rest)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    fn plan(name: &str, after: &[usize]) -> ServicePlan {
        ServicePlan {
            name: name.into(),
            instance: name.into(),
            deadline: 1000 * MS,
            restart: Restart::Always,
            max_restarts: 3,
            backoff: 200 * MS,
            restart_window: 60_000 * MS,
            critical: true,
            after: after.to_vec(),
            controller: name.starts_with("controller"),
            ends_set: false,
            standby: false,
        }
    }

    fn beat(name: &str, pid: u32) -> Heartbeat {
        Heartbeat {
            instance: dualcam_ipc::fixed_name(name),
            pid,
            ..Default::default()
        }
    }

    /// The sim set's shape: transmitter ← controller ← estimator ← 2 trackers ← 2 cameras ←
    /// plant.
    fn sim_set() -> Vec<ServicePlan> {
        vec![
            plan("transmitter", &[]),
            plan("controller", &[0]),
            plan("estimator", &[1]),
            plan("tracker-ground", &[2]),
            plan("tracker-onboard", &[2]),
            plan("camera-ground", &[3]),
            plan("camera-onboard", &[4]),
            plan("plant", &[5, 6]),
        ]
    }

    /// A test driver: carries out spawns (pids from 100 on) and records the rest.
    struct Driver {
        p: Policy,
        now: Instant,
        next_pid: u32,
        events: Vec<Event>,
        signals: Vec<(usize, i32)>,
        aborted: Vec<usize>,
        ready: bool,
        /// Standbys started: (service, pid, generation).
        standbys: Vec<(usize, u32, u32)>,
        /// Promotions carried out: (service, pid, generation).
        promoted: Vec<(usize, u32, u32)>,
    }

    impl Driver {
        fn new(plans: Vec<ServicePlan>) -> Self {
            let now = Instant::now();
            Self {
                p: Policy::new(plans, 10_000 * MS, 3000 * MS, now),
                now,
                next_pid: 100,
                events: Vec::new(),
                signals: Vec::new(),
                aborted: Vec::new(),
                ready: false,
                standbys: Vec::new(),
                promoted: Vec::new(),
            }
        }

        fn run_actions(&mut self) {
            loop {
                let actions = self.p.take_actions();
                if actions.is_empty() {
                    return;
                }
                for a in actions {
                    match a {
                        Action::Spawn { service, reason } => {
                            self.next_pid += 1;
                            self.p
                                .on_spawned(service, Ok(self.next_pid), reason, self.now);
                        }
                        Action::Signal {
                            service, signal, ..
                        } => self.signals.push((service, signal)),
                        Action::Log(e) => self.events.push(e),
                        Action::SetReady => self.ready = true,
                        Action::AbortSwap { service, .. } => self.aborted.push(service),
                        Action::SpawnStandby {
                            service,
                            generation,
                        } => {
                            self.next_pid += 1;
                            self.standbys.push((service, self.next_pid, generation));
                            self.p
                                .on_standby_spawned(service, Ok(self.next_pid), self.now);
                        }
                        Action::Promote {
                            service,
                            pid,
                            generation,
                        } => self.promoted.push((service, pid, generation)),
                    }
                }
            }
        }

        fn tick(&mut self) {
            self.p.tick(self.now);
            self.run_actions();
        }

        fn advance(&mut self, d: Duration) {
            self.now += d;
            self.tick();
        }

        /// Every live process of the set beats now.
        fn all_beat(&mut self) {
            for i in 0..self.p.slots.len() {
                self.beat(i);
            }
        }

        fn beat(&mut self, i: usize) {
            let s = &self.p.slots[i];
            if let (Some(pid), true) = (s.pid, s.alive) {
                let hb = beat(&s.plan.instance, pid);
                assert!(self.p.on_beat(&hb, self.now));
                self.run_actions();
            }
        }

        fn exit(&mut self, i: usize, success: bool) {
            let e = ExitInfo {
                status: if success {
                    "exit status: 0"
                } else {
                    "signal: 9"
                }
                .into(),
                success,
                code: success.then_some(0),
                signal: (!success).then_some(9),
            };
            self.p.on_exit(i, &e, self.now);
            self.run_actions();
        }

        /// Service `i`'s standby beats now (as its generation, for a controller's).
        fn standby_beat(&mut self, i: usize) {
            let s = &self.p.slots[i].standby;
            let pid = s.pid.expect("a standby process");
            let mut hb = beat("standby", pid);
            hb.generation = s.generation;
            if s.generation > 0 {
                hb.instance = dualcam_ipc::fixed_name(&format!("controller@{}", s.generation));
            }
            assert!(self.p.on_beat(&hb, self.now));
            self.run_actions();
        }

        fn standby_exit(&mut self, i: usize) {
            let e = ExitInfo {
                status: "signal: 9".into(),
                success: false,
                code: None,
                signal: Some(9),
            };
            self.p.on_standby_exit(i, &e, self.now);
            self.run_actions();
        }

        fn count(&self, kind: &str) -> usize {
            self.events.iter().filter(|e| e.kind() == kind).count()
        }
    }

    #[test]
    fn a_slow_start_where_each_service_takes_nine_tenths_of_the_deadline_declares_nothing_hung() {
        let mut d = Driver::new(sim_set());
        d.tick();
        // each service in turn takes 0.9 × its heartbeat deadline to come up; the ones
        // already up beat every 100 ms meanwhile
        for _ in 0..8 {
            let starting: Vec<usize> = (0..8)
                .filter(|&i| matches!(d.p.slots[i].state, State::Starting { .. }))
                .collect();
            for _ in 0..9 {
                for i in 0..8 {
                    if d.p.slots[i].state == State::Up {
                        d.beat(i);
                    }
                }
                d.advance(100 * MS);
            }
            for i in starting {
                d.beat(i);
            }
            d.tick();
        }
        assert!(d.ready, "the set came up: {:?}", d.events);
        assert_eq!(d.count("hung"), 0, "{:?}", d.events);
        assert_eq!(d.count("ready"), 8);
        assert_eq!(d.count("set_ready"), 1);
        // the two trackers started together (both only wait for the estimator)
        let t = (d.p.slots[3].started, d.p.slots[4].started);
        assert_eq!(t.0, t.1);
    }

    #[test]
    fn the_old_bug_every_heartbeat_counts_while_another_service_is_starting() {
        // the transmitter is up; the controller takes 1.5 × the transmitter's deadline to start;
        // the transmitter beats all along and must not be declared hung
        let mut d = Driver::new(vec![plan("transmitter", &[]), plan("controller", &[0])]);
        d.tick();
        d.beat(0);
        d.tick();
        for _ in 0..15 {
            d.beat(0);
            d.advance(100 * MS);
        }
        d.beat(1);
        d.advance(100 * MS);
        assert_eq!(d.count("hung"), 0, "{:?}", d.events);
        assert!(d.ready);
    }

    #[test]
    fn a_service_that_hangs_during_start_up_is_caught_and_replaced() {
        let mut d = Driver::new(sim_set());
        d.tick();
        d.beat(0); // transmitter up
        d.tick();
        d.beat(1); // controller up
        d.tick();
        // the transmitter stops beating while the rest is still starting
        for _ in 0..11 {
            d.beat(1);
            d.advance(100 * MS);
        }
        assert_eq!(d.count("hung"), 1, "{:?}", d.events);
        assert!(matches!(
            d.events.iter().find(|e| e.kind() == "hung"),
            Some(Event::Hung { service, starting: false, .. }) if service == "transmitter"
        ));
        assert_eq!(d.signals, vec![(0, libc::SIGKILL)]);
        assert!(!d.ready);
        // killed and reaped: replaced at once, and the set's start goes on
        d.exit(0, false);
        assert_eq!(d.p.slots[0].restarts, 1);
        assert_eq!(d.p.slots[0].hangs, 1);
        assert!(matches!(d.p.slots[0].state, State::Starting { .. }));
        assert!(d.p.failed().is_none());
    }

    #[test]
    fn a_process_that_never_beats_fails_the_first_start_but_is_replaced_later() {
        let mut d = Driver::new(vec![plan("a", &[])]);
        d.tick();
        d.advance(10_001 * MS);
        assert!(
            d.p.failed()
                .unwrap()
                .contains("a sent no heartbeat within 10000 ms"),
            "{:?}",
            d.p.failed()
        );
        // once the set has been up, a restarted process that never beats is hung
        let mut d = Driver::new(vec![plan("a", &[])]);
        d.tick();
        d.beat(0);
        d.exit(0, false);
        d.advance(200 * MS);
        assert!(matches!(d.p.slots[0].state, State::Starting { .. }));
        d.advance(10_001 * MS);
        assert!(d.p.failed().is_none());
        assert!(matches!(
            d.events.last(),
            Some(Event::Hung { starting: true, .. })
        ));
    }

    #[test]
    fn the_first_restart_is_at_once_then_they_back_off_doubling_and_a_crash_loop_stops_the_set() {
        let mut d = Driver::new(vec![plan("a", &[])]);
        d.tick();
        d.beat(0);
        let mut delays = Vec::new();
        for _ in 0..3 {
            d.exit(0, false);
            let State::Backoff { until } = d.p.slots[0].state else {
                panic!("not backing off: {:?}", d.p.slots[0].state);
            };
            let wait = until.duration_since(d.now);
            delays.push(wait);
            if wait.is_zero() {
                d.tick();
            } else {
                // not before its time
                d.advance(wait - MS);
                assert!(matches!(d.p.slots[0].state, State::Backoff { .. }));
                d.advance(MS);
            }
            assert!(matches!(d.p.slots[0].state, State::Starting { .. }));
            d.beat(0);
        }
        assert_eq!(delays, vec![Duration::ZERO, 200 * MS, 400 * MS]);
        assert_eq!(d.p.slots[0].restarts, 3);
        // the fourth failure is one more than max-restarts = 3
        d.exit(0, false);
        assert_eq!(
            d.p.failed(),
            Some("a reached its 3 restarts within 60 s; stopping the set")
        );
        assert_eq!(d.count("give_up"), 1);
        d.advance(10_000 * MS);
        assert_eq!(d.p.slots[0].restarts, 3, "nothing restarts after a give-up");
    }

    #[test]
    fn a_completed_ends_set_service_ends_the_run_and_a_failed_one_fails_it() {
        let mut plans = vec![plan("tracker", &[]), plan("player", &[0])];
        plans[1].ends_set = true;
        plans[1].restart = Restart::Never;
        let mut d = Driver::new(plans.clone());
        d.tick();
        d.all_beat();
        d.tick();
        d.all_beat();
        assert!(d.p.completed().is_none());
        d.exit(1, true);
        assert_eq!(d.p.completed(), Some("player"));
        assert!(d.p.failed().is_none(), "{:?}", d.p.failed());
        // the same exit failing is a failure of a critical service, not a completion
        let mut d = Driver::new(plans.clone());
        d.tick();
        d.all_beat();
        d.tick();
        d.all_beat();
        d.exit(1, false);
        assert!(d.p.completed().is_none());
        assert!(d.p.failed().is_some_and(|f| f.contains("player")));
        // without ends-set a clean exit of a never-restarted critical service fails the set
        plans[1].ends_set = false;
        let mut d = Driver::new(plans);
        d.tick();
        d.all_beat();
        d.tick();
        d.all_beat();
        d.exit(1, true);
        assert!(d.p.completed().is_none());
        assert!(d.p.failed().is_some());
    }

    #[test]
    fn policies_decide_what_an_exit_restarts_and_requested_restarts_are_not_failures() {
        let mut plans = vec![
            plan("always", &[]),
            plan("on-failure", &[]),
            plan("never", &[]),
        ];
        plans[1].restart = Restart::OnFailure;
        plans[2].restart = Restart::Never;
        plans[1].critical = false;
        plans[2].critical = false;
        let mut d = Driver::new(plans);
        d.tick();
        d.all_beat();
        d.exit(0, true);
        d.exit(1, true);
        d.exit(2, false);
        assert!(matches!(d.p.slots[0].state, State::Backoff { .. }));
        assert_eq!(d.p.slots[1].state, State::Down);
        assert_eq!(d.p.slots[2].state, State::Down);
        assert!(d.p.failed().is_none());
        // a requested restart: SIGTERM, SIGKILL after the grace, replaced without a backoff
        d.advance(200 * MS);
        d.beat(0);
        assert!(d.p.request_restart(0, d.now).is_ok());
        d.run_actions();
        assert_eq!(d.signals.last(), Some(&(0, libc::SIGTERM)));
        d.advance(3001 * MS);
        assert_eq!(d.signals.last(), Some(&(0, libc::SIGKILL)));
        d.exit(0, false);
        assert!(matches!(d.p.slots[0].state, State::Starting { .. }));
        assert_eq!(
            d.p.slots[0].failures, 1,
            "the requested restart is not a failure"
        );
        // a service that is down is started again on request
        assert!(d.p.request_restart(2, d.now).is_ok());
        d.run_actions();
        assert!(matches!(d.p.slots[2].state, State::Starting { .. }));
    }

    #[test]
    fn a_kill_during_a_swap_aborts_the_swap_and_restarts_the_running_generation() {
        let mut d = Driver::new(sim_set());
        d.tick();
        for _ in 0..8 {
            d.all_beat();
            d.tick();
        }
        assert!(d.ready);
        d.p.set_swapping(1, true);
        assert_eq!(
            d.p.request_restart(1, d.now),
            Err(RestartRefused::Swapping("controller".into()))
        );
        let old = d.p.slots[1].pid.unwrap();
        d.exit(1, false);
        assert_eq!(d.aborted, vec![1]);
        assert!(matches!(d.p.slots[1].state, State::Backoff { .. }));
        d.advance(200 * MS);
        assert_ne!(d.p.slots[1].pid, Some(old));
        assert_eq!(d.p.slots[1].restarts, 1);
    }

    #[test]
    fn a_done_swap_hands_the_slot_to_the_new_process_and_its_heartbeats() {
        let mut d = Driver::new(vec![plan("controller", &[])]);
        d.tick();
        d.beat(0);
        d.p.slots[0].beat = Some(Heartbeat {
            produced: 50,
            ..beat("controller", d.p.slots[0].pid.unwrap())
        });
        d.p.set_swapping(0, true);
        d.p.swapped(0, 900, "controller@2", d.now);
        assert!(d.p.on_beat(&beat("controller@2", 900), d.now));
        assert!(
            !d.p.on_beat(&beat("controller", 101), d.now),
            "the old one is gone"
        );
        assert_eq!(d.p.slots[0].produced_before, 50);
        assert!(!d.p.slots[0].swapping);
    }

    #[test]
    fn the_way_down_stops_the_controllers_first_then_the_rest_in_reverse_start_order() {
        let mut d = Driver::new(sim_set());
        d.tick();
        for _ in 0..8 {
            d.all_beat();
            d.tick();
        }
        d.p.begin_shutdown();
        let (controllers, rest) = d.p.shutdown_order();
        assert_eq!(controllers, vec![1]);
        let names: Vec<&str> = rest
            .iter()
            .map(|&i| d.p.slots[i].plan.name.as_str())
            .collect();
        assert_eq!(
            names,
            [
                "plant",
                "camera-onboard",
                "camera-ground",
                "tracker-onboard",
                "tracker-ground",
                "estimator",
                "transmitter"
            ]
        );
        // exits on the way down are final
        d.exit(0, false);
        assert_eq!(d.p.slots[0].state, State::Down);
        d.advance(10_000 * MS);
        assert_eq!(d.p.slots[0].restarts, 0);
    }

    #[test]
    fn a_service_that_exits_before_its_first_heartbeat_fails_the_start() {
        let mut d = Driver::new(vec![plan("a", &[]), plan("b", &[0])]);
        d.tick();
        d.exit(0, false);
        assert!(d.p.failed().unwrap().contains("a exited during start-up"));
        assert!(d.p.slots[1].pid.is_none(), "b never started");
    }

    #[test]
    fn the_final_heartbeat_of_a_reaped_process_updates_its_counters_only() {
        let mut d = Driver::new(vec![plan("a", &[])]);
        d.tick();
        d.beat(0);
        let pid = d.p.slots[0].pid.unwrap();
        d.exit(0, false);
        let last = d.p.slots[0].last_beat;
        let fin = Heartbeat {
            produced: 7,
            ..beat("a", pid)
        };
        d.now += 50 * MS;
        assert!(d.p.on_beat(&fin, d.now));
        assert_eq!(d.p.slots[0].last_beat, last);
        assert_eq!(d.p.slots[0].produced_total(), 7);
        // its successor folds the old process's count in
        d.advance(200 * MS);
        d.beat(0);
        assert_eq!(d.p.slots[0].produced_before, 7);
    }

    #[test]
    fn a_hung_service_whose_policy_is_never_is_not_restarted_and_a_critical_one_fails_the_set() {
        let mut plans = vec![plan("transmitter", &[]), plan("plant", &[0])];
        plans[1].restart = Restart::Never;
        let mut d = Driver::new(plans);
        d.tick();
        d.all_beat();
        d.tick();
        d.all_beat();
        assert!(d.ready);
        // the plant stops beating (SIGSTOP): killed as hung, and then not restarted
        for _ in 0..11 {
            d.beat(0);
            d.advance(100 * MS);
        }
        assert_eq!(d.signals, vec![(1, libc::SIGKILL)]);
        d.exit(1, false);
        assert_eq!(d.p.slots[1].state, State::Down);
        assert_eq!(d.p.slots[1].restarts, 0, "never means never");
        assert!(
            d.p.failed().unwrap().contains("plant is down: it hung"),
            "{:?}",
            d.p.failed()
        );
        // a non-critical one that ends leaves the set flying
        let mut plans = vec![plan("transmitter", &[]), plan("logger", &[0])];
        plans[1].restart = Restart::Never;
        plans[1].critical = false;
        let mut d = Driver::new(plans);
        d.tick();
        d.all_beat();
        d.tick();
        d.all_beat();
        d.exit(1, false);
        assert_eq!(d.p.slots[1].state, State::Down);
        assert!(d.p.failed().is_none());
        // a critical `never` that is killed fails the set at once, with the reason
        let mut plans = vec![plan("plant", &[])];
        plans[0].restart = Restart::Never;
        let mut d = Driver::new(plans);
        d.tick();
        d.beat(0);
        d.exit(0, false);
        assert!(
            d.p.failed().unwrap().contains(
                "plant is down: it exited (signal: 9) and its policy does not restart it"
            ),
            "{:?}",
            d.p.failed()
        );
    }

    #[test]
    fn the_restart_budget_decays_failures_older_than_the_window_are_forgotten() {
        let mut plans = vec![plan("a", &[])];
        plans[0].max_restarts = 2;
        plans[0].restart_window = 10_000 * MS;
        let mut d = Driver::new(plans);
        d.tick();
        d.beat(0);
        // a crash every 6 s: never more than 2 within 10 s, so it flies on for ever
        for n in 0..10 {
            d.exit(0, false);
            assert!(d.p.failed().is_none(), "crash {n}: {:?}", d.p.failed());
            d.advance(6_000 * MS);
            d.beat(0);
        }
        assert_eq!(d.p.slots[0].failures, 10);
        assert_eq!(d.p.slots[0].restarts, 10);
        // three within the window are one more than the budget
        d.exit(0, false);
        d.advance(500 * MS);
        d.beat(0);
        d.exit(0, false);
        assert!(
            d.p.failed()
                .is_some_and(|f| f.contains("reached its 2 restarts within 10 s")),
            "{:?}",
            d.p.failed()
        );
    }

    /// transmitter ← controller (standby) ← estimator (standby), all up, each standby ready.
    fn standby_set() -> Driver {
        let mut plans = vec![
            plan("transmitter", &[]),
            plan("controller", &[0]),
            plan("estimator", &[1]),
        ];
        plans[1].standby = true;
        plans[2].standby = true;
        let mut d = Driver::new(plans);
        d.tick();
        d.beat(0);
        d.tick();
        assert!(d.standbys.is_empty(), "no standby before its service is up");
        d.beat(1);
        d.tick();
        d.beat(2);
        d.tick();
        assert!(d.ready);
        // each standby started once its own service was up; the controller's takes the next
        // generation (its active is 1)
        assert_eq!(d.standbys.len(), 2, "{:?}", d.events);
        assert_eq!((d.standbys[0].0, d.standbys[0].2), (1, 2));
        assert_eq!((d.standbys[1].0, d.standbys[1].2), (2, 0));
        for i in [1, 2] {
            assert!(
                !d.p.slots[i].standby.ready(),
                "not ready before its heartbeat"
            );
            d.standby_beat(i);
            assert!(d.p.slots[i].standby.ready());
        }
        assert_eq!(d.count("standby_ready"), 2);
        d
    }

    #[test]
    fn the_active_dies_and_its_standby_takes_over_at_once() {
        let mut d = standby_set();
        let standby = d.p.slots[1].standby.pid.unwrap();
        let restarts = d.p.slots[1].restarts;
        d.exit(1, false);
        assert_eq!(d.promoted, [(1, standby, 2)]);
        let s = &d.p.slots[1];
        assert_eq!((s.pid, s.alive, s.state), (Some(standby), true, State::Up));
        assert_eq!(
            s.plan.instance, "controller@2",
            "its beats are the service's now"
        );
        assert_eq!((s.restarts, s.promotions, s.failures), (restarts, 1, 1));
        assert_eq!(d.count("restart") + d.count("backoff"), 0, "{:?}", d.events);
        // its beats keep it up; a new standby follows at once, with the next generation
        d.tick();
        assert_eq!(d.standbys.len(), 3);
        assert_eq!(d.standbys[2], (1, d.standbys[2].1, 3));
        d.beat(1);
        assert_eq!(d.count("hung"), 0);
        // the estimator's standby is promoted the same way, its generation 0
        let standby = d.p.slots[2].standby.pid.unwrap();
        d.exit(2, false);
        assert_eq!(d.promoted[1], (2, standby, 0));
    }

    #[test]
    fn a_standby_that_dies_is_replaced_and_the_active_is_not_touched() {
        let mut d = standby_set();
        let active = d.p.slots[1].pid;
        d.standby_exit(1);
        assert!(d.signals.is_empty());
        assert_eq!(d.p.slots[1].pid, active);
        assert_eq!(d.p.slots[1].state, State::Up);
        assert_eq!(d.count("standby_exit"), 1);
        // replaced after the service's backoff, not before
        d.all_beat();
        d.advance(100 * MS);
        assert_eq!(d.standbys.len(), 2);
        d.all_beat();
        d.advance(150 * MS);
        assert_eq!(d.standbys.len(), 3);
        assert_eq!(d.standbys[2].0, 1);
        assert!(d.p.failed().is_none());
    }

    #[test]
    fn both_gone_the_service_restarts_as_without_a_standby() {
        let mut d = standby_set();
        d.standby_exit(1);
        d.exit(1, false);
        assert!(d.promoted.is_empty());
        assert_eq!(d.count("backoff"), 1);
        d.advance(250 * MS);
        assert_eq!(d.count("restart"), 1, "{:?}", d.events);
        // a standby that has not beaten yet is no standby to promote either
        let mut d = standby_set();
        d.standby_exit(2);
        d.all_beat();
        d.advance(250 * MS);
        assert!(matches!(
            d.p.slots[2].standby.state,
            StandbyState::Starting { .. }
        ));
        d.exit(2, false);
        assert!(d.promoted.is_empty());
        assert_eq!(d.count("backoff"), 1);
    }

    #[test]
    fn a_hung_active_is_killed_and_its_standby_promoted_without_waiting_for_the_reap() {
        let mut d = standby_set();
        let (hung, standby) = (d.p.slots[1].pid.unwrap(), d.p.slots[1].standby.pid.unwrap());
        for _ in 0..11 {
            for i in [0, 2] {
                d.beat(i);
                d.standby_beat(i.max(1));
            }
            d.standby_beat(1);
            d.advance(100 * MS);
        }
        assert_eq!(d.signals, [(1, libc::SIGKILL)]);
        assert_eq!(d.count("hung"), 1);
        assert_eq!(d.promoted, [(1, standby, 2)]);
        assert_eq!(d.p.slots[1].pid, Some(standby));
        assert_ne!(d.p.slots[1].pid, Some(hung));
        assert_eq!(d.p.slots[1].hangs, 1);
    }

    #[test]
    fn a_stall_promotes_once_and_a_stall_of_the_promoted_process_soon_after_is_held_off() {
        let mut d = standby_set();
        let standby = d.p.slots[2].standby.pid.unwrap();
        assert!(d.p.on_stalled(2, 2, d.now));
        d.run_actions();
        assert_eq!(d.promoted, [(2, standby, 0)]);
        assert!(matches!(
            d.events.iter().rev().find(|e| e.kind() == "promoted"),
            Some(Event::Promoted {
                reason: RestartReason::Stalled,
                ..
            })
        ));
        // a new standby, ready
        d.tick();
        d.standby_beat(2);
        assert!(d.p.slots[2].standby.ready());
        // the promoted process stalls too, 0.5 s on: the stall follows the stage's messages,
        // not its process; nothing is killed, said once
        let signals = d.signals.len();
        d.advance(500 * MS);
        assert!(!d.p.on_stalled(2, 2, d.now));
        assert!(!d.p.on_stalled(2, 3, d.now));
        d.run_actions();
        assert_eq!(d.signals.len(), signals);
        assert_eq!(d.promoted.len(), 1);
        let held: Vec<_> = d
            .events
            .iter()
            .filter(|e| matches!(e, Event::Warning { message } if message.contains("held off")))
            .collect();
        assert_eq!(held.len(), 1, "{:?}", d.events);
        // an exit is never held off
        d.exit(2, false);
        assert_eq!(d.promoted.len(), 2);
        // and after the hold-off a stall promotes again
        for _ in 0..22 {
            d.all_beat();
            if d.p.slots[2].standby.pid.is_some() {
                d.standby_beat(2);
            }
            d.advance(100 * MS);
        }
        assert_eq!(d.promoted.len(), 2, "{:?}", d.events);
        assert!(d.p.on_stalled(2, 2, d.now));
        d.run_actions();
        assert_eq!(d.promoted.len(), 3);
    }

    #[test]
    fn an_active_that_dies_during_a_swap_aborts_it_and_its_standby_flies() {
        let mut d = standby_set();
        d.p.set_swapping(1, true);
        let standby = d.p.slots[1].standby.pid.unwrap();
        d.exit(1, false);
        assert_eq!(d.aborted, [1]);
        assert_eq!(d.promoted, [(1, standby, 2)]);
        // no standby is started while a swap is on (it would take the swap's generations)
        d.tick();
        assert_eq!(d.standbys.len(), 2);
        d.p.set_swapping(1, false);
        d.tick();
        assert_eq!(d.standbys.len(), 3);
    }

    #[test]
    fn a_hung_standby_is_killed_and_replaced() {
        let mut d = standby_set();
        let standby = d.p.slots[2].standby.pid.unwrap();
        for _ in 0..11 {
            d.all_beat();
            d.standby_beat(1);
            d.advance(100 * MS);
        }
        assert_eq!(d.signals, [(2, libc::SIGKILL)], "{:?}", d.events);
        assert_eq!(d.p.slots[2].standby.state, StandbyState::Stopping);
        // a stopping standby is not promoted
        assert!(!d.p.slots[2].standby.ready());
        assert_eq!(d.p.slots[2].standby.pid, Some(standby));
        d.standby_exit(2);
        d.all_beat();
        d.standby_beat(1);
        d.advance(250 * MS);
        assert_eq!(d.standbys.last().unwrap().0, 2);
    }

    #[test]
    fn a_standby_in_a_crash_loop_is_given_up_and_the_service_flies_on() {
        let mut d = standby_set();
        for _ in 0..4 {
            d.standby_exit(2);
            for _ in 0..40 {
                d.all_beat();
                d.standby_beat(1);
                d.advance(100 * MS);
            }
        }
        assert_eq!(d.p.slots[2].standby.state, StandbyState::Off);
        assert!(d.p.failed().is_none());
        assert_eq!(d.p.slots[2].state, State::Up);
        assert!(
            d.events.iter().any(
                |e| matches!(e, Event::Warning { message } if message.contains("none is kept"))
            )
        );
    }

    #[test]
    fn promotions_count_against_the_restart_budget_and_a_requested_restart_does_not() {
        let mut d = standby_set();
        // a requested restart: SIGTERM, and the standby takes over without a failure counted
        d.p.request_restart(2, d.now).unwrap();
        d.run_actions();
        assert_eq!(d.signals, [(2, libc::SIGTERM)]);
        d.exit(2, true);
        assert_eq!(d.promoted.len(), 1);
        assert_eq!(d.p.slots[2].failures, 0);
        // crashes: each promotion is a failure; past max_restarts (3) the set stops
        for n in 0..4 {
            d.tick();
            d.standby_beat(2);
            d.exit(2, false);
            if n < 3 {
                assert!(d.p.failed().is_none(), "after {} crashes", n + 1);
            }
        }
        assert!(
            d.p.failed().unwrap().contains("estimator"),
            "{:?}",
            d.p.failed()
        );
        assert_eq!(d.promoted.len(), 4);
    }
}
