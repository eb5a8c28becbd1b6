//! systemd readiness and watchdog (`Type=notify`, `WatchdogSec=`), through the `sd-notify`
//! crate: READY=1 once every service of the set is up, WATCHDOG=1 from the supervisor's loop
//! at half the watchdog period (so a stalled loop gets the unit restarted), STOPPING=1 on the
//! way down. Without `NOTIFY_SOCKET` (not under systemd) every call does nothing.

use std::time::{Duration, Instant};

use sd_notify::NotifyState;

/// The supervisor's link to its service manager.
#[derive(Debug)]
pub struct Notifier {
    enabled: bool,
    /// Half of `WATCHDOG_USEC`, when the manager asks for a watchdog.
    ping: Option<Duration>,
    next_ping: Option<Instant>,
}

impl Notifier {
    /// From `NOTIFY_SOCKET` and `WATCHDOG_USEC`/`WATCHDOG_PID` of the environment.
    pub fn from_env() -> Self {
        let enabled = std::env::var_os("NOTIFY_SOCKET").is_some();
        let mut usec = 0u64;
        let watchdog = enabled && sd_notify::watchdog_enabled(false, &mut usec) && usec > 0;
        Self {
            enabled,
            ping: watchdog.then(|| Duration::from_micros(usec / 2)),
            next_ping: None,
        }
    }

    /// What the manager asked for, for the event log (`None` when not under one).
    pub fn describe(&self) -> Option<String> {
        self.enabled.then(|| match self.ping {
            Some(p) => format!(
                "notify socket set; watchdog pinged every {} ms",
                p.as_millis()
            ),
            None => "notify socket set; no watchdog".to_string(),
        })
    }

    fn send(&self, states: &[NotifyState]) -> Option<String> {
        if !self.enabled {
            return None;
        }
        sd_notify::notify(false, states)
            .err()
            .map(|e| format!("cannot notify the service manager: {e}"))
    }

    /// READY=1 with a status line; returns what to log.
    pub fn ready(&self, services: usize) -> Option<String> {
        if !self.enabled {
            return None;
        }
        let status = format!("{services} services up");
        Some(
            self.send(&[NotifyState::Ready, NotifyState::Status(&status)])
                .unwrap_or_else(|| format!("READY=1 ({status})")),
        )
    }

    /// WATCHDOG=1 when it is due (called from every pass of the loop).
    pub fn keep_alive(&mut self, now: Instant) {
        let Some(ping) = self.ping else {
            return;
        };
        if self.next_ping.is_none_or(|t| now >= t) {
            self.next_ping = Some(now + ping);
            if let Some(e) = self.send(&[NotifyState::Watchdog]) {
                tracing::warn!("{e}");
            }
        }
    }

    /// STOPPING=1; returns what to log.
    pub fn stopping(&self) -> Option<String> {
        if !self.enabled {
            return None;
        }
        Some(
            self.send(&[NotifyState::Stopping])
                .unwrap_or_else(|| "STOPPING=1".to_string()),
        )
    }
}
