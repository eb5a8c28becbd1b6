//! Control requests: the supervisor's iceoryx2 request-response service (`dualcam status`,
//! `restart NAME`, `stop`, `swap NAME …`) and the hot swap it drives.
//!
//! A client sends its request and then notifies the event service of the same name, so the
//! supervisor's WaitSet wakes at once; the loop's interval also polls the server, so a
//! client that does not notify is answered within 20 ms.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use dualcam_ipc::{
    ControllerKind, MAX_SERVICES, SupervisorOp, SupervisorRequest, SupervisorResponse,
    TransmitterControl, fixed_text, name_str, names, text_str,
};
use dualcam_runtime::child::ChildGuard;
use dualcam_runtime::now_ns;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;

use crate::events::{Event, SwapPhase};
use crate::run::{Supervisor, SwapOutcome, spawn};
use crate::swap::{self, Action, Swap, SwapPlan};

type Server =
    iceoryx2::port::server::Server<ipc::Service, SupervisorRequest, (), SupervisorResponse, ()>;

/// A request being answered (a swap's, until the swap ends).
pub type ActiveRequest = iceoryx2::active_request::ActiveRequest<
    ipc::Service,
    SupervisorRequest,
    (),
    SupervisorResponse,
    (),
>;

/// The control service: its server, and the listener its clients notify.
pub struct ControlServer {
    server: Server,
    listener: Listener<ipc::Service>,
}

impl ControlServer {
    /// Creates the server of `deployment`'s control service and its wake-up event.
    pub fn open(node: &Node<ipc::Service>, deployment: &str) -> anyhow::Result<Self> {
        let name = names::service(deployment, names::SUPERVISOR_CONTROL);
        let sn =
            ServiceName::new(&name).map_err(|e| anyhow::anyhow!("service name {name}: {e:?}"))?;
        let service = node
            .service_builder(&sn)
            .request_response::<SupervisorRequest, SupervisorResponse>()
            .max_response_buffer_size(16)
            .open_or_create()
            .map_err(|e| anyhow::anyhow!("opening {name}: {e:?}"))?;
        let server = service
            .server_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("creating the control server on {name}: {e:?}"))?;
        let listener = node
            .service_builder(&sn)
            .event()
            .open_or_create()
            .map_err(|e| anyhow::anyhow!("opening the event service {name}: {e:?}"))?
            .listener_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("creating the control listener on {name}: {e:?}"))?;
        Ok(Self { server, listener })
    }

    /// The listener the clients notify.
    pub fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }
}

/// Answers `req` (a lost client is not the supervisor's problem).
pub fn respond(req: &ActiveRequest, resp: SupervisorResponse) {
    if let Ok(r) = req.loan_uninit() {
        let _ = r.write_payload(resp).send();
    }
}

/// A swap in progress and the request that asked for it (answered when it ends).
pub struct Swapping {
    pub service: usize,
    pub swap: Swap,
    pub request: ActiveRequest,
}

/// The status line's warning when a bridge of this part runs its link unauthenticated.
pub(crate) fn insecure_note(m: &crate::manifest::Manifest) -> String {
    let open: Vec<&str> = m
        .services
        .iter()
        .filter(|s| {
            s.spec.binary == "dualcam-bridge" && s.spec.args.iter().any(|a| a == "--insecure")
        })
        .map(|s| s.spec.name.as_str())
        .collect();
    if open.is_empty() {
        String::new()
    } else {
        format!(
            "; INSECURE link ({} --insecure: plain TCP, anyone on the network reads and commands)",
            open.join(", ")
        )
    }
}

impl Supervisor<'_> {
    /// Answers every waiting request.
    pub(crate) fn serve_requests(&mut self, now: Instant) {
        let control = std::rc::Rc::clone(&self.control);
        while let Ok(Some(req)) = control.server.receive() {
            let mut resp = SupervisorResponse::default();
            let (ok, msg) = match SupervisorOp::from_u8(req.op) {
                Some(SupervisorOp::Status) => {
                    let slots = &self.policy.slots;
                    for (slot, row) in resp.services.iter_mut().zip(self.metrics.rows(slots)) {
                        *slot = row;
                    }
                    let mut count = slots.len().min(MAX_SERVICES);
                    if let Some(r) = &self.remote {
                        let me = dualcam_ipc::fixed_name(r.view.me());
                        for row in &mut resp.services[..count] {
                            row.host = me;
                        }
                        for row in r.view.rows() {
                            if count < MAX_SERVICES {
                                resp.services[count] = row;
                                count += 1;
                            }
                        }
                    }
                    resp.count = count as u8;
                    resp.e2e_p50_us = self.metrics.last_e2e.0;
                    resp.e2e_p99_us = self.metrics.last_e2e.1;
                    let remote = self.remote.as_ref().map_or(String::new(), |r| {
                        format!(
                            " on {}, {} on other hosts",
                            r.view.me(),
                            count - slots.len().min(MAX_SERVICES)
                        )
                    });
                    (
                        true,
                        format!(
                            "{} services{remote}, {:.0} s{}",
                            slots.len(),
                            self.start.elapsed().as_secs_f64(),
                            insecure_note(self.m)
                        ),
                    )
                }
                Some(SupervisorOp::Restart) => {
                    let name = name_str(&req.name);
                    let remote = self
                        .remote
                        .as_mut()
                        .and_then(|r| Some((r.view.restart(&name, now_ns())?, &r.requests_out)));
                    match (self.policy.find(&name), remote) {
                        (Some(i), _) => match self.policy.request_restart(i, now) {
                            Ok(m) => (true, m),
                            Err(e) => (false, e.to_string()),
                        },
                        (None, Some((Ok(ask), out))) => match out.send_copy(ask) {
                            Ok(()) => (
                                true,
                                format!(
                                    "asked {}'s supervisor to restart {name} (request {})",
                                    name_str(&ask.host),
                                    ask.id
                                ),
                            ),
                            Err(e) => (false, format!("could not ask for the restart: {e}")),
                        },
                        (None, Some((Err(e), _))) => (false, e.to_string()),
                        (None, None) => (false, format!("no service {name:?} in this set")),
                    }
                }
                Some(SupervisorOp::Stop) => {
                    self.stop_reason = Some("dualcam stop".into());
                    (true, "stopping the set".to_string())
                }
                Some(SupervisorOp::Swap) => {
                    let name = name_str(&req.name);
                    let found = self.policy.find(&name);
                    match (found, &self.swapping) {
                        (_, Some(sw)) => (
                            false,
                            format!(
                                "a swap of {} is in progress; try again when it ends",
                                self.policy.slots[sw.service].plan.name
                            ),
                        ),
                        (None, _) => (false, format!("no service {name:?} in this set")),
                        (Some(i), None) => match self.start_swap(&req, i) {
                            Ok(sw) => {
                                self.policy.slots[i].next_generation = sw.new_generation() + 1;
                                self.events.log(&Event::Swap {
                                    service: name.clone(),
                                    phase: SwapPhase::Started,
                                    message: format!(
                                        "generation {} started (pid {}) with {}",
                                        sw.new_generation(),
                                        sw.pid(),
                                        sw.args.join(" ")
                                    ),
                                });
                                self.policy.set_swapping(i, true);
                                self.swapping = Some(Swapping {
                                    service: i,
                                    swap: sw,
                                    request: req,
                                });
                                continue;
                            }
                            Err(e) => {
                                self.events.log(&Event::Swap {
                                    service: name.clone(),
                                    phase: SwapPhase::Refused,
                                    message: e.clone(),
                                });
                                (false, e)
                            }
                        },
                    }
                }
                _ => (false, format!("unknown request op {}", req.op)),
            };
            resp.ok = u8::from(ok);
            resp.message = fixed_text(&msg);
            respond(&req, resp);
        }
        self.execute(now);
    }

    /// Checks a swap request and starts the new generation; the error says why not.
    fn start_swap(&self, req: &SupervisorRequest, index: usize) -> Result<Swap, String> {
        let svc = &self.services[index];
        let slot = &self.policy.slots[index];
        let name = &svc.spec.name;
        if !svc.runs("dualcam-controller") {
            return Err(format!(
                "{name} is not a controller ({}); only dualcam-controller services are swapped",
                svc.program()
            ));
        }
        if !self.services.iter().any(|s| s.runs("dualcam-transmitter")) {
            return Err("this set has no dualcam-transmitter to switch".into());
        }
        let (crate::policy::State::Up, Some(hb)) = (slot.state, slot.beat) else {
            return Err(format!("{name} is not up; swap a running controller"));
        };
        let kind = match req.controller {
            0 => None,
            k => Some(
                ControllerKind::from_u8(k - 1)
                    .ok_or_else(|| format!("unknown controller kind {k}"))?,
            ),
        };
        let path_of = |field: &[u8; dualcam_ipc::PATH_BYTES],
                       what: &str|
         -> Result<Option<PathBuf>, String> {
            let p = text_str(field);
            if p.is_empty() {
                return Ok(None);
            }
            let p = PathBuf::from(p);
            if !p.is_absolute() {
                return Err(format!(
                    "the {what} {} is not an absolute path",
                    p.display()
                ));
            }
            if !p.is_file() {
                return Err(format!("the {what} {} does not exist", p.display()));
            }
            Ok(Some(p))
        };
        let mut binary = path_of(&req.binary, "binary")?;
        let script = path_of(&req.script, "script")?;
        let to_python = script.is_some();
        if to_python && (req.controller != 0 || !text_str(&req.config).is_empty()) {
            return Err(
                "a Python controller is its own law: give the script alone, without a controller kind or config".into(),
            );
        }
        if to_python && binary.is_none() {
            let dir = crate::manifest::binary_dir().unwrap_or_default();
            binary = Some(crate::manifest::python_interpreter(&dir).ok_or(
                "no Python interpreter: run deploy/setup.sh (it makes target/pyenv) or set DUALCAM_PYTHON",
            )?);
        }
        // a Rust law asked of a Python generation: the dualcam-controller beside the supervisor
        if !to_python
            && binary.is_none()
            && svc.script.is_some()
            && (req.controller != 0 || !text_str(&req.config).is_empty())
        {
            let b = crate::manifest::binary_dir()
                .map(|d| d.join("dualcam-controller"))
                .filter(|b| b.is_file())
                .ok_or("no dualcam-controller beside the supervisor for a Rust law")?;
            binary = Some(b);
        }
        if let Some(b) = &binary {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(b)
                .map(|m| m.permissions().mode())
                .unwrap_or(0);
            if mode & 0o111 == 0 {
                return Err(format!("the binary {} is not executable", b.display()));
            }
        }
        let mission = path_of(&req.mission, "mission")?;
        let config = path_of(&req.config, "controller config")?;
        let mut max_divergence = swap::DEFAULT_MAX_DIVERGENCE;
        for (k, v) in req.max_divergence.iter().enumerate() {
            if !v.is_finite() || *v < 0.0 {
                return Err(format!(
                    "divergence bound u{} = {v} must be a positive number",
                    k + 1
                ));
            }
            if *v > 0.0 {
                max_divergence[k] = *v;
            }
        }
        let plan = SwapPlan {
            binary: binary.clone(),
            script: script.clone(),
            shadow_frames: if req.shadow_frames == 0 {
                swap::DEFAULT_SHADOW_FRAMES
            } else {
                req.shadow_frames.min(100_000)
            },
            max_divergence,
        };
        let old = hb.generation.max(1);
        let new = (old + 1).max(slot.next_generation);
        let mut set = vec![("--generation", new.to_string())];
        if let Some(k) = kind {
            set.push(("--controller", swap::kind_arg(k).to_string()));
        }
        if let Some(p) = &mission {
            set.push(("--mission", p.to_string_lossy().into_owned()));
        }
        if let Some(p) = &config {
            set.push(("--config", p.to_string_lossy().into_owned()));
        }
        let base = if to_python {
            swap::without_flags(&svc.spec.args, &["--controller", "--config"])
        } else {
            svc.spec.args.clone()
        };
        let kept = swap::successor_args(&base, &set);
        set.push(("--restore-from", old.to_string()));
        let args = swap::successor_args(&base, &set);
        let mut next = svc.clone();
        next.spec.args = args;
        if let Some(b) = binary {
            next.binary = b;
            next.script = script;
        }
        let child = spawn(&next, self.ipc, &self.opt.workdir, &self.logs)
            .map_err(|e| format!("starting generation {new} ({}): {e}", next.binary.display()))?;
        Ok(Swap::new(
            plan,
            old,
            new,
            child,
            kept,
            Duration::from_millis(self.m.deployment.ready_timeout_ms),
        ))
    }

    /// Advances the swap in progress, if any; when it ends, its request is answered and its
    /// outcome kept for the summary.
    pub(crate) fn advance_swap(&mut self) {
        let Some(mut sw) = self.swapping.take() else {
            return;
        };
        match self.poll_swap(&mut sw) {
            Some(outcome) => {
                self.policy.set_swapping(sw.service, false);
                self.swaps.push(outcome);
            }
            None => self.swapping = Some(sw),
        }
    }

    /// Polls a swap until it waits; `Some` when it has ended (done or aborted).
    fn poll_swap(&mut self, sw: &mut Swapping) -> Option<SwapOutcome> {
        let grace = Duration::from_millis(self.m.deployment.shutdown_timeout_ms);
        let name = self.services[sw.service].spec.name.clone();
        loop {
            let now = Instant::now();
            let exit = sw
                .swap
                .child
                .as_mut()
                .and_then(ChildGuard::try_wait)
                .map(|s| s.to_string());
            let log = |phase, message: &str| Event::Swap {
                service: name.clone(),
                phase,
                message: message.to_string(),
            };
            let (done, msg) = match sw.swap.poll(now, exit, self.tx_last.as_ref()) {
                Action::Wait => return None,
                Action::Transmit {
                    request_id,
                    op,
                    generation,
                    from_seq,
                } => {
                    let msg = TransmitterControl {
                        request_id,
                        op: op as u8,
                        generation,
                        from_seq,
                    };
                    if let Err(e) = self.ports.tx_control.send_copy(msg) {
                        self.events.log(&log(
                            SwapPhase::Progress,
                            &format!("cannot reach the transmitter: {e}"),
                        ));
                    }
                    continue;
                }
                Action::Progress(p) => {
                    self.events.log(&log(SwapPhase::Progress, &p));
                    let resp = SupervisorResponse {
                        ok: 1,
                        more: 1,
                        message: fixed_text(&p),
                        swap: sw.swap.report,
                        ..Default::default()
                    };
                    respond(&sw.request, resp);
                    continue;
                }
                Action::Done(msg) => {
                    let i = sw.service;
                    let old_service = self.services[i].clone();
                    if let Some(old) = self.children[i].take() {
                        let (from, to) =
                            (sw.swap.report.old_generation, sw.swap.report.new_generation);
                        self.begin_probation(i, old, old_service, from, to, now);
                    }
                    let child = sw.swap.child.take();
                    let pid = child.as_ref().map_or(0, ChildGuard::pid);
                    self.children[i] = child;
                    self.services[i].spec.args = sw.swap.args.clone();
                    if let Some(b) = &sw.swap.plan.binary {
                        self.services[i].binary = b.clone();
                        self.services[i].script = sw.swap.plan.script.clone();
                    }
                    let instance = if sw.swap.instance.is_empty() {
                        self.policy.slots[i].plan.instance.clone()
                    } else {
                        sw.swap.instance.clone()
                    };
                    self.services[i].instance = instance.clone();
                    self.policy.swapped(i, pid, &instance, now);
                    self.policy.slots[i].swaps += 1;
                    // the standby took the old generation's state: a new one takes the new's
                    if self.policy.replace_standby(i, now).is_some()
                        && let Some(c) = self.standbys[i].take()
                    {
                        self.retire(c, grace);
                    }
                    (true, msg)
                }
                Action::Abort(msg) => {
                    if let Some(c) = sw.swap.child.take() {
                        self.retire(c, grace);
                    }
                    self.policy.slots[sw.service].swaps_aborted += 1;
                    (false, msg)
                }
            };
            let phase = if done {
                SwapPhase::Done
            } else {
                SwapPhase::Aborted
            };
            self.events.log(&log(phase, &msg));
            let rep = sw.swap.report;
            let resp = SupervisorResponse {
                ok: u8::from(done),
                message: fixed_text(&msg),
                swap: rep,
                ..Default::default()
            };
            respond(&sw.request, resp);
            return Some(SwapOutcome {
                service: name,
                done,
                message: msg,
                old_generation: rep.old_generation,
                new_generation: rep.new_generation,
                switch_seq: rep.switch_seq,
                shadow_compared: rep.shadow_compared,
                divergence: rep.divergence,
                switch_jump: rep.switch_jump,
                total_ms: rep.total_ms,
                rolled_back: false,
                probation_worst_tilt_deg: None,
                probation_worst_error_m: None,
            });
        }
    }

    /// A process that is no longer a service (the old generation after a swap, the new one
    /// after an abort) is asked to end (SIGTERM) and reaped by the loop; SIGKILL follows after
    /// `grace`. The loop does not wait for it.
    pub(crate) fn retire(&mut self, child: ChildGuard, grace: Duration) {
        child.signal(libc::SIGTERM);
        self.retiring.push((child, Instant::now() + grace));
    }

    /// Reaps retired processes that have ended; kills those past their grace.
    pub(crate) fn reap_retired(&mut self, now: Instant) {
        self.retiring.retain_mut(|(c, kill_at)| {
            if c.try_wait().is_some() {
                return false;
            }
            if now >= *kill_at {
                c.signal(libc::SIGKILL);
                *kill_at = now + Duration::from_secs(3600);
            }
            true
        });
    }

    /// The set is stopping: a swap in progress is aborted (the old generation stays).
    pub(crate) fn abort_swap_for_shutdown(&mut self) {
        let Some(mut sw) = self.swapping.take() else {
            return;
        };
        if let Some(mut c) = sw.swap.child.take() {
            let _ = c.stop(Duration::from_millis(self.m.deployment.shutdown_timeout_ms));
        }
        let msg = format!(
            "swap to generation {} aborted: the set is stopping",
            sw.swap.new_generation()
        );
        self.events.log(&Event::Swap {
            service: self.services[sw.service].spec.name.clone(),
            phase: SwapPhase::Aborted,
            message: msg.clone(),
        });
        self.policy.slots[sw.service].swaps_aborted += 1;
        self.policy.set_swapping(sw.service, false);
        respond(
            &sw.request,
            SupervisorResponse {
                message: fixed_text(&msg),
                swap: sw.swap.report,
                ..Default::default()
            },
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn manifest(bridge_args: &str) -> crate::manifest::Manifest {
        let text = format!(
            "[deployment]\nname = \"t\"\n\n[[service]]\nname = \"bridge-ground\"\nbinary = \"dualcam-bridge\"\nargs = [{bridge_args}]\n"
        );
        // the manifest checks that its binaries are there
        let bin = tempfile::tempdir().unwrap();
        let exe = bin.path().join("dualcam-bridge");
        std::fs::write(&exe, "").unwrap();
        std::fs::set_permissions(&exe, std::os::unix::fs::PermissionsExt::from_mode(0o755))
            .unwrap();
        crate::manifest::parse(std::path::Path::new("t.toml"), &text, bin.path()).unwrap()
    }

    #[test]
    fn an_insecure_bridge_is_named_in_the_status_line() {
        let open = insecure_note(&manifest(
            "\"--insecure\", \"--connect\", \"tcp/1.2.3.4:7447\"",
        ));
        assert!(
            open.contains("INSECURE") && open.contains("bridge-ground"),
            "{open}"
        );
        assert_eq!(
            insecure_note(&manifest("\"--connect\", \"tls/1.2.3.4:7447\"")),
            ""
        );
    }
}
