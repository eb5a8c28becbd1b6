//! A swap's probation (Simplex): after the switch, the old generation keeps running in shadow
//! for `[deployment] probation-ms`, warm, while the new one must keep the flight envelope
//! ([`crate::envelope`]) on every pose. A pose outside it (confirmed), or the new process's
//! exit, switches the transmitter back to the old generation within a frame (the failover's
//! switch: the old one's command for that frame is already in) and stops the new one; the
//! swap is then counted and logged as aborted, with the reason. At the end of a clean
//! probation the old process is stopped.

use std::time::{Duration, Instant};

use dualcam_ipc::{ControllerState, PoseEstimate};
use dualcam_runtime::child::ChildGuard;

use crate::envelope::{Envelope, PoseSample};
use crate::events::{Event, SwapPhase};
use crate::failover::Failover;
use crate::manifest::Service;
use crate::run::Supervisor;

/// One swap on probation.
pub struct Probation {
    pub service: usize,
    /// The old generation's process, its service record (arguments, binary, instance), and
    /// its generation.
    pub old: ChildGuard,
    pub old_service: Service,
    pub old_generation: u32,
    pub new_generation: u32,
    pub until: Instant,
    pub envelope: Envelope,
    /// Its outcome's index in the summary's swaps.
    pub outcome: usize,
    /// The flying generation's set-point (x, y, z), from its state.
    pub setpoint: Option<[f64; 3]>,
    /// Why it must roll back, once decided.
    pub verdict: Option<String>,
}

impl Probation {
    /// A state of the flying generation: its set-point.
    pub fn on_state(&mut self, st: &ControllerState) {
        if st.generation == self.new_generation {
            self.setpoint = Some([st.setpoint[0], st.setpoint[1], st.setpoint[2]]);
        }
    }

    /// A pose: checked against the envelope once the set-point is known.
    pub fn on_pose(&mut self, p: &PoseEstimate) {
        let Some(sp) = self.setpoint else {
            return;
        };
        if self.verdict.is_some() {
            return;
        }
        let sample = PoseSample {
            t: p.trace.capture_ns as f64 * 1e-9,
            position: p.position,
            yaw_pitch_roll: p.yaw_pitch_roll,
            rates: p.angular_velocity,
            valid: p.valid == 1,
        };
        self.verdict = self.envelope.on_pose(&sample, sp);
    }
}

impl Supervisor<'_> {
    /// The swap of service `i` just switched: the old process stays warm on probation (or is
    /// stopped at once when `probation-ms` is 0).
    pub(crate) fn begin_probation(
        &mut self,
        i: usize,
        old: ChildGuard,
        old_service: Service,
        old_generation: u32,
        new_generation: u32,
        now: Instant,
    ) {
        let ms = self.m.deployment.probation_ms;
        let grace = Duration::from_millis(self.m.deployment.shutdown_timeout_ms);
        if ms == 0 {
            self.retire(old, grace);
            return;
        }
        if let Some(p) = self.probation.take() {
            // a swap during another's probation: that one's old process is no fallback now
            self.retire(p.old, grace);
        }
        self.events.log(&Event::Swap {
            service: self.services[i].spec.name.clone(),
            phase: SwapPhase::Progress,
            message: format!(
                "generation {new_generation} on probation for {ms} ms: generation {old_generation} stays warm in shadow and flies again if the envelope is left"
            ),
        });
        self.probation = Some(Probation {
            service: i,
            old,
            old_service,
            old_generation,
            new_generation,
            until: now + Duration::from_millis(ms),
            envelope: Envelope::new(self.m.deployment.envelope()),
            outcome: self.swaps.len(),
            setpoint: None,
            verdict: None,
        });
    }

    /// Another fault of the set, during the probation, that makes the envelope no judge of
    /// the new generation: a service of the set not up, or the transmitter not forwarding.
    fn other_fault(&self, service: usize) -> Option<String> {
        if let Some((_, s)) = self
            .policy
            .slots
            .iter()
            .enumerate()
            .find(|(i, s)| *i != service && s.state != crate::policy::State::Up)
        {
            return Some(format!("{} is {:?}", s.plan.name, s.state));
        }
        match self
            .tx_last
            .and_then(|st| dualcam_ipc::TransmitterPhase::from_u8(st.phase))
        {
            Some(dualcam_ipc::TransmitterPhase::Forwarding) | None => None,
            Some(p) => Some(format!("the transmitter is in {p:?}")),
        }
    }

    /// The probation's pass: a verdict rolls back, the end of the time keeps the swap.
    pub(crate) fn advance_probation(&mut self, now: Instant) {
        let Some(p) = self.probation.as_ref() else {
            return;
        };
        if let Some(why) = self.other_fault(p.service) {
            // another fault is no fault of the new generation: judged no further, kept
            let p = self.probation.take().expect("a probation");
            self.events.log(&Event::Swap {
                service: self.services[p.service].spec.name.clone(),
                phase: SwapPhase::Done,
                message: format!(
                    "generation {}'s probation ended early ({why}): another fault is no fault of it; it keeps flying and generation {} stops",
                    p.new_generation, p.old_generation
                ),
            });
            let grace = Duration::from_millis(self.m.deployment.shutdown_timeout_ms);
            self.retire(p.old, grace);
            return;
        }
        if let Some(why) = p.verdict.clone() {
            self.roll_back(&why, now);
        } else if now >= p.until {
            let p = self.probation.take().expect("a probation");
            let name = self.services[p.service].spec.name.clone();
            self.events.log(&Event::Swap {
                service: name,
                phase: SwapPhase::Done,
                message: format!(
                    "generation {} kept the envelope through its probation (worst tilt {:.1}°, worst error {:.1} cm); generation {} stops",
                    p.new_generation,
                    p.envelope.worst_tilt_deg,
                    p.envelope.worst_error_m * 100.0,
                    p.old_generation
                ),
            });
            if let Some(o) = self.swaps.get_mut(p.outcome) {
                o.probation_worst_tilt_deg = Some(p.envelope.worst_tilt_deg);
                o.probation_worst_error_m = Some(p.envelope.worst_error_m);
            }
            let grace = Duration::from_millis(self.m.deployment.shutdown_timeout_ms);
            self.retire(p.old, grace);
        }
    }

    /// Whether process `pid` of service `i` is the new generation on probation.
    pub(crate) fn on_probation(&self, i: usize) -> bool {
        self.probation.as_ref().is_some_and(|p| p.service == i)
    }

    /// Switches back to the old generation: it is the service's process again, the new one
    /// is stopped, and the swap counts as aborted with `why`.
    pub(crate) fn roll_back(&mut self, why: &str, now: Instant) {
        let Some(p) = self.probation.take() else {
            return;
        };
        let i = p.service;
        let grace = Duration::from_millis(self.m.deployment.shutdown_timeout_ms);
        let dead_newest = self.newest_cmd.get(&p.new_generation).copied();
        let mut f = Failover::new(i, p.old_generation, dead_newest, rand::random::<u64>(), now);
        self.step_failover(&mut f, now);
        self.failover = Some(f);
        if let Some(new) = self.children[i].take() {
            self.retire(new, grace);
        }
        let pid = p.old.pid();
        self.children[i] = Some(p.old);
        self.services[i] = p.old_service;
        let instance = self.services[i].instance.clone();
        self.policy.swapped(i, pid, &instance, now);
        self.policy.slots[i].swaps = self.policy.slots[i].swaps.saturating_sub(1);
        self.policy.slots[i].swaps_aborted += 1;
        if self.policy.replace_standby(i, now).is_some()
            && let Some(c) = self.standbys[i].take()
        {
            self.retire(c, grace);
        }
        self.stall.reset(i);
        let message = format!(
            "rolled back to generation {} on probation: {why} (worst tilt {:.1}°, worst error {:.1} cm)",
            p.old_generation,
            p.envelope.worst_tilt_deg,
            p.envelope.worst_error_m * 100.0
        );
        if let Some(o) = self.swaps.get_mut(p.outcome) {
            o.done = false;
            o.rolled_back = true;
            o.message = message.clone();
            o.probation_worst_tilt_deg = Some(p.envelope.worst_tilt_deg);
            o.probation_worst_error_m = Some(p.envelope.worst_error_m);
        }
        self.events.log(&Event::Swap {
            service: self.services[i].spec.name.clone(),
            phase: SwapPhase::RolledBack,
            message,
        });
    }

    /// The way down: a probation's old process is stopped with the rest.
    pub(crate) fn end_probation_for_shutdown(&mut self) {
        if let Some(mut p) = self.probation.take() {
            let grace = Duration::from_millis(self.m.deployment.shutdown_timeout_ms);
            let _ = p.old.stop(grace);
        }
    }
}
