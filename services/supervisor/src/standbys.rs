//! The driver's side of warm standbys ([`crate::policy`]'s rules): starting them, carrying
//! out a promotion, and a controller's failover at the transmitter.

use std::time::{Duration, Instant};

use dualcam_ipc::Promote;
use dualcam_runtime::child::ChildGuard;

use crate::events::Event;
use crate::failover::{Failover, Step};
use crate::policy::SpawnFailed;
use crate::run::{Supervisor, spawn};

impl Supervisor<'_> {
    /// Starts service `i`'s standby: a controller's as `generation`, restored from the active
    /// one; any other with `--standby` (muted until promoted). Its output goes to
    /// `logs/<name>.standby.log` (and stays there once promoted).
    pub(crate) fn spawn_standby(&mut self, i: usize, generation: u32) -> Result<u32, SpawnFailed> {
        let mut svc = self.services[i].clone();
        if svc.runs("dualcam-controller") {
            let active = self.policy.slots[i].beat.map_or(1, |b| b.generation.max(1));
            svc.spec.args = crate::swap::successor_args(
                &svc.spec.args,
                &[
                    ("--generation", generation.to_string()),
                    ("--restore-from", active.to_string()),
                ],
            );
        } else {
            svc.spec.args.push("--standby".into());
        }
        svc.spec.name = format!("{}.standby", svc.spec.name);
        let child =
            spawn(&svc, self.ipc, &self.opt.workdir, &self.logs).map_err(|reason| SpawnFailed {
                program: svc.program(),
                reason,
            })?;
        let pid = child.pid();
        if let Some(old) = self.standbys[i].replace(child) {
            // a standby the policy no longer knows (replaced after a swap): stop it
            self.retire(old, self.grace());
        }
        Ok(pid)
    }

    fn grace(&self) -> Duration {
        Duration::from_millis(self.m.deployment.shutdown_timeout_ms)
    }

    /// The policy promoted service `i`'s standby `pid`: it is the service's process from now
    /// on. A controller's generation is switched to at the transmitter; any other's gate is
    /// opened.
    pub(crate) fn carry_out_promotion(
        &mut self,
        i: usize,
        pid: u32,
        generation: u32,
        now: Instant,
    ) {
        if let Some(old) = self.children[i].take() {
            // the hung process (already sent SIGKILL by the policy): reaped as it goes
            self.retire(old, self.grace());
        }
        let standby = self.standbys[i].take();
        if standby.as_ref().map(ChildGuard::pid) != Some(pid) {
            self.events.log(&Event::Warning {
                message: format!(
                    "promotion of {}'s standby pid {pid}: that process is not the standby held",
                    self.services[i].spec.name
                ),
            });
        }
        self.children[i] = standby;
        self.stall.reset(i);
        if self.services[i].runs("dualcam-controller") {
            let svc = &mut self.services[i];
            let dead = svc
                .instance
                .strip_prefix("controller@")
                .and_then(|g| g.parse::<u32>().ok());
            // a later restart of this service runs the promoted generation
            svc.spec.args = crate::swap::successor_args(
                &svc.spec.args,
                &[("--generation", generation.to_string())],
            );
            svc.instance = format!("controller@{generation}");
            let dead_newest = dead.and_then(|g| self.newest_cmd.get(&g).copied());
            let mut f = Failover::new(i, generation, dead_newest, rand::random::<u64>(), now);
            self.step_failover(&mut f, now);
            self.failover = Some(f);
        } else {
            self.promotions_sent += 1;
            let msg = Promote {
                pid,
                id: self.promotions_sent,
                stamp_ns: dualcam_runtime::now_ns(),
            };
            if let Err(e) = self.ports.promote.send_copy(msg) {
                self.events.log(&Event::Warning {
                    message: format!("cannot promote pid {pid}: {e}"),
                });
            }
        }
    }

    /// Carries the failover in progress on (the transmitter's status is fresh).
    pub(crate) fn advance_failover(&mut self, now: Instant) {
        if let Some(mut f) = self.failover.take()
            && self.step_failover(&mut f, now)
        {
            self.failover = Some(f);
        }
    }

    /// One step; false once it has ended.
    pub(crate) fn step_failover(&mut self, f: &mut Failover, now: Instant) -> bool {
        let newest = self.newest_cmd.values().copied().max().unwrap_or(0);
        match f.poll(now, self.tx_last.as_ref(), newest) {
            Step::Wait => true,
            Step::Send(c) => {
                if let Err(e) = self.ports.tx_control.send_copy(c) {
                    self.events.log(&Event::Warning {
                        message: format!("failover: cannot reach the transmitter: {e}"),
                    });
                }
                true
            }
            Step::Done(after) => {
                self.events.log(&Event::Failover {
                    service: self.services[f.service].spec.name.clone(),
                    generation: f.generation,
                    from_seq: f.from_seq,
                    after_ms: after.as_secs_f64() * 1e3,
                    requests: f.requests,
                });
                false
            }
            Step::GiveUp(why) => {
                self.events.log(&Event::Warning { message: why });
                false
            }
        }
    }

    /// Each controller standby's lag behind its active generation, from the newest commands.
    pub(crate) fn note_standby_lag(&mut self) {
        for s in &mut self.policy.slots {
            if !s.plan.controller || s.standby.pid.is_none() {
                continue;
            }
            let active = s.beat.map(|b| b.generation);
            let newest = |g: u32| self.newest_cmd.get(&g).copied();
            s.standby.lag_frames = match (active.and_then(newest), newest(s.standby.generation)) {
                (Some(a), Some(b)) => Some((a as i64 - b as i64).clamp(-1000, 1000) as i32),
                _ => None,
            };
        }
    }

    /// The way down: the standbys go first (nothing they would take over remains).
    pub(crate) fn stop_standbys(&mut self) {
        let grace = self.grace();
        for i in 0..self.standbys.len() {
            if let Some(mut c) = self.standbys[i].take() {
                let pid = c.pid();
                let (status, killed) = match c.stop(grace) {
                    Some((s, k)) => (s.to_string(), k),
                    None => ("not reaped".to_string(), true),
                };
                self.events.log(&Event::Stopped {
                    service: format!("{}.standby", self.services[i].spec.name),
                    pid,
                    status,
                    killed,
                });
            }
        }
    }
}
