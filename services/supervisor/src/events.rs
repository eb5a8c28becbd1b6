//! The supervisor's event log: `events.log` in the run directory, one JSON object a line.
//!
//! Every line has `t` (CLOCK_MONOTONIC seconds, the clock of every `Trace` stamp), `unix`
//! (wall-clock seconds) and `event` (the variant's snake-case name), then the variant's
//! fields. Readers (tests, `dualcam` commands, log shippers) match on fields, never on the
//! wording of [`Event::human`], which is what `dualcam up` prints on its console.
//!
//! ```json
//! {"t":1234.567,"unix":1765781234.1,"event":"hung","service":"transmitter","pid":4242,"silent_ms":1003,"deadline_ms":1000}
//! ```

use std::io::Write;

use serde::{Deserialize, Serialize};

/// One thing the supervisor did or saw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// A service's process was started (first start of the set).
    Start { service: String, pid: u32 },
    /// A process sent its first heartbeat, `after_ms` after it was started.
    Ready {
        service: String,
        pid: u32,
        after_ms: f64,
    },
    /// Every service of the set is up for the first time.
    SetReady { services: usize, after_ms: f64 },
    /// Another host of a split set was heard from again, or has gone unheard (its table
    /// stopped coming: the link or its supervisor is down).
    RemoteHost { host: String, reachable: bool },
    /// Another host's supervisor asked this one to restart a service.
    RemoteRequest {
        from: String,
        service: String,
        id: u64,
        ok: bool,
        message: String,
    },
    /// No heartbeat within the deadline (`starting`: none since the process started, within
    /// the ready timeout): the process is killed and replaced.
    Hung {
        service: String,
        pid: u32,
        silent_ms: u64,
        deadline_ms: u64,
        starting: bool,
    },
    /// A process ended; `code` or `signal` says how.
    Exit {
        service: String,
        pid: u32,
        status: String,
        success: bool,
        code: Option<i32>,
        signal: Option<i32>,
    },
    /// A replacement process was started (`restart` counts this service's restarts).
    Restart {
        service: String,
        pid: u32,
        restart: u32,
        reason: RestartReason,
    },
    /// A restart waits `delay_ms` (the backoff doubles with each failure).
    Backoff {
        service: String,
        delay_ms: u64,
        failures: u32,
    },
    /// The service ended and its policy does not restart it.
    Down { service: String },
    /// The service failed more often than its `max_restarts`: the set stops.
    GiveUp {
        service: String,
        failures: u32,
        max_restarts: u32,
    },
    /// A process could not be started at all.
    SpawnFailed { service: String, error: String },
    /// `dualcam restart NAME`.
    RestartRequested { service: String },
    /// A hot swap's step: `started`, `progress`, `done`, `aborted` or `refused`.
    Swap {
        service: String,
        phase: SwapPhase,
        message: String,
    },
    /// Controllers stopped first so that the transmitter's watchdog takes over.
    Failsafe { message: String },
    /// The recorder's ring wrote the seconds around a trigger to `file` (written by the
    /// recorder, not the supervisor).
    RingSaved {
        file: String,
        trigger: String,
        /// Later triggers the save took in (absent in runs before they were listed).
        #[serde(default)]
        joined: Vec<String>,
        messages: u64,
    },
    /// The set stops, and why (`duration`, `signal`, `dualcam stop`, `failure`).
    Stop {
        reason: String,
        detail: Option<String>,
    },
    /// A service's process was stopped on the way down.
    Stopped {
        service: String,
        pid: u32,
        status: String,
        killed: bool,
    },
    /// Resources of dead iceoryx2 nodes were removed.
    CleanedDeadNodes { count: u64 },
    /// What an earlier run whose supervisor died left behind was removed.
    CleanedStaleRun {
        run: String,
        supervisor_pid: u32,
        files: usize,
    },
    /// The CPU wake-up latency (PM QoS) request.
    CpuLatency {
        requested_us: u32,
        held: bool,
        effective_us: Option<i64>,
        error: Option<String>,
    },
    /// systemd was told READY, STOPPING, or the watchdog period.
    Systemd { message: String },
    /// Something worth a look that changes nothing (a file that cannot be made owner-only).
    Warning { message: String },
    /// A warm standby was started (a controller's as `generation`).
    StandbyStart {
        service: String,
        pid: u32,
        generation: u32,
    },
    /// A standby sent its first heartbeat: it can take over.
    StandbyReady {
        service: String,
        pid: u32,
        generation: u32,
        after_ms: f64,
    },
    /// A standby ended (it is replaced; the active process is not touched).
    StandbyExit {
        service: String,
        pid: u32,
        status: String,
    },
    /// A promoted controller's generation flies: the transmitter forwards it from `from_seq`,
    /// `after_ms` after the promotion.
    Failover {
        service: String,
        generation: u32,
        from_seq: u64,
        after_ms: f64,
        requests: u32,
    },
    /// The vehicle was flying and is down now (`cause`).
    VehicleDown { cause: String },
    /// The flight controller's firmware rebooted while the vehicle flew.
    FirmwareRebooted { detail: String },
    /// A stage stopped answering its upstream: `behind_frames` frames came in with no output
    /// (see `stall`); its process is killed and its standby promoted.
    Stalled {
        service: String,
        pid: u32,
        behind_frames: u64,
    },
    /// The active process exited or hung (`reason`) and its standby `pid` took over.
    Promoted {
        service: String,
        pid: u32,
        from_pid: u32,
        generation: u32,
        reason: RestartReason,
    },
}

/// Why a service was restarted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RestartReason {
    /// It exited and its policy restarts it.
    Exited,
    /// It stopped sending heartbeats and was killed.
    Hung,
    /// It stalled (frames came to its stage, nothing came out; see `stall.rs`) and was
    /// killed.
    Stalled,
    /// `dualcam restart`.
    Requested,
}

/// The steps of a swap in [`Event::Swap`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SwapPhase {
    Started,
    Progress,
    Done,
    Aborted,
    Refused,
    /// The new generation left the envelope (or died) on probation: the old one flies again.
    RolledBack,
}

impl Event {
    /// The variant's name, as in the log's `event` field.
    pub fn kind(&self) -> String {
        serde_json::to_value(self)
            .ok()
            .and_then(|v| v["event"].as_str().map(str::to_string))
            .unwrap_or_default()
    }

    /// The line for a person at the console.
    pub fn human(&self) -> String {
        match self {
            Event::Start { service, pid } => format!("start {service} pid {pid}"),
            Event::Ready {
                service, after_ms, ..
            } => format!("ready {service} after {after_ms:.0} ms"),
            Event::SetReady { services, after_ms } => {
                format!("all {services} services up after {after_ms:.0} ms")
            }
            Event::RemoteHost { host, reachable } => {
                if *reachable {
                    format!("host {host}: its supervisor is heard")
                } else {
                    format!("host {host}: unreachable (its supervisor's table stopped coming)")
                }
            }
            Event::RemoteRequest {
                from,
                service,
                id,
                message,
                ..
            } => format!("{from} asked to restart {service} (request {id}): {message}"),
            Event::Hung {
                service,
                silent_ms,
                starting,
                ..
            } => format!(
                "hung {service}: no heartbeat for {silent_ms} ms{}; replacing it",
                if *starting { " since it started" } else { "" }
            ),
            Event::Exit {
                service, status, ..
            } => format!("exit {service} ({status})"),
            Event::Restart {
                service,
                pid,
                restart,
                reason,
            } => format!("restart {service} pid {pid} (restart {restart}, {reason:?})"),
            Event::Backoff {
                service, delay_ms, ..
            } => format!("{service}: restarting in {delay_ms} ms"),
            Event::Down { service } => {
                format!("{service} is down (its policy does not restart it)")
            }
            Event::GiveUp {
                service,
                max_restarts,
                ..
            } => format!("{service} reached its {max_restarts} restarts; stopping the set"),
            Event::SpawnFailed { service, error } => format!("cannot start {service}: {error}"),
            Event::RestartRequested { service } => format!("restart requested for {service}"),
            Event::Swap {
                service, message, ..
            } => format!("swap {service}: {message}"),
            Event::Failsafe { message } => format!("failsafe: {message}"),
            Event::RingSaved {
                file,
                trigger,
                joined,
                messages,
            } => {
                let also = if joined.is_empty() {
                    String::new()
                } else {
                    format!(", then {}", joined.join(", "))
                };
                format!("ring saved {file} ({trigger}{also}, {messages} messages)")
            }
            Event::Stop { reason, detail } => match detail {
                Some(d) => format!("stopping ({reason}): {d}"),
                None => format!("stopping ({reason})"),
            },
            Event::Stopped {
                service,
                status,
                killed,
                ..
            } => format!(
                "stopped {service} ({status}{})",
                if *killed { ", killed" } else { "" }
            ),
            Event::CleanedDeadNodes { count } => format!("cleaned {count} dead iceoryx2 node(s)"),
            Event::CleanedStaleRun {
                run,
                supervisor_pid,
                files,
            } => format!(
                "removed {files} file(s) left by run {run} (its supervisor, pid {supervisor_pid}, died)"
            ),
            Event::CpuLatency {
                requested_us,
                held: true,
                effective_us,
                ..
            } => format!(
                "cpu wake-up latency held at {requested_us} µs (effective {} µs)",
                effective_us.map_or("?".into(), |v| v.to_string())
            ),
            Event::CpuLatency {
                requested_us,
                error,
                ..
            } => format!(
                "warning: cpu wake-up latency of {requested_us} µs not held: {}; wakes will be slower",
                error.as_deref().unwrap_or("refused")
            ),
            Event::Systemd { message } => format!("systemd: {message}"),
            Event::Warning { message } => format!("warning: {message}"),
            Event::StandbyStart {
                service,
                pid,
                generation,
            } => format!(
                "standby of {service} started, pid {pid}{}",
                gen_note(*generation)
            ),
            Event::StandbyReady {
                service, after_ms, ..
            } => format!("standby of {service} ready after {after_ms:.0} ms"),
            Event::StandbyExit {
                service,
                pid,
                status,
            } => format!("standby of {service} (pid {pid}) exited ({status}); replacing it"),
            Event::VehicleDown { cause } => format!("VEHICLE DOWN: {cause}"),
            Event::FirmwareRebooted { detail } => format!("FIRMWARE REBOOTED: {detail}"),
            Event::Stalled {
                service,
                pid,
                behind_frames,
            } => format!(
                "stalled {service} (pid {pid}): {behind_frames} frames in and nothing out; killing it"
            ),
            Event::Failover {
                service,
                generation,
                from_seq,
                after_ms,
                ..
            } => format!(
                "failover of {service}: the transmitter forwards generation {generation} from frame {from_seq}, {after_ms:.1} ms after the promotion"
            ),
            Event::Promoted {
                service,
                pid,
                from_pid,
                generation,
                reason,
            } => format!(
                "promoted the standby of {service}: pid {pid}{} replaces {from_pid} ({})",
                gen_note(*generation),
                match reason {
                    RestartReason::Exited => "it exited",
                    RestartReason::Hung => "it hung",
                    RestartReason::Stalled => "it stalled",
                    RestartReason::Requested => "restart requested",
                }
            ),
        }
    }
}

fn gen_note(generation: u32) -> String {
    if generation == 0 {
        String::new()
    } else {
        format!(" (generation {generation})")
    }
}

/// The writer of `events.log`.
pub struct EventLog {
    file: std::fs::File,
    /// Print the human line on stdout too.
    console: bool,
}

impl EventLog {
    /// Writes to `file`; `console` prints each event's human line on stdout as well.
    pub fn new(file: std::fs::File, console: bool) -> Self {
        Self { file, console }
    }

    /// Appends `e` (a failed write is reported once on stderr by tracing, never fatal: the
    /// set keeps flying without its log).
    pub fn log(&mut self, e: &Event) {
        // one write for the whole line, so that another appender's lines never cut it
        let line = dualcam_runtime::event_line(serde_json::to_value(e).unwrap_or_default());
        if let Err(err) = self.file.write_all(line.as_bytes()) {
            tracing::warn!("events.log not written: {err}");
        }
        let line = e.human();
        if self.console {
            console(&line);
        } else {
            tracing::info!("{line}");
        }
    }
}

/// Reads an `events.log`: every line that parses, with its `t` (lines that do not parse are
/// skipped: a log cut short by a crash keeps its complete lines).
pub fn read(text: &str) -> Vec<(f64, Event)> {
    text.lines()
        .filter_map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).ok()?;
            let t = v["t"].as_f64()?;
            let e: Event = serde_json::from_value(v).ok()?;
            Some((t, e))
        })
        .collect()
}

/// The events of the run in `dir` so far (its `events.log`; none when it is not there yet).
pub fn read_run(dir: &std::path::Path) -> Vec<(f64, Event)> {
    read(&std::fs::read_to_string(dir.join("events.log")).unwrap_or_default())
}

/// The pid of `service`'s newest process among `events` (its start or its last restart).
pub fn newest_pid(events: &[(f64, Event)], service: &str) -> Option<u32> {
    events.iter().rev().find_map(|(_, e)| match e {
        Event::Start { service: s, pid }
        | Event::Restart {
            service: s, pid, ..
        }
        | Event::Promoted {
            service: s, pid, ..
        } if s == service => Some(*pid),
        _ => None,
    })
}

/// Prints `line` on stdout; a closed stdout (the console went away) is not the set's
/// problem: the supervisor goes on and the event log keeps everything.
pub fn console(line: &str) {
    let _ = writeln!(std::io::stdout().lock(), "{line}");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn events_are_json_lines_with_their_kind_and_fields_and_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("events.log");
        let mut log = EventLog::new(std::fs::File::create(&path).unwrap(), false);
        let hung = Event::Hung {
            service: "transmitter".into(),
            pid: 42,
            silent_ms: 1003,
            deadline_ms: 1000,
            starting: false,
        };
        log.log(&hung);
        log.log(&Event::Stop {
            reason: "signal".into(),
            detail: None,
        });
        let text = std::fs::read_to_string(&path).unwrap();
        let first: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
        assert_eq!(first["event"], "hung");
        assert_eq!(first["service"], "transmitter");
        assert_eq!(first["silent_ms"], 1003);
        assert!(first["t"].as_f64().unwrap() > 0.0);
        let back = read(&format!("{text}{{\"cut short"));
        assert_eq!(back.len(), 2);
        assert_eq!(back[0].1, hung);
        assert_eq!(hung.kind(), "hung");
        assert!(hung.human().contains("no heartbeat for 1003 ms"));
    }
}
