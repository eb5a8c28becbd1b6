//! The way down and the summary.
//!
//! The controllers stop first, so that the transmitter sees its commands stop and its
//! watchdog takes the vehicle into the failsafe (hold, descend, cut); after a failure the
//! supervisor waits until that failsafe has run to its cut (bounded by `[deployment]
//! failsafe_timeout_ms`) before it stops the rest, in the reverse of their start order. Each stop is SIGTERM, then SIGKILL after the
//! manifest's grace, and is always reaped; each service's final heartbeat (sent on its way
//! out) gives its final counters.

use std::time::{Duration, Instant};

use dualcam_ipc::TransmitterPhase;
use dualcam_runtime::child::ChildGuard;

use crate::events::Event;
use dualcam_runtime::proc::cpu_seconds;

use crate::run::{ServiceReport, Summary, Supervisor};

impl Supervisor<'_> {
    /// Stops service `i`'s process (if any), logs how, and takes its final heartbeat.
    fn stop_service(&mut self, i: usize, grace: Duration) {
        if let Some(mut c) = self.children[i].take() {
            let pid = c.pid();
            let (status, killed) = match c.stop(grace) {
                Some((s, k)) => (s.to_string(), k),
                None => ("not reaped".to_string(), true),
            };
            self.policy.slots[i].alive = false;
            self.policy.slots[i].state = crate::policy::State::Down;
            self.events.log(&Event::Stopped {
                service: self.services[i].spec.name.clone(),
                pid,
                status,
                killed,
            });
        }
        self.take_beats(Instant::now());
    }

    /// After a failure, with the controllers stopped: waits until the transmitter's failsafe
    /// has run to its end (it reports the cut, or it is disarmed, or it never flew), at most
    /// `[deployment] failsafe_timeout_ms`, reading heartbeats meanwhile. Returns the phase
    /// it last reported.
    fn wait_for_failsafe(&mut self) -> Option<TransmitterPhase> {
        let timeout = Duration::from_millis(self.m.deployment.failsafe_timeout_ms);
        let until = Instant::now() + timeout;
        loop {
            if let Some(st) = self.ports.tx_status.latest() {
                self.tx_last = Some(st);
            }
            let last = self.tx_last;
            let phase = last.and_then(|s| TransmitterPhase::from_u8(s.phase));
            let ended = matches!(
                phase,
                Some(TransmitterPhase::FailsafeCut | TransmitterPhase::Waiting)
            ) || last.is_some_and(|s| s.armed == 0);
            // a bounded wait on the node: a second Ctrl-C ends the wait
            if ended
                || Instant::now() >= until
                || matches!(
                    self.node.wait(Duration::from_millis(10)),
                    Err(iceoryx2::node::NodeWaitFailure::TerminationRequest)
                )
            {
                return phase;
            }
            self.take_beats(Instant::now());
        }
    }

    /// Stops the set and writes the summary.
    pub(crate) fn shut_down(mut self) -> Summary {
        let failed = self.policy.failed().map(str::to_string);
        let stopped_by = if failed.is_some() {
            "failure".to_string()
        } else {
            self.stop_reason
                .clone()
                .unwrap_or_else(|| "duration".into())
        };
        self.abort_swap_for_shutdown();
        self.policy.begin_shutdown();
        self.stop_standbys();
        self.end_probation_for_shutdown();
        if let Some(m) = self.notifier.stopping() {
            self.events.log(&Event::Systemd { message: m });
        }
        self.events.log(&Event::Stop {
            reason: stopped_by.clone(),
            detail: failed.clone(),
        });
        let grace = Duration::from_millis(self.m.deployment.shutdown_timeout_ms);
        let seconds = self.start.elapsed().as_secs_f64();
        self.take_beats(Instant::now());
        // deadline misses while the set flew: once upstream services stop, the rest miss their
        // input deadlines on the way down, which says nothing about the run
        let flying_misses: Vec<u64> = self
            .policy
            .slots
            .iter()
            .map(|s| s.beat.map_or(0, |b| b.deadline_misses))
            .collect();
        let cpu: Vec<f64> = self
            .children
            .iter()
            .map(|c| c.as_ref().and_then(|c| cpu_seconds(c.pid())).unwrap_or(0.0))
            .collect();
        let (controllers, rest) = self.policy.shutdown_order();
        let any_controller = controllers.iter().any(|&i| self.children[i].is_some());
        for &i in &controllers {
            self.stop_service(i, grace);
        }
        let transmitter_runs = self
            .services
            .iter()
            .zip(&self.children)
            .any(|(s, c)| s.runs("dualcam-transmitter") && c.is_some());
        if any_controller && failed.is_some() && transmitter_runs {
            let t0 = Instant::now();
            let last = self.wait_for_failsafe();
            self.events.log(&Event::Failsafe {
                message: format!(
                    "controllers stopped; the transmitter's failsafe ran {:.1} s, last phase {last:?}",
                    t0.elapsed().as_secs_f64()
                ),
            });
        }
        for &i in &rest {
            self.stop_service(i, grace);
        }
        // retired processes (a swap's old or aborted generation) still ending
        for (mut c, _) in std::mem::take(&mut self.retiring) {
            let _ = c.stop(grace);
        }
        // services never started (the set failed first) have nothing to stop
        for i in 0..self.children.len() {
            if self.children[i].is_some() {
                self.stop_service(i, grace);
            }
        }
        let mut summary = Summary {
            stopped_by,
            failed,
            seconds,
            set_ready_ms: self.policy.set_ready_ms(),
            swaps: std::mem::take(&mut self.swaps),
            ..Default::default()
        };
        for (i, s) in self.policy.slots.iter().enumerate() {
            let hb = s.beat.unwrap_or_default();
            summary.frames_dropped += hb.dropped;
            summary.deadline_misses += flying_misses[i];
            summary.services.push(ServiceReport {
                name: s.plan.name.clone(),
                produced_total: s.produced_total(),
                pid: hb.pid,
                restarts: s.restarts,
                hangs: s.hangs,
                core_applied: hb.core_applied,
                priority_applied: hb.priority_applied,
                cycles: hb.cycles,
                produced: hb.produced,
                dropped: hb.dropped,
                deadline_misses: flying_misses[i],
                cpu_s: cpu[i],
                cpu_share: if seconds > 0.0 { cpu[i] / seconds } else { 0.0 },
                generation: hb.generation,
                swaps: s.swaps,
                swaps_aborted: s.swaps_aborted,
                promotions: s.promotions,
                ready_ms: s.first_ready_ms,
            });
        }
        // frames lost: the plant's triggers against each camera's frames (simulation)
        let totals = |bin: &str| -> Vec<u64> {
            summary
                .services
                .iter()
                .zip(self.services.iter())
                .filter(|(_, s)| s.runs(bin))
                .map(|(r, _)| r.produced_total)
                .collect()
        };
        if let Some(&triggers) = totals("dualcam-plant").first() {
            summary.frames_lost = totals("dualcam-camera")
                .iter()
                .map(|&f| triggers.saturating_sub(f))
                .sum();
        }
        summary.poses_compared = self.metrics.err_n;
        let (mean, max) = self.metrics.tracking_error();
        summary.tracking_error_cm_mean = mean;
        summary.tracking_error_cm_max = max;
        summary.latency_us = self.metrics.latency.summary();
        summary.vehicle_down = self.vehicle.down.clone();
        summary.firmware_reboots = self.vehicle.reboots;
        if let Err(e) = self.metrics.latency.finish(dualcam_runtime::now_ns()) {
            self.events.log(&Event::Warning {
                message: format!("latency.hlog not finished: {e}"),
            });
        }
        summary.seconds = self.start.elapsed().as_secs_f64();
        // no child may outlive the supervisor's record of it
        let _: Vec<Option<ChildGuard>> = std::mem::take(&mut self.children);
        summary
    }
}
