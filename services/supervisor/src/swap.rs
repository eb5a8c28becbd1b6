//! Hot swap of a controller while it flies.
//!
//! A [`Swap`] is a small state machine the supervisor's loop polls between its other duties
//! (heartbeats, restarts, the control service), so a swap never stalls the watch on the set:
//!
//! 1. **Start**: the new generation g+1 is started with `--restore-from g`; it takes the
//!    active controller's latest `ControllerState`. It must send a heartbeat as g+1 within
//!    the ready timeout, and not exit.
//! 2. **Shadow**: both generations answer every pose; the transmitter forwards only g. Each
//!    pose both answered is compared: |u_new − u_old| per channel must stay within the bound,
//!    the new command must be valid and finite, the new process must not miss deadlines
//!    (its heartbeat's count) and must not leave poses the old one answered unanswered.
//!    After N healthy frames in a row the switch is scheduled.
//! 3. **Switch**: the transmitter is told to forward g+1 from a frame a few frames ahead
//!    (`SwitchAt`); the request is resent until the transmitter's status acknowledges it.
//!    The comparison goes on until that frame. Once the status shows g+1 active and past the
//!    frame, the old process is stopped and the swap is done.
//!
//! Any failure before the switch frame aborts the swap: a pending switch is cancelled (by
//! naming the active generation), the new process is stopped, and the old one keeps flying.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use dualcam_ipc::{
    ControlCommand, ControlOp, ControllerKind, Heartbeat, SwapReport, TransmitterStatus,
};
use dualcam_runtime::child::ChildGuard;

/// Defaults of a swap request's zero fields.
pub const DEFAULT_SHADOW_FRAMES: u32 = 30;
/// Default divergence bound, per channel (u1 m/s², u2..u4 the normalised torques): what the
/// transmitter's rate limit passes in about a frame and a half.
pub const DEFAULT_MAX_DIVERGENCE: [f64; 4] = [4.0, 30.0, 30.0, 10.0];
/// The switch frame is this many frames after the newest seen.
pub const LEAD_FRAMES: u64 = 4;
/// Poses the old generation answered and the new one did not, before the swap is aborted.
pub const MAX_UNANSWERED: u32 = 3;
/// Poses the old generation may answer past the new one's newest answer before the new one
/// is taken for stalled (hung, or slower than the frames come): 200 ms at 30 Hz.
pub const STALL_FRAMES: u64 = 6;

/// What is asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct SwapPlan {
    /// The new binary, when it is not the running one's (kind, mission and config are in
    /// the new process's arguments).
    pub binary: Option<PathBuf>,
    /// With a new `binary`: the Python script it runs (`None`: the binary is a program of
    /// its own). Ignored when `binary` is `None`.
    pub script: Option<PathBuf>,
    pub shadow_frames: u32,
    pub max_divergence: [f64; 4],
}

/// The arguments of the new generation: the running ones with each flag of `set` replaced
/// (or added) and any `--restore-from` dropped unless `set` names it.
pub fn successor_args(args: &[String], set: &[(&str, String)]) -> Vec<String> {
    let mut drop: Vec<&str> = set.iter().map(|(f, _)| *f).collect();
    drop.push("--restore-from");
    let mut out = without_flags(args, &drop);
    for (f, v) in set {
        out.push(f.to_string());
        out.push(v.clone());
    }
    out
}

/// `args` without the flags `drop` (each with its value): a Python law takes no
/// `--controller` or `--config` of a Rust one.
pub fn without_flags(args: &[String], drop: &[&str]) -> Vec<String> {
    let mut out = Vec::with_capacity(args.len());
    let mut i = 0;
    while i < args.len() {
        let a = &args[i];
        let flag = a.split('=').next().unwrap_or(a);
        if drop.contains(&flag) {
            // `--flag value` takes the next argument too; `--flag=value` does not
            i += if a.contains('=') { 1 } else { 2 };
            continue;
        }
        out.push(a.clone());
        i += 1;
    }
    out
}

/// The `--controller` value of a kind.
pub fn kind_arg(k: ControllerKind) -> &'static str {
    dualcam_model::kind::name(k)
}

/// The old and the new generation's u for one pose, as they come.
type Pair = (Option<[f64; 4]>, Option<[f64; 4]>);

#[derive(Debug)]
enum Phase {
    Starting,
    Shadow,
    /// The SwitchAt request: its id, frame, when it was last sent, whether acknowledged.
    Switching {
        request_id: u64,
        from_seq: u64,
        sent: Option<Instant>,
        acked: bool,
        deadline: Instant,
    },
}

/// What the supervisor must do for a swap, returned by [`Swap::poll`].
#[derive(Debug, PartialEq)]
pub enum Action {
    /// Nothing now.
    Wait,
    /// Send this request on the transmitter's control channel.
    Transmit {
        request_id: u64,
        op: ControlOp,
        generation: u32,
        from_seq: u64,
    },
    /// Progress to report to the requester.
    Progress(String),
    /// Done: the new generation flies; stop the old process.
    Done(String),
    /// Aborted: stop the new process (a pending switch is already cancelled); the old one
    /// keeps flying.
    Abort(String),
}

/// One swap in progress.
pub struct Swap {
    pub plan: SwapPlan,
    /// The new process (taken by the supervisor when the swap ends).
    pub child: Option<ChildGuard>,
    /// Its arguments (kept by the supervisor for restarts, without `--restore-from`).
    pub args: Vec<String>,
    /// Its heartbeat instance name.
    pub instance: String,
    pub report: SwapReport,
    phase: Phase,
    requested: Instant,
    ready_by: Instant,
    shadow_by: Option<Instant>,
    ready: bool,
    first_misses: Option<u64>,
    misses: u64,
    /// Per seq: the old and the new generation's u, as they come.
    pairs: BTreeMap<u64, Pair>,
    newest_seq: u64,
    newest_new_seq: u64,
    /// The first seq the new generation answered: the poses before it were published
    /// before its subscriber existed (its start-up) and are no fault of it.
    first_new_seq: Option<u64>,
    run_healthy: u32,
    unanswered: u32,
    /// The cancel of a pending switch: its request id, when last sent, until when to try.
    cancel: Option<u64>,
    cancel_sent: Option<Instant>,
    cancel_by: Option<Instant>,
    aborting: Option<String>,
    progress: Vec<String>,
}

impl Swap {
    pub fn new(
        plan: SwapPlan,
        old_generation: u32,
        new_generation: u32,
        child: ChildGuard,
        args: Vec<String>,
        ready_timeout: Duration,
    ) -> Self {
        let now = Instant::now();
        let report = SwapReport {
            old_generation,
            new_generation,
            pid: child.pid(),
            ..Default::default()
        };
        Self {
            plan,
            child: Some(child),
            args,
            instance: String::new(),
            report,
            phase: Phase::Starting,
            requested: now,
            ready_by: now + ready_timeout,
            shadow_by: None,
            ready: false,
            first_misses: None,
            misses: 0,
            pairs: BTreeMap::new(),
            first_new_seq: None,
            newest_seq: 0,
            newest_new_seq: 0,
            run_healthy: 0,
            unanswered: 0,
            cancel: None,
            cancel_sent: None,
            cancel_by: None,
            aborting: None,
            progress: Vec::new(),
        }
    }

    /// The new process's pid.
    pub fn pid(&self) -> u32 {
        self.report.pid
    }

    /// The generation being started.
    pub fn new_generation(&self) -> u32 {
        self.report.new_generation
    }

    /// A heartbeat of the new process (matched by pid by the caller).
    pub fn on_beat(&mut self, hb: &Heartbeat) {
        if hb.generation != self.report.new_generation {
            return;
        }
        if !self.ready {
            self.ready = true;
            self.instance = hb.instance_name();
            self.report.ready_ms = self.requested.elapsed().as_secs_f32() * 1e3;
            self.progress.push(format!(
                "generation {} up (pid {}) after {:.0} ms, took over generation {}'s state; shadowing",
                self.report.new_generation, self.report.pid, self.report.ready_ms, self.report.old_generation
            ));
        }
        let first = *self.first_misses.get_or_insert(hb.deadline_misses);
        self.misses = hb.deadline_misses.saturating_sub(first);
    }

    /// The old process exited mid-swap: the swap is off (its restart policy applies).
    pub fn old_exited(&mut self, why: &str) {
        self.fail(format!(
            "generation {} exited ({why})",
            self.report.old_generation
        ));
    }

    /// A command of any generation.
    pub fn on_command(&mut self, c: &ControlCommand) {
        let g = c.generation;
        if g != self.report.old_generation && g != self.report.new_generation {
            return;
        }
        let seq = c.trace.seq;
        self.newest_seq = self.newest_seq.max(seq);
        let u = if c.valid == 1 && c.u.iter().all(|v| v.is_finite()) {
            c.u
        } else if g == self.report.new_generation {
            self.fail(format!(
                "generation {g} sent an invalid command for seq {seq}: {:?}",
                c.u
            ));
            return;
        } else {
            return;
        };
        let e = self.pairs.entry(seq).or_insert((None, None));
        if g == self.report.old_generation {
            e.0 = Some(u);
        } else {
            e.1 = Some(u);
            self.newest_new_seq = self.newest_new_seq.max(seq);
            self.first_new_seq = Some(self.first_new_seq.map_or(seq, |f| f.min(seq)));
        }
    }

    fn fail(&mut self, why: String) {
        if self.aborting.is_none() {
            self.aborting = Some(why);
        }
    }

    /// Compares the settled pairs (both answered, or old answered and the new one is past).
    fn compare(&mut self) {
        // a new generation that answered, then went silent while the old one goes on: its
        // pending poses never settle by the rule below (it is never past them)
        // (counted in answers, not seqs: an invalid pose is answered by neither)
        if self.first_new_seq.is_some() {
            let behind = self
                .pairs
                .range(self.newest_new_seq + 1..)
                .filter(|(_, (o, n))| o.is_some() && n.is_none())
                .count() as u64;
            if behind >= STALL_FRAMES {
                self.fail(format!(
                    "generation {} stalled: it answered no pose after seq {} while generation {} answered {behind} more",
                    self.report.new_generation, self.newest_new_seq, self.report.old_generation
                ));
            }
        }
        let settled: Vec<u64> = self
            .pairs
            .iter()
            .filter(|(seq, (o, n))| {
                (o.is_some() && n.is_some())
                    || **seq + 2 <= self.newest_seq.min(self.newest_new_seq)
            })
            .map(|(s, _)| *s)
            .collect();
        for seq in settled {
            let Some((old, new)) = self.pairs.remove(&seq) else {
                continue;
            };
            match (old, new) {
                (Some(o), Some(n)) => {
                    self.report.shadow_compared += 1;
                    let mut worst: Option<(usize, f64)> = None;
                    for k in 0..4 {
                        let d = (n[k] - o[k]).abs();
                        self.report.divergence[k] = self.report.divergence[k].max(d);
                        if d > self.plan.max_divergence[k] {
                            worst = Some((k, d));
                        }
                    }
                    if let Phase::Switching { from_seq, .. } = self.phase
                        && seq == from_seq
                    {
                        for k in 0..4 {
                            self.report.switch_jump[k] = (n[k] - o[k]).abs();
                        }
                    }
                    if let Some((k, d)) = worst {
                        self.fail(format!(
                            "diverged at seq {seq}: |u{} new − old| = {d:.3} > bound {:.3}",
                            k + 1,
                            self.plan.max_divergence[k]
                        ));
                        self.run_healthy = 0;
                    } else {
                        self.report.shadow_healthy += 1;
                        self.run_healthy += 1;
                    }
                }
                // published while the new process was still starting: it never had them
                (Some(_), None) if self.first_new_seq.is_none_or(|f| seq < f) => {}
                (Some(_), None) => {
                    self.unanswered += 1;
                    self.run_healthy = 0;
                    if self.unanswered >= MAX_UNANSWERED {
                        self.fail(format!(
                            "generation {} left {} poses unanswered that generation {} answered (last seq {seq})",
                            self.report.new_generation, self.unanswered, self.report.old_generation
                        ));
                    }
                }
                // the new one answered a pose the old one did not (the old one may have
                // missed it, or the supervisor's queue overran): not a fault of the new one
                _ => {}
            }
        }
    }

    /// Advances the swap. `child_exit` is Some when the new process has exited; `status`
    /// is the transmitter's latest status.
    pub fn poll(
        &mut self,
        now: Instant,
        child_exit: Option<String>,
        status: Option<&TransmitterStatus>,
    ) -> Action {
        if !self.progress.is_empty() {
            return Action::Progress(self.progress.remove(0));
        }
        if let Some(why) = child_exit {
            self.fail(format!(
                "generation {} exited ({why})",
                self.report.new_generation
            ));
        }
        if self.misses > 0 {
            self.fail(format!(
                "generation {} missed {} deadline(s) in shadow",
                self.report.new_generation, self.misses
            ));
        }
        self.compare();
        if let Some(why) = self.aborting.clone() {
            return self.abort(now, why, status);
        }
        match &mut self.phase {
            Phase::Starting => {
                if self.ready {
                    self.phase = Phase::Shadow;
                    self.shadow_by = Some(
                        now + Duration::from_secs_f64(f64::from(self.plan.shadow_frames) / 10.0)
                            + Duration::from_secs(3),
                    );
                } else if now > self.ready_by {
                    self.fail(format!(
                        "generation {} sent no heartbeat within {:.0} ms",
                        self.report.new_generation,
                        self.ready_by.duration_since(self.requested).as_secs_f64() * 1e3
                    ));
                }
                Action::Wait
            }
            Phase::Shadow => {
                if self.run_healthy >= self.plan.shadow_frames {
                    let from_seq = self.newest_seq + LEAD_FRAMES;
                    self.phase = Phase::Switching {
                        request_id: rand::random::<u64>() | 1,
                        from_seq,
                        sent: None,
                        acked: false,
                        deadline: now + Duration::from_secs(3),
                    };
                    return Action::Progress(format!(
                        "{} healthy shadow frames in a row (largest divergence {}); switching at seq {from_seq}",
                        self.run_healthy,
                        fmt4(&self.report.divergence)
                    ));
                }
                if self.shadow_by.is_some_and(|t| now > t) {
                    self.fail(format!(
                        "only {} of {} healthy shadow frames in a row before the shadow timeout ({} compared)",
                        self.run_healthy, self.plan.shadow_frames, self.report.shadow_compared
                    ));
                }
                Action::Wait
            }
            Phase::Switching {
                request_id,
                from_seq,
                sent,
                acked,
                deadline,
            } => {
                let (id, from) = (*request_id, *from_seq);
                if let Some(st) = status
                    && st.last_request_id == id
                {
                    if st.last_request_refused == 1 {
                        // nothing is pending at the transmitter: nothing to cancel
                        *sent = None;
                        self.fail(format!(
                            "the transmitter refused the switch at seq {from} (its log says why)"
                        ));
                        return Action::Wait;
                    }
                    *acked = true;
                }
                if let Some(st) = status
                    && *acked
                    && st.active_generation == self.report.new_generation
                    && st.last_seq >= from
                {
                    return self.done(from, None);
                }
                if now > *deadline {
                    let why = if *acked {
                        format!("the transmitter did not reach seq {from} within 3 s")
                    } else {
                        "the transmitter did not acknowledge the switch within 3 s".to_string()
                    };
                    self.fail(why);
                    return Action::Wait;
                }
                if !*acked
                    && sent.is_none_or(|t| now.duration_since(t) > Duration::from_millis(250))
                {
                    *sent = Some(now);
                    return Action::Transmit {
                        request_id: id,
                        op: ControlOp::SwitchAt,
                        generation: self.report.new_generation,
                        from_seq: from,
                    };
                }
                Action::Wait
            }
        }
    }

    /// The abort path. When a switch may be pending at the transmitter (sent and not
    /// refused), it is cancelled first, and the transmitter's word after the cancel decides:
    /// if the new generation already flies, the swap is done after all (and says what went
    /// wrong); otherwise it is aborted and the old one keeps flying.
    fn abort(&mut self, now: Instant, why: String, status: Option<&TransmitterStatus>) -> Action {
        let pending = match self.phase {
            Phase::Switching { sent, from_seq, .. } => sent.map(|_| from_seq),
            _ => None,
        };
        if let Some(from_seq) = pending {
            let deadline = *self.cancel_by.get_or_insert(now + Duration::from_secs(3));
            let id = *self.cancel.get_or_insert(rand::random::<u64>() | 1);
            let answered = status.filter(|s| s.last_request_id == id);
            match answered {
                Some(st) if st.active_generation == self.report.new_generation => {
                    return self.done(from_seq, Some(why));
                }
                Some(_) => {}
                None if now <= deadline => {
                    if self
                        .cancel_sent
                        .is_none_or(|t| now.duration_since(t) > Duration::from_millis(200))
                    {
                        self.cancel_sent = Some(now);
                        return Action::Transmit {
                            request_id: id,
                            op: ControlOp::SwitchAt,
                            generation: self.report.old_generation,
                            from_seq: 0,
                        };
                    }
                    return Action::Wait;
                }
                None => {
                    self.report.total_ms = self.requested.elapsed().as_secs_f32() * 1e3;
                    return Action::Abort(format!(
                        "swap to generation {} aborted: {why}; the transmitter did not acknowledge \
                         the cancel of the switch at seq {from_seq} within 3 s: check `dualcam tx status`",
                        self.report.new_generation
                    ));
                }
            }
        }
        self.report.total_ms = self.requested.elapsed().as_secs_f32() * 1e3;
        Action::Abort(format!(
            "swap to generation {} aborted: {why}; generation {} keeps flying",
            self.report.new_generation, self.report.old_generation
        ))
    }

    fn done(&mut self, from_seq: u64, late_fault: Option<String>) -> Action {
        self.report.switch_seq = from_seq;
        self.report.total_ms = self.requested.elapsed().as_secs_f32() * 1e3;
        let mut msg = format!(
            "generation {} flies from seq {from_seq} (jump on the switch frame {}), generation {} in shadow; {:.0} ms",
            self.report.new_generation,
            fmt4(&self.report.switch_jump),
            self.report.old_generation,
            self.report.total_ms
        );
        if let Some(w) = late_fault {
            msg.push_str(&format!("; after the switch: {w}"));
        }
        Action::Done(msg)
    }
}

/// `[a, b, c, d]` with 3 decimals.
pub fn fmt4(v: &[f64; 4]) -> String {
    format!("[{:.3}, {:.3}, {:.3}, {:.3}]", v[0], v[1], v[2], v[3])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(v: &[&str]) -> Vec<String> {
        v.iter().map(|x| x.to_string()).collect()
    }

    #[test]
    fn successor_args_replace_and_add_flags_and_drop_a_stale_restore() {
        let args = s(&[
            "--controller",
            "backstepping",
            "--mission",
            "m.toml",
            "--generation",
            "1",
            "--restore-timeout-ms=500",
        ]);
        let set = [
            ("--generation", "2".to_string()),
            ("--controller", "pd".to_string()),
            ("--restore-from", "1".to_string()),
        ];
        let out = successor_args(&args, &set);
        assert_eq!(
            out,
            s(&[
                "--mission",
                "m.toml",
                "--restore-timeout-ms=500",
                "--generation",
                "2",
                "--controller",
                "pd",
                "--restore-from",
                "1",
            ])
        );
        // again from the successor's own args, without restore: no stale --restore-from
        let again = successor_args(&out, &[("--config", "c.toml".to_string())]);
        assert_eq!(
            again,
            s(&[
                "--mission",
                "m.toml",
                "--restore-timeout-ms=500",
                "--generation",
                "2",
                "--controller",
                "pd",
                "--config",
                "c.toml",
            ])
        );
        let eq = successor_args(
            &s(&["--generation=4", "--controller=pd"]),
            &[("--generation", "5".to_string())],
        );
        assert_eq!(eq, s(&["--controller=pd", "--generation", "5"]));
    }

    fn plan() -> SwapPlan {
        SwapPlan {
            binary: None,
            script: None,
            shadow_frames: 5,
            max_divergence: [0.5; 4],
        }
    }

    fn swap() -> Swap {
        let child =
            ChildGuard::spawn("sleeper", std::process::Command::new("sleep").arg("30")).unwrap();
        let mut sw = Swap::new(plan(), 1, 2, child, vec![], Duration::from_secs(5));
        let hb = Heartbeat {
            generation: 2,
            ..Default::default()
        };
        sw.on_beat(&hb);
        sw
    }

    fn cmd(generation: u32, seq: u64, u0: f64) -> ControlCommand {
        let mut c = ControlCommand {
            generation,
            valid: 1,
            u: [u0, 0.0, 0.0, 0.0],
            ..Default::default()
        };
        c.trace.seq = seq;
        c
    }

    fn status(id: u64, refused: bool, active: u32, last_seq: u64) -> TransmitterStatus {
        TransmitterStatus {
            last_request_id: id,
            last_request_refused: u8::from(refused),
            active_generation: active,
            last_seq,
            ..Default::default()
        }
    }

    /// Runs a swap through its shadow to the first SwitchAt; returns (request id, frame).
    fn to_switch(sw: &mut Swap) -> (u64, u64) {
        let now = Instant::now();
        assert!(matches!(sw.poll(now, None, None), Action::Progress(p) if p.contains("up")));
        assert_eq!(sw.poll(now, None, None), Action::Wait);
        for seq in 0..6 {
            sw.on_command(&cmd(1, seq, 9.8));
            sw.on_command(&cmd(2, seq, 9.9));
        }
        assert!(
            matches!(sw.poll(now, None, None), Action::Progress(p) if p.contains("switching at seq 9"))
        );
        match sw.poll(now, None, None) {
            Action::Transmit {
                request_id,
                op: ControlOp::SwitchAt,
                generation: 2,
                from_seq,
            } => (request_id, from_seq),
            a => panic!("{a:?}"),
        }
    }

    #[test]
    fn a_healthy_swap_switches_at_the_named_frame_and_reports_the_bump() {
        let mut sw = swap();
        let (id, from) = to_switch(&mut sw);
        assert_eq!(from, 9);
        let now = Instant::now();
        // acknowledged, not yet at the frame: wait (and no resend)
        assert_eq!(
            sw.poll(now, None, Some(&status(id, false, 1, 7))),
            Action::Wait
        );
        for seq in 6..10 {
            sw.on_command(&cmd(1, seq, 9.8));
            sw.on_command(&cmd(2, seq, 9.7));
        }
        match sw.poll(now, None, Some(&status(id, false, 2, 9))) {
            Action::Done(m) => assert!(m.contains("flies from seq 9"), "{m}"),
            a => panic!("{a:?}"),
        }
        assert_eq!(sw.report.switch_seq, 9);
        assert!((sw.report.switch_jump[0] - 0.1).abs() < 1e-9);
        assert_eq!(sw.report.shadow_compared, 10);
        assert!((sw.report.divergence[0] - 0.1).abs() < 1e-9);
    }

    #[test]
    fn divergence_after_the_switch_is_named_cancels_it_and_aborts() {
        let mut sw = swap();
        let (id, _) = to_switch(&mut sw);
        let now = Instant::now();
        sw.on_command(&cmd(1, 7, 9.8));
        sw.on_command(&cmd(2, 7, 12.0));
        let cancel = match sw.poll(now, None, Some(&status(id, false, 1, 7))) {
            Action::Transmit {
                request_id,
                op: ControlOp::SwitchAt,
                generation: 1,
                ..
            } => request_id,
            a => panic!("{a:?}"),
        };
        assert_ne!(cancel, id);
        // until the cancel is acknowledged, nothing is decided
        assert_eq!(
            sw.poll(now, None, Some(&status(id, false, 1, 7))),
            Action::Wait
        );
        match sw.poll(now, None, Some(&status(cancel, false, 1, 8))) {
            Action::Abort(m) => {
                assert!(m.contains("diverged at seq 7"), "{m}");
                assert!(m.contains("generation 1 keeps flying"), "{m}");
            }
            a => panic!("{a:?}"),
        }
    }

    #[test]
    fn a_cancel_that_comes_too_late_finishes_the_swap_and_says_what_went_wrong() {
        let mut sw = swap();
        let (id, _) = to_switch(&mut sw);
        let now = Instant::now();
        let _ = sw.poll(
            now,
            Some("signal: 9".into()),
            Some(&status(id, false, 1, 8)),
        );
        let cancel = sw.cancel.unwrap();
        match sw.poll(now, None, Some(&status(cancel, true, 2, 10))) {
            Action::Done(m) => assert!(m.contains("after the switch: generation 2 exited"), "{m}"),
            a => panic!("{a:?}"),
        }
    }

    #[test]
    fn a_refused_switch_aborts_without_a_cancel() {
        let mut sw = swap();
        let (id, _) = to_switch(&mut sw);
        let now = Instant::now();
        assert_eq!(
            sw.poll(now, None, Some(&status(id, true, 1, 7))),
            Action::Wait
        );
        match sw.poll(now, None, Some(&status(id, true, 1, 7))) {
            Action::Abort(m) => assert!(m.contains("refused the switch at seq 9"), "{m}"),
            a => panic!("{a:?}"),
        }
    }

    #[test]
    fn the_poses_of_the_new_processs_start_up_are_not_held_against_it() {
        // a slow start (a busy machine): the old one answers seqs 0..10 before the new one
        // answers anything; from seq 10 on both answer every pose
        let now = Instant::now();
        let mut sw = swap();
        for seq in 0..10 {
            sw.on_command(&cmd(1, seq, 9.8));
        }
        for seq in 10..20 {
            sw.on_command(&cmd(1, seq, 9.8));
            sw.on_command(&cmd(2, seq, 9.8));
        }
        for _ in 0..4 {
            let a = sw.poll(now, None, None);
            assert!(!matches!(a, Action::Abort(_)), "{a:?}");
        }
        assert_eq!(sw.unanswered, 0);
        assert!(sw.report.shadow_compared >= 10, "{:?}", sw.report);
    }

    #[test]
    fn a_new_generation_that_answers_then_goes_silent_is_stalled() {
        let now = Instant::now();
        let mut sw = swap();
        // both answer 0..=4, then only the old one: 5 frames past is a lag, 6 a stall
        for seq in 0..=9 {
            sw.on_command(&cmd(1, seq, 9.8));
            if seq <= 4 {
                sw.on_command(&cmd(2, seq, 9.8));
            }
        }
        let a = (0..3).map(|_| sw.poll(now, None, None)).last().unwrap();
        assert!(!matches!(a, Action::Abort(_)), "{a:?}");
        sw.on_command(&cmd(1, 10, 9.8));
        let a = (0..3).map(|_| sw.poll(now, None, None)).last().unwrap();
        assert!(
            matches!(&a, Action::Abort(m) if m.contains("generation 2 stalled") && m.contains("after seq 4") && m.contains("6 more")),
            "{a:?}"
        );
        // poses neither answers (invalid ones) are no lag of the new generation
        let mut sw = swap();
        for seq in 0..=4 {
            sw.on_command(&cmd(1, seq, 9.8));
            sw.on_command(&cmd(2, seq, 9.8));
        }
        // seqs 5..=14 invalid: no command of either; 15 answered by the old one first
        sw.on_command(&cmd(1, 15, 9.8));
        let a = (0..3).map(|_| sw.poll(now, None, None)).last().unwrap();
        assert!(!matches!(a, Action::Abort(_)), "{a:?}");
        // a generation that has answered nothing yet is starting, not stalled
        let mut sw = swap();
        for seq in 0..20 {
            sw.on_command(&cmd(1, seq, 9.8));
        }
        let a = (0..3).map(|_| sw.poll(now, None, None)).last().unwrap();
        assert!(!matches!(a, Action::Abort(_)), "{a:?}");
    }

    #[test]
    fn unanswered_poses_invalid_commands_and_missed_deadlines_abort_the_shadow() {
        let now = Instant::now();
        // the new one answers from seq 5, then leaves 6, 7 and 8 unanswered
        let mut sw = swap();
        for seq in 0..12 {
            sw.on_command(&cmd(1, seq, 9.8));
            if seq == 5 || seq >= 9 {
                sw.on_command(&cmd(2, seq, 9.8));
            }
        }
        let a = (0..4).map(|_| sw.poll(now, None, None)).last().unwrap();
        assert!(
            matches!(&a, Action::Abort(m) if m.contains("left 3 poses unanswered") && m.contains("last seq 8")),
            "{a:?}"
        );

        let mut sw = swap();
        let mut c = cmd(2, 0, f64::NAN);
        c.valid = 1;
        sw.on_command(&c);
        let a = (0..3).map(|_| sw.poll(now, None, None)).last().unwrap();
        assert!(
            matches!(&a, Action::Abort(m) if m.contains("invalid command")),
            "{a:?}"
        );

        let mut sw = swap();
        sw.on_beat(&Heartbeat {
            generation: 2,
            deadline_misses: 2,
            ..Default::default()
        });
        let a = (0..3).map(|_| sw.poll(now, None, None)).last().unwrap();
        assert!(
            matches!(&a, Action::Abort(m) if m.contains("missed 2 deadline")),
            "{a:?}"
        );
    }
}
