//! The transmitter process: commands in, the vehicle link out.
//!
//! Inputs (one WaitSet): `command` (every controller generation), `transmitter/control`
//! (arming, the generation switch), and `pose` (the altitude, for the failsafe's cut). A
//! periodic tick drives the watchdog, keeps each serial output at its frame rate when
//! commands pause, publishes the status, and closes latency intervals.
//!
//! Every command the [`Arbiter`] forwards is written at once to every output (sim link first,
//! it is the cheapest, then each serial port). After the last write returns the trace gets its
//! `transmitted_ns` and goes into the latency histograms. A serial fault puts that output in
//! its failsafe state: the flight controller stops receiving RC frames and applies its own
//! failsafe, this process logs the fault once, retries with backoff, and resumes the current
//! command when the port is back. It never crashes on a fault.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use dualcam_ipc::{
    Actuation, ControlCommand, ControlOp, FcStatus, PoseEstimate, Trace, TransmitterControl,
    TransmitterStatus, names,
};
use dualcam_model::vehicle::{QuadParams, forces_from_inputs, saturate_forces};
use dualcam_runtime::args::finite_in;
use dualcam_runtime::latency::{Latency, Percentiles, StageTimer, StageTimes};
use dualcam_runtime::supervision::Supervision;
use dualcam_runtime::{
    ActorSpec, Event, EventPublisher, Exit, Flow, LoopCtx, Qos, Service, now_ns,
};
use serde::Serialize;

use crate::arbiter::{Arbiter, Phase};
use crate::arming::{Arm, ArmSequence, Arming, FcView, SequenceConfig};
use crate::config::{self, Config, SerialOutput};
use crate::mav;
use crate::rate::FrameClock;
use crate::serial::{LinkState, SerialLink};

/// Arguments of `dualcam-transmitter`.
#[derive(Debug, Clone, clap::Args)]
pub struct TransmitterArgs {
    /// Configuration file (TOML), read and checked as it is parsed; without one, the
    /// defaults: sim link only, disarmed.
    #[arg(long, value_parser = parse_config)]
    pub config: Option<Config>,
    /// Instance name.
    #[arg(long, default_value = "transmitter", value_parser = parse_instance)]
    pub instance: String,
    /// Arm at start (otherwise arming waits for the control channel or the config).
    #[arg(long)]
    pub armed: bool,
    /// The generation forwarded at start (overrides the config).
    #[arg(long)]
    pub active_generation: Option<u32>,
    /// Arming as the previous transmitter process left it (overrides the config and
    /// `--armed`): the supervisor passes it when it restarts a transmitter.
    #[arg(long)]
    pub resume_armed: Option<bool>,
    /// The previous transmitter process died in flight: start with the watchdog engaged
    /// (holding hover thrust) until the active generation's commands flow again, instead of
    /// waiting, as after arming on the ground, for a first command.
    #[arg(long)]
    pub resume_flying: bool,
    /// Append latency intervals to this HdrHistogram interval log.
    #[arg(long)]
    pub latency_log: Option<PathBuf>,
    /// The vehicle (hover thrust, rotor limits) comes from the rig's `[vehicle]`.
    #[command(flatten)]
    pub rig: dualcam_model::rig::RigArg,
    /// Length of a latency interval, s (0.1 to 3600).
    #[arg(long, default_value_t = 1.0, value_parser = finite_in(0.1, 3600.0))]
    pub latency_interval_s: f64,
}

fn parse_config(s: &str) -> Result<Config, String> {
    config::load(std::path::Path::new(s)).map_err(|e| format!("transmitter config {e}"))
}

fn parse_instance(s: &str) -> Result<String, String> {
    dualcam_runtime::validate_name("instance", s).map_err(|e| e.to_string())?;
    Ok(s.into())
}

impl TransmitterArgs {
    /// The configuration with the command line's overrides.
    fn config(&self) -> Config {
        let mut cfg = self.config.clone().unwrap_or_default();
        if self.armed {
            cfg.armed = true;
        }
        if let Some(a) = self.resume_armed {
            cfg.armed = a;
        }
        if let Some(g) = self.active_generation {
            cfg.active_generation = g;
        }
        cfg
    }

    fn sim_link(&self) -> bool {
        self.config.as_ref().is_none_or(|c| c.sim_link)
    }

    /// An output arms its firmware through the sequence paced by `fc/status` (read from
    /// `dualcam-fc`; a MAVLink output reads its autopilot itself).
    fn fc_status(&self) -> bool {
        !self.mavlink()
            && self
                .config
                .as_ref()
                .is_some_and(|c| c.serial.iter().any(|s| s.arming == Arming::FcStatus))
    }

    /// An output speaks MAVLink: its autopilot's read-back goes out as `fc/status`.
    fn mavlink(&self) -> bool {
        self.config
            .as_ref()
            .is_some_and(|c| c.serial.iter().any(|s| s.mav.is_some()))
    }
}

/// What the transmitter did, printed as one JSON line when it ends.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TransmitterSummary {
    pub active_generation: u32,
    pub forwarded: u64,
    pub shadow: u64,
    pub dropped_invalid: u64,
    pub stale: u64,
    /// Commands refused because their capture was older than `max-capture-age-ms`.
    pub stale_capture: u64,
    pub failsafe_entries: u64,
    pub failsafe_frames: u64,
    /// Commands refused because their process was not started by this transmitter's parent.
    pub refused_senders: u64,
    pub actuations: u64,
    pub serial_written: u64,
    pub serial_faults: u64,
    /// Each serial output's frame schedule: its port, frames sent, frame slots that passed
    /// without a frame (the host stalled), and the rate achieved over the run.
    pub serial_rates: Vec<OutputRate>,
    /// The arm sequence (outputs with `arming = "fc-status"`): times the switch went on to
    /// arm, and times the firmware disarmed itself.
    pub arm_attempts: u64,
    pub firmware_disarms: u64,
    /// Each MAVLink output: what went out and what its autopilot sent back.
    pub mavlink: Vec<MavlinkSummary>,
    pub control_requests: u64,
    pub control_refused: u64,
    pub latency_us: std::collections::BTreeMap<String, Percentiles>,
    pub latency_log: Option<PathBuf>,
    /// Wake: from the command's publish to the start of its handling; compute: arbiter,
    /// sim link and serial writes, to `transmitted_ns`.
    pub times: StageTimes,
}

struct Output {
    cfg: SerialOutput,
    link: SerialLink,
    /// Its frame schedule (the configured rate).
    clock: FrameClock,
    was_down: Option<u64>,
    /// A MAVLink output's encoder and read-back.
    mav: Option<MavOutput>,
}

struct MavOutput {
    enc: mav::Encoder,
    peer: Arc<Mutex<mav::Peer>>,
    /// The thread reading the device, and the link's reconnection count it was made at.
    reader: Option<(mav::Reader, u64)>,
    buf: Vec<u8>,
}

impl MavOutput {
    fn peer(&self) -> mav::Peer {
        self.peer.lock().map(|p| p.clone()).unwrap_or_default()
    }

    /// The read-back follows the device: a new reader after each reconnection (or when the
    /// last one ended on a device error).
    fn follow(&mut self, link: &SerialLink, port: &str) {
        let current = link.reconnects();
        let stale = self
            .reader
            .as_ref()
            .is_none_or(|(r, at)| r.finished() || *at != current);
        if !stale {
            return;
        }
        let Some(src) = link.reader() else { return };
        self.reader = None;
        match mav::spawn_reader(src, self.peer.clone()) {
            Ok(reader) => self.reader = Some((reader, current)),
            Err(e) => tracing::warn!(port, "mavlink read-back: {e}"),
        }
    }
}

/// What went out on a MAVLink output, and what came back.
#[derive(Debug, Clone, Serialize)]
pub struct MavlinkSummary {
    pub port: String,
    pub heartbeats_sent: u64,
    pub setpoints_sent: u64,
    pub arm_commands: u64,
    pub peer_messages: u64,
    pub peer_heartbeats: u64,
    pub peer_armed: bool,
}

struct Tx {
    p: QuadParams,
    /// The last forwarded command's flight-controller set-point (angle-mode outputs).
    attitude: dualcam_ipc::AttitudeSetpoint,
    arbiter: Arbiter,
    outputs: Vec<Output>,
    /// The arm sequence of the outputs with `arming = "fc-status"`, and the firmware's newest
    /// reading.
    sequence: ArmSequence,
    fc: Option<FcView>,
    last_trace: Trace,
    actuations: u64,
    failsafe_frames: u64,
    control_requests: u64,
    control_refused: u64,
    last_request_id: u64,
    last_refused: bool,
    status_dirty: bool,
}

impl Tx {
    fn serial_totals(&self) -> (u64, u64, u32) {
        let mut t = (0, 0, 0);
        for o in &self.outputs {
            t.0 += o.link.written;
            t.1 += o.link.faults;
            t.2 += u32::from(matches!(o.link.state(), LinkState::Down { .. }));
        }
        t
    }

    fn status(&self) -> TransmitterStatus {
        let c = self.arbiter.counters;
        let (written, faults, down) = self.serial_totals();
        let (pg, ps) = self.arbiter.pending().unwrap_or((0, 0));
        TransmitterStatus {
            stamp_ns: now_ns(),
            last_request_id: self.last_request_id,
            last_request_refused: u8::from(self.last_refused),
            armed: u8::from(self.arbiter.armed()),
            phase: self.arbiter.phase() as u8,
            active_generation: self.arbiter.active(),
            pending_generation: pg,
            pending_from_seq: ps,
            last_seq: self.arbiter.last_seq().unwrap_or(0),
            forwarded: c.forwarded,
            shadow: c.shadow,
            dropped_invalid: c.dropped_invalid,
            stale: c.stale_seq,
            failsafe_entries: c.failsafe_entries,
            serial_written: written,
            serial_faults: faults,
            serial_down: down,
        }
    }

    /// One command from an allowed sender: forwarded (emitted, published on `transmitted`,
    /// timed) when the arbiter lets it through.
    fn command(
        &mut self,
        cmd: &ControlCommand,
        t: f64,
        ports: &TransmitterPorts,
        ctx: &mut LoopCtx,
        timer: &mut StageTimer,
        latency: &mut Latency,
    ) {
        let before = self.arbiter.counters;
        let active = self.arbiter.active();
        let t0 = now_ns();
        let forwarded = self.arbiter.on_command(cmd, t);
        if self.arbiter.active() != active {
            // a switch was taken: said at once (a swap's or a failover's wait ends on it)
            self.status_dirty = true;
        }
        if let Some(u) = forwarded {
            self.attitude = cmd.attitude;
            let mut trace = cmd.trace;
            trace.transmitted_ns = self.emit(u, trace, ports.actuation.as_ref(), true);
            let sent = Actuation {
                trace,
                generation: self.arbiter.active(),
                armed: u8::from(self.arbiter.armed()),
                phase: self.arbiter.phase() as u8,
                u,
                forces: [0.0; 4],
            };
            if let Err(e) = ports.transmitted.send_copy(sent) {
                tracing::warn!("transmitted: {e}");
            }
            timer.record(cmd.trace.controlled_ns, t0, trace.transmitted_ns);
            latency.record(&trace);
            self.last_trace = trace;
            ctx.produced += 1;
        } else if self.arbiter.counters.dropped_invalid > before.dropped_invalid {
            ctx.dropped += 1;
        }
    }

    fn control(&mut self, req: &TransmitterControl) {
        self.status_dirty = true;
        if req.request_id != 0 && req.request_id == self.last_request_id {
            // a resend of the request just applied: acknowledge again, apply once
            return;
        }
        self.control_requests += 1;
        let result = match ControlOp::from_u8(req.op) {
            Some(ControlOp::Arm) => {
                self.arbiter.set_armed(true);
                tracing::info!(request = req.request_id, "armed");
                Ok(())
            }
            Some(ControlOp::Disarm) => {
                self.arbiter.set_armed(false);
                tracing::info!(request = req.request_id, "disarmed");
                Ok(())
            }
            Some(ControlOp::SwitchAt) => self
                .arbiter
                .switch_at(req.generation, req.from_seq)
                .map_err(|e| e.to_string())
                .inspect(|()| {
                    tracing::info!(
                        request = req.request_id,
                        generation = req.generation,
                        from_seq = req.from_seq,
                        "generation switch scheduled"
                    );
                }),
            Some(ControlOp::None) | None => Err(format!("unknown control op {}", req.op)),
        };
        self.last_request_id = req.request_id;
        self.last_refused = result.is_err();
        if let Err(e) = result {
            self.control_refused += 1;
            tracing::warn!(request = req.request_id, "control request refused: {e}");
        }
    }

    /// Writes `u` to every output (a command's at once, within each output's rate; a
    /// failsafe value at the outputs' own schedule, by [`Tx::keep_alive`]); returns the stamp
    /// after the last write.
    fn emit(
        &mut self,
        u: [f64; 4],
        trace: Trace,
        actuation: Option<&EventPublisher<Actuation>>,
        command: bool,
    ) -> u64 {
        let armed = self.arbiter.armed();
        let forces = if armed {
            saturate_forces(&self.p, forces_from_inputs(&self.p, u))
        } else {
            [0.0; 4]
        };
        if let Some(publisher) = actuation {
            let mut t = trace;
            t.transmitted_ns = now_ns();
            let msg = Actuation {
                trace: t,
                generation: self.arbiter.active(),
                armed: u8::from(armed),
                phase: self.arbiter.phase() as u8,
                u,
                forces,
            };
            match publisher.send_copy(msg) {
                Ok(()) => self.actuations += 1,
                Err(e) => tracing::warn!("sim link: {e}"),
            }
        }
        let now = now_ns();
        let limits = *self.arbiter.limits();
        let att = self.setpoint();
        if command {
            for i in 0..self.outputs.len() {
                let Some(arm) = self.arm_of(&self.outputs[i]) else {
                    write_heartbeat(&mut self.outputs[i], now);
                    continue;
                };
                let o = &mut self.outputs[i];
                if o.clock.on_command(now) {
                    send_values(o, &u, att, &self.p, &limits, arm, now);
                }
            }
        }
        now_ns()
    }

    /// What an output's arm switch and throttle carry; `None`: send nothing yet. An output
    /// armed through the sequence stays silent until the firmware's first reading: a
    /// transmitter restarted in flight must not send the switch off before it knows the
    /// firmware is armed (a silence of a few ten milliseconds the firmware rides out).
    fn arm_of(&self, o: &Output) -> Option<Arm> {
        match o.cfg.arming {
            Arming::Switch => Some(self.arbiter.armed().into()),
            Arming::FcStatus if self.fc.is_none() && self.arbiter.armed() => None,
            Arming::FcStatus => Some(self.sequence.arm()),
        }
    }

    /// Takes the firmware's newest reading and advances the arm sequence.
    fn on_fc_status(&mut self, view: Option<FcView>, now: u64) {
        if view.is_some() {
            self.fc = view;
        }
        let before = self.sequence.arm();
        let arm = self
            .sequence
            .update(self.arbiter.armed(), self.fc.as_ref(), now);
        if arm != before {
            self.status_dirty = true;
            tracing::info!(?arm, fc = ?self.fc, "arm sequence");
        }
    }

    /// The set-point for angle-mode outputs: the last command's while commands flow, level
    /// in the failsafe (its thrust comes from the arbiter's u1 either way).
    fn setpoint(&self) -> dualcam_ipc::AttitudeSetpoint {
        if self.arbiter.phase() == Phase::Forwarding {
            self.attitude
        } else {
            dualcam_ipc::AttitudeSetpoint::default()
        }
    }

    /// Keeps every serial output at its rate: a waiting command, or the current values again
    /// (the last command's, the failsafe's, or the disarmed ones).
    fn keep_alive(&mut self, now: u64) {
        let u = self.arbiter.output();
        let limits = *self.arbiter.limits();
        let att = self.setpoint();
        for i in 0..self.outputs.len() {
            let Some(arm) = self.arm_of(&self.outputs[i]) else {
                write_heartbeat(&mut self.outputs[i], now);
                continue;
            };
            let o = &mut self.outputs[i];
            if o.clock.on_tick(now) {
                send_values(o, &u, att, &self.p, &limits, arm, now);
            }
        }
    }
}

/// One frame of `u` (and, for angle and attitude outputs, `att`) on `o`.
fn send_values(
    o: &mut Output,
    u: &[f64; 4],
    att: dualcam_ipc::AttitudeSetpoint,
    p: &QuadParams,
    limits: &dualcam_model::InputLimits,
    arm: Arm,
    now: u64,
) {
    let channels = o.cfg.map.channels_for(u, Some((&att, p)), limits, arm);
    let (roll, pitch, yaw_rate) = crate::channels::angles(&att);
    let sp = mav::Setpoint {
        channels: &channels,
        arm,
        u1: u[0],
        roll,
        pitch,
        yaw_rate,
        g: p.g,
    };
    write_output(o, &sp, now);
}

/// One frame on `o`: its channels, or for MAVLink the whole set-point.
fn write_output(o: &mut Output, sp: &mav::Setpoint, now: u64) {
    let result = match &mut o.mav {
        None => o.link.write_frame(o.cfg.protocol, sp.channels),
        Some(m) => {
            let peer = m.peer();
            m.enc.frame(sp, &peer, now, &mut m.buf);
            let r = o.link.write_bytes(&m.buf);
            if r.is_ok() {
                m.follow(&o.link, &o.cfg.port);
            }
            r
        }
    };
    note_result(o, result, now);
}

/// A MAVLink output that may not send set-points yet (a restarted transmitter that has not
/// heard its autopilot): its heartbeat alone, once a second, so that the autopilot answers.
fn write_heartbeat(o: &mut Output, now: u64) {
    let Some(m) = &mut o.mav else { return };
    if !m.enc.heartbeat_due(now, &mut m.buf) {
        return;
    }
    let r = o.link.write_bytes(&m.buf);
    if r.is_ok() {
        m.follow(&o.link, &o.cfg.port);
    }
    note_result(o, r, now);
}

fn note_result(o: &mut Output, result: Result<(), crate::serial::SerialError>, now: u64) {
    match result {
        Ok(()) => {
            if let Some(since) = o.was_down.take() {
                tracing::warn!(
                    port = %o.cfg.port,
                    down_s = (now - since) as f64 / 1e9,
                    "serial link up again; sending the current command"
                );
            }
        }
        Err(e) => {
            // retries follow the link's backoff; log the fault once per outage
            if o.was_down.is_none() {
                o.was_down = Some(now);
                tracing::error!(
                    port = %o.cfg.port,
                    "serial link fault: {e}; this output is in failsafe (no RC frames reach the \
                     flight controller) until it reconnects"
                );
            }
        }
    }
}

dualcam_runtime::ports! {
    /// The transmitter's ports.
    pub struct TransmitterPorts(a: TransmitterArgs) {
        inputs TransmitterInput {
            /// Commands of every controller generation.
            Commands => commands: ControlCommand = names::COMMAND, Qos::MULTI;
            /// Arming and the generation switch (the supervisor, `dualcam tx`).
            Control => control: TransmitterControl = names::TRANSMITTER_CONTROL, Qos::MULTI;
            /// Poses, for the altitude of the failsafe's cut.
            Pose => pose: PoseEstimate = names::POSE, Qos::STREAM;
        }
        polled {
            /// The flight controller's firmware as read back, for the arm sequence.
            fc_status: FcStatus = names::FC_STATUS, Qos::LATEST, when a.fc_status();
        }
        outputs {
            /// Arming, phase, generations and counters.
            status: TransmitterStatus = names::TRANSMITTER_STATUS, Qos::LATEST;
            /// The simulated vehicle link (rotor forces to the plant).
            actuation: Actuation = names::ACTUATION, Qos::STREAM, when a.sim_link();
            /// Every forwarded command as it went out, whatever the outputs (the latency).
            transmitted: Actuation = names::TRANSMITTED, Qos::STREAM;
            /// A MAVLink output's autopilot as read back (at most 20 Hz).
            fc_readback: FcStatus = names::FC_STATUS, Qos::LATEST, when a.mavlink();
        }
    }
}

/// The transmitter process's state.
pub struct TransmitterService {
    tx: Tx,
    tick: Duration,
    latency: Latency,
    interval_ns: u64,
    next_interval: u64,
    next_status: u64,
    /// CLOCK_MONOTONIC at the loop's first wake (for the outputs' rates), and whether it came.
    started_ns: u64,
    looping: bool,
    timer: StageTimer,
    /// Started by `dualcam up`: when it dies, this process is not killed with it but flies
    /// the failsafe to its end (the controllers die with the supervisor, so the watchdog
    /// engages), then leaves the link.
    supervision: Supervision,
    senders: crate::origin::Senders,
    orphan: OrphanWatch,
    /// The MAVLink read-back last published, and when the next may go.
    peer_messages: u64,
    next_peer_status: u64,
}

impl Service for TransmitterService {
    const BINARY: &'static str = "dualcam-transmitter";
    const ABOUT: &'static str =
        "Forwards the active controller's commands to the vehicle (sim link, MSP, CRSF)";
    type Ports = TransmitterPorts;
    type Summary = TransmitterSummary;

    fn spec(a: &TransmitterArgs) -> ActorSpec {
        ActorSpec::new("transmitter", &a.instance)
    }

    fn start(a: &TransmitterArgs) -> anyhow::Result<Self> {
        let cfg = a.config();
        let mut outputs = Vec::new();
        for s in &cfg.serial {
            let link = SerialLink::open(&s.port, s.baud, Duration::from_millis(s.write_timeout_ms))
                .map_err(|e| {
                    anyhow::anyhow!("{e} (check the port and baud in the transmitter config)")
                })?;
            let mav = match (s.protocol.mavlink(), s.mav) {
                (Some(kind), Some(c)) => Some(MavOutput {
                    enc: mav::Encoder::new(kind, c, now_ns()),
                    peer: Arc::new(Mutex::new(mav::Peer::new())),
                    reader: None,
                    buf: Vec::with_capacity(128),
                }),
                _ => None,
            };
            outputs.push(Output {
                clock: FrameClock::new((1e9 / s.rate_hz) as u64, now_ns()),
                cfg: s.clone(),
                link,
                was_down: None,
                mav,
            });
        }
        let p: QuadParams = a.rig.get().vehicle;
        let mut arbiter = Arbiter::new(p, cfg.arbiter, cfg.active_generation);
        arbiter.set_armed(cfg.armed);
        if a.resume_flying && cfg.armed {
            arbiter.resume_in_flight(now_ns() as f64 * 1e-9);
            tracing::warn!(
                generation = cfg.active_generation,
                "resuming a flight: holding until generation {}'s commands come",
                cfg.active_generation
            );
        }
        let start = now_ns();
        let latency = match &a.latency_log {
            Some(path) => {
                Latency::with_log(start, path, &format!("dualcam transmitter {}", a.instance))?
            }
            None => Latency::new(start),
        };
        let interval_ns = (a.latency_interval_s * 1e9) as u64;
        // the tick: fast enough for the watchdog (a third of it) and for the fastest serial
        // rate (a third of its period: each slot's second half sees a tick, early or late)
        let mut tick_s = cfg.arbiter.watchdog_s / 3.0;
        for s in &cfg.serial {
            tick_s = tick_s.min(1.0 / s.rate_hz / 3.0);
        }
        let tick = Duration::from_secs_f64(tick_s.clamp(0.001, 0.05));
        tracing::info!(
            armed = cfg.armed,
            generation = cfg.active_generation,
            sim_link = cfg.sim_link,
            serial = cfg.serial.len(),
            tick_ms = tick.as_secs_f64() * 1e3,
            "transmitter configured"
        );
        Ok(Self {
            tx: Tx {
                p,
                attitude: Default::default(),
                arbiter,
                outputs,
                sequence: ArmSequence::new(SequenceConfig::default()),
                fc: None,
                last_trace: Trace::default(),
                actuations: 0,
                failsafe_frames: 0,
                control_requests: 0,
                control_refused: 0,
                last_request_id: 0,
                last_refused: false,
                status_dirty: true,
            },
            tick,
            latency,
            interval_ns,
            next_interval: start + interval_ns,
            next_status: start,
            started_ns: start,
            looping: false,
            timer: StageTimer::default(),
            supervision: Supervision::from_env(),
            senders: crate::origin::Senders::new(std::os::unix::process::parent_id()),
            orphan: OrphanWatch::default(),
            peer_messages: 0,
            next_peer_status: 0,
        })
    }

    fn tick(&self) -> Option<Duration> {
        Some(self.tick)
    }

    fn handle(
        &mut self,
        event: Event<TransmitterInput>,
        ports: &TransmitterPorts,
        ctx: &mut LoopCtx,
    ) -> anyhow::Result<Flow> {
        let now = now_ns();
        let t = now as f64 * 1e-9;
        let tx = &mut self.tx;
        if !self.looping {
            // the outputs' schedules start with the loop, not with the set-up before it
            self.looping = true;
            self.started_ns = now;
            for o in &mut tx.outputs {
                o.clock = FrameClock::new(o.clock.period_ns(), now);
            }
        }
        match event {
            Event::Input(TransmitterInput::Commands) => {
                let (senders, timer, latency) =
                    (&mut self.senders, &mut self.timer, &mut self.latency);
                ports.commands.drain_from(|from, cmd| {
                    if !senders.allowed(from, dualcam_runtime::proc::parent_of) {
                        ctx.dropped += 1;
                        return;
                    }
                    tx.command(cmd, t, ports, ctx, timer, latency);
                });
            }
            Event::Input(TransmitterInput::Control) => {
                ports.control.drain(|req| tx.control(req));
                // a failover's switch: the standby's command for the switch's frame may be
                // in already (it is forwarded now, not a frame later)
                if let Some(cmd) = tx.arbiter.take_held() {
                    tx.command(&cmd, t, ports, ctx, &mut self.timer, &mut self.latency);
                }
            }
            Event::Input(TransmitterInput::Pose) => {
                if let Some(pose) = ports.pose.latest()
                    && pose.valid == 1
                {
                    tx.arbiter.set_altitude(pose.position[2]);
                }
            }
            Event::Tick => {
                if let Some(sub) = &ports.fc_status {
                    let view = sub.latest().map(|st| FcView {
                        stamp_ns: st.stamp_ns,
                        link_up: st.link_up == 1,
                        armed: st.armed == 1,
                        flags: st.arming_disable_flags,
                    });
                    tx.on_fc_status(view, now);
                }
                if let Some(peer) = tx
                    .outputs
                    .iter()
                    .find_map(|o| o.mav.as_ref())
                    .map(MavOutput::peer)
                {
                    tx.on_fc_status(peer.view(now), now);
                    if peer.messages != self.peer_messages
                        && now >= self.next_peer_status
                        && let Some(out) = &ports.fc_readback
                    {
                        self.peer_messages = peer.messages;
                        self.next_peer_status = now + 50_000_000;
                        if let Err(e) = out.send_copy(peer.fc_status(now)) {
                            tracing::warn!("fc/status not published: {e}");
                        }
                    }
                }
                let phase_before = tx.arbiter.phase();
                if let Some(u) = tx.arbiter.tick(t) {
                    let trace = Trace::new(tx.last_trace.seq, 0);
                    tx.emit(u, trace, ports.actuation.as_ref(), false);
                    tx.failsafe_frames += 1;
                }
                tx.keep_alive(now);
                if tx.arbiter.phase() != phase_before {
                    tx.status_dirty = true;
                    if matches!(
                        tx.arbiter.phase(),
                        Phase::FailsafeHold | Phase::FailsafeDescend | Phase::FailsafeCut
                    ) {
                        tracing::warn!(phase = ?tx.arbiter.phase(), "watchdog failsafe");
                    } else {
                        tracing::info!(phase = ?tx.arbiter.phase(), "commands flowing");
                    }
                }
                if now >= self.next_interval {
                    self.latency.end_interval(now);
                    self.next_interval = now + self.interval_ns;
                }
                if self.orphan.check(&self.supervision, &tx.arbiter, t) {
                    return Ok(Flow::Stop);
                }
            }
            Event::Missed(_) => {}
        }
        if tx.status_dirty || now >= self.next_status {
            if let Err(e) = ports.status.send_copy(tx.status()) {
                tracing::warn!("status not published: {e}");
            }
            tx.status_dirty = false;
            self.next_status = now + 200_000_000;
        }
        Ok(Flow::Continue)
    }

    fn exit_label(&self, exit: Exit) -> &'static str {
        match exit {
            // the supervisor died and the failsafe ran to its end
            Exit::Stopped if self.orphan.since.is_some() => "orphaned: failsafe flown",
            _ => exit.as_str(),
        }
    }

    fn finish(
        self,
        _: Exit,
        ports: &TransmitterPorts,
        _: &LoopCtx,
    ) -> anyhow::Result<TransmitterSummary> {
        let tx = self.tx;
        // the final status, so a reader sees the last counters
        let _ = ports.status.send_copy(tx.status());
        let c = tx.arbiter.counters;
        let (serial_written, serial_faults, _) = tx.serial_totals();
        let latency_us = self.latency.summary();
        let latency_log = self.latency.finish(now_ns())?;
        Ok(TransmitterSummary {
            active_generation: tx.arbiter.active(),
            forwarded: c.forwarded,
            shadow: c.shadow,
            dropped_invalid: c.dropped_invalid,
            stale: c.stale_seq,
            stale_capture: c.stale_capture,
            failsafe_entries: c.failsafe_entries,
            failsafe_frames: tx.failsafe_frames,
            refused_senders: self.senders.refused,
            actuations: tx.actuations,
            serial_written,
            serial_faults,
            serial_rates: tx
                .outputs
                .iter()
                .map(|o| {
                    let secs = now_ns().saturating_sub(self.started_ns) as f64 * 1e-9;
                    OutputRate {
                        port: o.cfg.port.clone(),
                        seconds: secs,
                        configured_hz: o.cfg.rate_hz,
                        frames: o.clock.frames,
                        missed: o.clock.missed,
                        achieved_hz: o.clock.frames as f64 / secs.max(1e-9),
                        refused_by_peer: o.link.refused,
                    }
                })
                .collect(),
            mavlink: tx
                .outputs
                .iter()
                .filter_map(|o| {
                    let m = o.mav.as_ref()?;
                    let peer = m.peer();
                    Some(MavlinkSummary {
                        port: o.cfg.port.clone(),
                        heartbeats_sent: m.enc.heartbeats,
                        setpoints_sent: m.enc.setpoints,
                        arm_commands: m.enc.arm.sent,
                        peer_messages: peer.messages,
                        peer_heartbeats: peer.heartbeats,
                        peer_armed: peer.armed,
                    })
                })
                .collect(),
            arm_attempts: tx.sequence.attempts,
            firmware_disarms: tx.sequence.firmware_disarms,
            control_requests: tx.control_requests,
            control_refused: tx.control_refused,
            latency_us,
            latency_log,
            times: self.timer.times(),
        })
    }
}

/// One serial output's rate over the run.
#[derive(Debug, Clone, Serialize)]
pub struct OutputRate {
    pub port: String,
    /// Over how long, s (the transmitter's run).
    pub seconds: f64,
    pub configured_hz: f64,
    pub frames: u64,
    pub missed: u64,
    pub achieved_hz: f64,
    /// UDP frames whose peer's host said nothing listens there (not yet up).
    pub refused_by_peer: u64,
}

/// How long the motors stay commanded off before an orphaned transmitter leaves the link.
const ORPHAN_CUT_HOLD_S: f64 = 0.5;

/// The transmitter's watch on its supervisor (see [`dualcam_runtime::supervision`]).
#[derive(Debug, Default)]
struct OrphanWatch {
    /// When the supervisor was found gone (CLOCK_MONOTONIC s).
    since: Option<f64>,
    cut_since: Option<f64>,
}

impl OrphanWatch {
    /// True when the process should end: its supervisor is gone and nothing is left to fly
    /// (disarmed, never flown since arming, or the failsafe's cut held for a moment).
    fn check(&mut self, supervision: &Supervision, arbiter: &Arbiter, t: f64) -> bool {
        if self.since.is_none() {
            if !supervision.orphaned() {
                return false;
            }
            self.since = Some(t);
            tracing::error!(
                phase = ?arbiter.phase(),
                "the supervisor is gone: flying the failsafe to its end, then leaving the link"
            );
        }
        match arbiter.phase() {
            _ if !arbiter.armed() => true,
            Phase::Waiting => true,
            Phase::FailsafeCut => {
                let since = *self.cut_since.get_or_insert(t);
                t - since >= ORPHAN_CUT_HOLD_S
            }
            _ => false,
        }
    }
}
