//! The `dualcam-fc` process: the Betaflight SITL as a service of the set.
//!
//! At start it launches the firmware in its directory, applies and reads back
//! [`crate::setup::lines`] over the CLI, saves (the SITL exits: its reboot) and starts it
//! again. Then every plant truth (`plant`) goes to the firmware as its vehicle state, and
//! the firmware's newest motor outputs, through [`crate::motor`], go to the plant as rotor
//! forces (`actuation`). A tick reads the firmware back over MSP (armed, failsafe, arming
//! flags, the RC channels it reads, its attitude) into `fc/status`. The transmitter reaches
//! the firmware as a radio would, on its RC input (UDP 9004), through the bridge's gate
//! ([`crate::rc`], UDP 9014), which opens once the firmware has started.

use std::net::UdpSocket;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use dualcam_ipc::{Actuation, FcStatus, PlantState, Trace, names};
use dualcam_model::frames::rotation;
use dualcam_model::rig::RigArg;
use dualcam_runtime::args::finite_in;
use dualcam_runtime::{ActorSpec, Event, Exit, Flow, LoopCtx, Qos, Service, now_ns};
use nalgebra::Vector3;
use serde::Serialize;

use crate::link::{Port, Sitl};
use crate::motor::Motors;
use crate::sitl::{self, Accelerometer, VehicleState};

/// Arguments of `dualcam-fc`.
#[derive(Debug, Clone, clap::Args)]
pub struct FcArgs {
    /// The SITL binary (deploy/betaflight.sh builds it).
    #[arg(long, default_value = "target/betaflight/betaflight_SITL.elf")]
    pub sitl: PathBuf,
    /// The firmware's directory (its saved configuration, eeprom.bin, and its log).
    #[arg(long)]
    pub workdir: PathBuf,
    /// The vehicle (rotor limit) comes from the rig's `[vehicle]`.
    #[command(flatten)]
    pub rig: RigArg,
    /// The rotors' speed lag, ms (first order).
    #[arg(long, default_value_t = 20.0, value_parser = finite_in(0.0, 500.0))]
    pub motor_lag_ms: f64,
    /// Where the transmitter's RC packets are taken, for the firmware (see `dualcam_fc::rc`).
    #[arg(long, default_value = "127.0.0.1:9014")]
    pub rc_listen: std::net::SocketAddr,
    /// How often the firmware is read back over MSP, Hz.
    #[arg(long, default_value_t = 20.0, value_parser = finite_in(1.0, 100.0))]
    pub status_hz: f64,
}

/// What the firmware did, printed as one JSON line at the end.
#[derive(Debug, Default, Serialize)]
pub struct FcSummary {
    pub firmware: String,
    pub states_sent: u64,
    pub motor_packets: u64,
    pub status_replies: u64,
    pub status_timeouts: u64,
    /// Seconds from this service's ready (the firmware booted) until nothing but the arm
    /// switch kept it from arming (its sensors calibrated, the transmitter heard).
    pub ready_after_s: Option<f64>,
    pub armed_s: f64,
    pub arms: u64,
    pub failsafe_entries: u64,
    pub last_arming_disable_flags: u32,
    /// RC packets passed to the firmware, held back while it started, malformed.
    pub rc_forwarded: u64,
    pub rc_held_back: u64,
    pub rc_malformed: u64,
    /// Times the transmitter fell silent, and the failsafe packets the gate sent then.
    pub rc_losses: u64,
    pub rc_failsafe_packets: u64,
    /// Read-backs of the firmware's channels (MSP_RC) equal to a packet the gate had just
    /// passed, and read-backs equal to none.
    pub rc_readback_matched: u64,
    pub rc_readback_unmatched: u64,
}

dualcam_runtime::ports! {
    /// The firmware bridge's ports.
    pub struct FcPorts(a: FcArgs) {
        inputs FcInput {
            /// The plant's truth: the firmware's sensors.
            Truth => truth: PlantState = names::PLANT, Qos::STREAM;
        }
        outputs {
            /// Rotor forces from the firmware's motor outputs, to the plant.
            actuation: Actuation = names::ACTUATION, Qos::STREAM;
            /// The firmware as read back.
            status: FcStatus = names::FC_STATUS, Qos::LATEST;
        }
    }
}

/// Where ARM and FAILSAFE sit in MSP_STATUS_EX's mode bits.
#[derive(Debug, Clone, Copy)]
struct Boxes {
    arm: usize,
    failsafe: Option<usize>,
}

/// The process's state.
pub struct FcService {
    sitl: Sitl,
    gate: crate::rc::Gate,
    /// Read-backs from the MSP thread (the firmware answers MSP at its serial task's pace,
    /// tens of milliseconds: never inside the loop that carries the truth).
    readings: std::sync::mpsc::Receiver<anyhow::Result<FcStatus>>,
    state_tx: UdpSocket,
    motors_rx: UdpSocket,
    motors: Motors,
    accel: Accelerometer,
    g: f64,
    outputs: [f64; 4],
    last_sim_s: Option<f64>,
    last_position: [f64; 3],
    tick: Duration,
    started_ns: u64,
    status: FcStatus,
    last_tick_ns: u64,
    s: FcSummary,
}

/// Box permanent ids (Betaflight's msp_box.c).
const BOX_ARM: u8 = 0;
const BOX_FAILSAFE: u8 = 27;

impl Service for FcService {
    const BINARY: &'static str = "dualcam-fc";
    const ABOUT: &'static str = "The flight controller's firmware in the loop: Betaflight SITL between the transmitter and the plant";
    type Ports = FcPorts;
    type Summary = FcSummary;

    fn spec(_: &FcArgs) -> ActorSpec {
        ActorSpec::new("fc", "fc")
    }

    fn start(a: &FcArgs) -> anyhow::Result<Self> {
        // the motor port first: a second bridge (or a stray SITL user) is refused here
        let motors_rx = UdpSocket::bind(("127.0.0.1", sitl::PORT_MOTORS)).with_context(|| {
            format!(
                "binding UDP 127.0.0.1:{} for the firmware's motor outputs (is another \
                 dualcam-fc or simulator running?)",
                sitl::PORT_MOTORS
            )
        })?;
        motors_rx.set_nonblocking(true)?;
        if std::net::TcpStream::connect(("127.0.0.1", sitl::PORT_UART1)).is_ok() {
            bail!(
                "TCP 127.0.0.1:{} already answers: another Betaflight SITL is running; stop it",
                sitl::PORT_UART1
            );
        }
        let gate = crate::rc::Gate::start(a.rc_listen, ([127, 0, 0, 1], sitl::PORT_RC).into())?;
        let (mut sitl, mut port, _) = start_answering(a)?;
        port.enter_cli()?;
        let lines = crate::setup::lines(&a.rig.get().vehicle);
        for line in &lines {
            port.cli(line)?;
        }
        for line in &lines {
            let out = port.cli(&crate::setup::readback_command(line))?;
            crate::setup::verify(line, &out)?;
        }
        port.save()?;
        if !sitl.wait_exit(Duration::from_secs(5)) {
            bail!("the firmware did not reboot after saving its configuration");
        }
        drop(port);
        let (sitl, mut port, api) = start_booted(a)?;
        let firmware = match api.as_slice() {
            [_, major, minor, ..] => format!("Betaflight SITL, MSP API {major}.{minor}"),
            _ => "Betaflight SITL".into(),
        };
        let ids = port.request(MSP_BOXIDS, &[], Duration::from_secs(1))?;
        let boxes = Boxes {
            arm: ids
                .iter()
                .position(|&b| b == BOX_ARM)
                .context("the firmware lists no ARM mode")?,
            failsafe: ids.iter().position(|&b| b == BOX_FAILSAFE),
        };
        // its boot is over (its receiver set up, its clock running): RC may reach it now
        gate.open();
        tracing::info!(%firmware, pid = sitl.pid(), log = %sitl.log.display(), "firmware configured and started");
        let (tx, readings) = std::sync::mpsc::sync_channel(4);
        let every = Duration::from_secs_f64(1.0 / a.status_hz);
        let g = gate.clone();
        std::thread::Builder::new()
            .name("fc-msp".into())
            .spawn(move || read_back_loop(port, boxes, every, &g, tx))?;
        let state_tx = UdpSocket::bind(("127.0.0.1", 0))?;
        state_tx.connect(("127.0.0.1", sitl::PORT_STATE))?;
        let vehicle = a.rig.get().vehicle;
        let now = now_ns();
        Ok(Self {
            sitl,
            gate,
            readings,
            state_tx,
            motors_rx,
            motors: Motors::new(vehicle.fmax, a.motor_lag_ms * 1e-3),
            accel: Accelerometer::default(),
            g: vehicle.g,
            outputs: [0.0; 4],
            last_sim_s: None,
            last_position: [0.0; 3],
            tick: Duration::from_secs_f64(1.0 / a.status_hz),
            started_ns: now,
            status: FcStatus::default(),
            last_tick_ns: now,
            s: FcSummary {
                firmware,
                ..FcSummary::default()
            },
        })
    }

    fn tick(&self) -> Option<Duration> {
        Some(self.tick)
    }

    fn handle(
        &mut self,
        event: Event<FcInput>,
        ports: &FcPorts,
        ctx: &mut LoopCtx,
    ) -> anyhow::Result<Flow> {
        match event {
            Event::Input(FcInput::Truth) => {
                let mut last = None;
                ports.truth.drain(|t| last = Some(*t));
                if let Some(t) = last {
                    self.on_truth(&t, ports, ctx)?;
                }
            }
            Event::Tick => self.on_tick(ports)?,
            Event::Missed(_) => {}
        }
        Ok(Flow::Continue)
    }

    fn finish(mut self, _: Exit, _: &FcPorts, _: &LoopCtx) -> anyhow::Result<FcSummary> {
        use std::sync::atomic::Ordering::Relaxed;
        let c = &self.gate.counts;
        self.s.rc_forwarded = c.forwarded.load(Relaxed);
        self.s.rc_held_back = c.held_back.load(Relaxed);
        self.s.rc_malformed = c.malformed.load(Relaxed);
        self.s.rc_losses = c.losses.load(Relaxed);
        self.s.rc_failsafe_packets = c.failsafe_packets.load(Relaxed);
        self.s.rc_readback_matched = c.readback_matched.load(Relaxed);
        self.s.rc_readback_unmatched = c.readback_unmatched.load(Relaxed);
        Ok(self.s)
    }
}

/// MSP_BOXIDS: the permanent ids of the active modes, in MSP_STATUS's bit order.
const MSP_BOXIDS: u16 = 119;

impl FcService {
    fn on_truth(
        &mut self,
        t: &PlantState,
        ports: &FcPorts,
        ctx: &mut LoopCtx,
    ) -> anyhow::Result<()> {
        let mut buf = [0u8; 64];
        while let Ok(n) = self.motors_rx.recv(&mut buf) {
            if let Some(m) = sitl::motor_outputs(&buf[..n]) {
                self.outputs = m;
                self.s.motor_packets += 1;
            }
        }
        let sim_s = t.sim_time_ns as f64 * 1e-9;
        self.last_position = t.position;
        let [yaw, pitch, roll] = t.yaw_pitch_roll;
        let r = rotation(yaw, pitch, roll);
        let v = Vector3::from(t.velocity);
        let state = VehicleState {
            time_s: sitl::stamp(self.s.states_sent),
            position: Vector3::from(t.position),
            velocity: v,
            rotation: r,
            body_rates: Vector3::from(t.body_rates),
            specific_force: self.accel.read(sim_s, v, &r, self.g),
        };
        if self.state_tx.send(&sitl::fdm_packet(&state)).is_ok() {
            self.s.states_sent += 1;
        }
        // the SITL sends 0 to every motor while disarmed
        let armed = self.outputs.iter().any(|&m| m > 0.0);
        let dt = match self.last_sim_s {
            Some(t0) if sim_s > t0 => sim_s - t0,
            _ => 0.0,
        };
        self.last_sim_s = Some(sim_s);
        let forces = if armed {
            self.motors.step(&self.outputs, dt)
        } else {
            self.motors.stop();
            [0.0; 4]
        };
        let mut trace = Trace::new(0, 0);
        trace.transmitted_ns = now_ns();
        ports.actuation.send_copy(Actuation {
            trace,
            generation: 0,
            armed: u8::from(armed),
            phase: 0,
            u: [0.0; 4],
            forces,
        })?;
        ctx.produced += 1;
        Ok(())
    }

    fn on_tick(&mut self, ports: &FcPorts) -> anyhow::Result<()> {
        if let Some(status) = self.sitl.exited() {
            bail!(
                "the firmware exited ({status}); its log is {}",
                self.sitl.log.display()
            );
        }
        let now = now_ns();
        let dt = (now - self.last_tick_ns) as f64 * 1e-9;
        self.last_tick_ns = now;
        let was = self.status;
        while let Ok(r) = self.readings.try_recv() {
            match r {
                Ok(st) => {
                    self.status = st;
                    self.s.status_replies += 1;
                }
                Err(e) => {
                    self.s.status_timeouts += 1;
                    self.status.link_up = 0;
                    tracing::warn!("reading the firmware back: {e:#}");
                }
            }
        }
        let st = &mut self.status;
        st.motors = self.outputs;
        st.stamp_ns = now;
        st.replies = self.s.status_replies;
        if st.armed == 1 {
            self.s.armed_s += dt;
        }
        if st.armed == 1 && was.armed == 0 {
            self.s.arms += 1;
            tracing::info!("the firmware armed");
        }
        if st.failsafe == 1 && was.failsafe == 0 {
            self.s.failsafe_entries += 1;
            tracing::warn!("the firmware entered its failsafe");
        }
        if st.arming_disable_flags != was.arming_disable_flags || st.link_up != was.link_up {
            tracing::info!(
                flags = %arming_flags(st.arming_disable_flags),
                rc = ?&st.rc[..usize::from(st.rc_count)],
                "the firmware's arming-disable flags"
            );
        }
        self.s.last_arming_disable_flags = st.arming_disable_flags;
        // ready: nothing but the arm switch (or being armed) keeps it from arming
        const ARM_SWITCH: u32 = 1 << 28;
        if self.s.ready_after_s.is_none()
            && st.link_up == 1
            && st.arming_disable_flags & !ARM_SWITCH == 0
        {
            let s = (now - self.started_ns) as f64 * 1e-9;
            self.s.ready_after_s = Some(s);
            tracing::info!(after_s = s, "the firmware is ready to arm");
        }
        tracing::debug!(
            position = ?self.last_position,
            outputs = ?self.outputs,
            attitude = ?st.attitude,
            rc = ?&st.rc[..4],
            "firmware"
        );
        ports.status.send_copy(*st)?;
        Ok(())
    }
}

/// Betaflight's BOOTGRACE arming-disable flag: set at the end of its init, cleared by its
/// arming task once its clock passes 5 s.
const BOOTGRACE: u32 = 1 << 9;

/// How long a started firmware may keep BOOTGRACE before it counts as stuck.
const BOOT_TIMEOUT: Duration = Duration::from_secs(12);

/// Starts of a firmware whose clock stands still before its set-up fails.
const BOOT_STARTS: u32 = 5;

/// Starts the SITL until it answers MSP on UART1 (its API version), three starts at most.
/// Seen on a cold machine: a SITL that bound its port and never accepted a connection (its
/// log ends at `unusedPinsInit`; no `New connection on UART1` in 20 s); a second start
/// answers.
fn start_answering(a: &FcArgs) -> anyhow::Result<(Sitl, Port, Vec<u8>)> {
    let mut attempt = 1;
    loop {
        let sitl = Sitl::start(&a.sitl, &a.workdir)?;
        let answered = Port::connect(sitl::PORT_UART1, Duration::from_secs(5)).and_then(|mut p| {
            let api = p.wait_answering(Duration::from_secs(10))?;
            Ok((p, api))
        });
        match answered {
            Ok((port, api)) => return Ok((sitl, port, api)),
            Err(e) if attempt < 3 => {
                tracing::warn!(attempt, "{e:#}; starting the firmware again");
                drop(sitl);
                attempt += 1;
            }
            Err(e) => {
                return Err(e.context(format!(
                    "the firmware never answered in three starts; its log is {}",
                    sitl.log.display()
                )));
            }
        }
    }
}

/// Starts the configured firmware and waits until its boot is over (BOOTGRACE cleared: its
/// init is done and its clock and tasks run). Now and then a SITL comes up with its clock
/// standing still (its tasks never run, BOOTGRACE stays, MSP still answers; seen twice in a
/// row on an idle machine); such a one is killed and started again, [`BOOT_STARTS`] starts in
/// all. Returns it, its port and its MSP_API_VERSION.
fn start_booted(a: &FcArgs) -> anyhow::Result<(Sitl, Port, Vec<u8>)> {
    let mut attempt = 1;
    loop {
        let (sitl, mut port, api) = start_answering(a)?;
        let t0 = std::time::Instant::now();
        let mut flags = BOOTGRACE;
        while flags & BOOTGRACE != 0 && t0.elapsed() < BOOT_TIMEOUT {
            std::thread::sleep(Duration::from_millis(100));
            let ex = port.request(dualcam_msp::MSP_STATUS_EX, &[], Duration::from_millis(500))?;
            flags = parse_status_ex(&ex)
                .context("a short MSP_STATUS_EX reply")?
                .1;
        }
        if flags & BOOTGRACE == 0 {
            return Ok((sitl, port, api));
        }
        if attempt == BOOT_STARTS {
            bail!(
                "the firmware's boot never ended in {BOOT_STARTS} starts (still {} after {BOOT_TIMEOUT:?}); \
                 its log is {}",
                arming_flags(flags),
                sitl.log.display()
            );
        }
        tracing::warn!(
            attempt,
            flags = %arming_flags(flags),
            "the firmware's clock stands still ({BOOT_TIMEOUT:?} after its start): starting it again"
        );
        drop(port);
        drop(sitl);
        attempt += 1;
    }
}

/// The MSP thread: reads the firmware back every `every` until the service is gone.
fn read_back_loop(
    mut port: Port,
    boxes: Boxes,
    every: Duration,
    gate: &crate::rc::Gate,
    tx: std::sync::mpsc::SyncSender<anyhow::Result<FcStatus>>,
) {
    loop {
        let t0 = std::time::Instant::now();
        let r = read_back(&mut port, boxes, Duration::from_millis(500));
        // in its failsafe (or with the failsafe switch on, or the link lost) the firmware
        // reads its failsafe values, not ours
        const NOT_OURS: u32 = (1 << 2) | (1 << 4);
        if let Ok(st) = &r
            && st.failsafe == 0
            && st.arming_disable_flags & NOT_OURS == 0
        {
            gate.check_readback(&st.rc[..usize::from(st.rc_count)]);
        }
        if matches!(
            tx.try_send(r),
            Err(std::sync::mpsc::TrySendError::Disconnected(_))
        ) {
            return;
        }
        std::thread::sleep(every.saturating_sub(t0.elapsed()));
    }
}

/// `fc/status`'s `source` for a read-back over MSP.
pub const SOURCE_MSP: u8 = 1;

/// One read-back: status, the RC channels the firmware reads, its attitude.
fn read_back(port: &mut Port, boxes: Boxes, timeout: Duration) -> anyhow::Result<FcStatus> {
    // the channels first: a read-back of the channels that the firmware's failsafe already
    // replaced then always comes with a status that says failsafe
    let rc = port.request(dualcam_msp::MSP_RC, &[], timeout)?;
    let ex = port.request(dualcam_msp::MSP_STATUS_EX, &[], timeout)?;
    let (modes, flags) = parse_status_ex(&ex).context("a short MSP_STATUS_EX reply")?;
    let att = port.request(dualcam_msp::MSP_ATTITUDE, &[], timeout)?;
    let mut st = FcStatus {
        link_up: 1,
        armed: u8::from(modes >> boxes.arm & 1 == 1),
        failsafe: u8::from(boxes.failsafe.is_some_and(|b| modes >> b & 1 == 1)),
        arming_disable_flags: flags,
        source: SOURCE_MSP,
        battery_v: f64::NAN,
        battery_remaining: -1,
        ..FcStatus::default()
    };
    for (i, c) in rc.chunks_exact(2).take(16).enumerate() {
        st.rc[i] = u16::from_le_bytes([c[0], c[1]]);
        st.rc_count = i as u8 + 1;
    }
    if let [r0, r1, p0, p1, y0, y1, ..] = att[..] {
        let deci = |a, b| f64::from(i16::from_le_bytes([a, b])) * 0.1;
        st.attitude = [
            deci(r0, r1).to_radians(),
            deci(p0, p1).to_radians(),
            (deci(y0, y1) * 10.0).to_radians(),
        ];
    }
    Ok(st)
}

/// Betaflight 4.6's names of its arming-disable flags, bit 0 first (`fc/runtime_config.c`).
const ARMING_FLAG_NAMES: [&str; 29] = [
    "NOGYRO",
    "FAILSAFE",
    "RXLOSS",
    "NOT_DISARMED",
    "BOXFAILSAFE",
    "RUNAWAY",
    "CRASH",
    "THROTTLE",
    "ANGLE",
    "BOOTGRACE",
    "NOPREARM",
    "LOAD",
    "CALIB",
    "CLI",
    "CMS",
    "BST",
    "MSP",
    "PARALYZE",
    "GPS",
    "RESCUE_SW",
    "DSHOT_TELEM",
    "REBOOT_REQD",
    "DSHOT_BBANG",
    "NO_ACC_CAL",
    "MOTOR_PROTO",
    "FLIP_SWITCH",
    "ALT_HOLD_SW",
    "POS_HOLD_SW",
    "ARM_SWITCH",
];

/// The arming-disable flags by name, as the firmware's CLI `status` shows them ("none" for 0).
pub fn arming_flags(flags: u32) -> String {
    if flags == 0 {
        return "none".into();
    }
    (0..32)
        .filter(|b| flags >> b & 1 == 1)
        .map(|b| {
            ARMING_FLAG_NAMES
                .get(b)
                .map_or_else(|| format!("bit{b}"), |n| (*n).to_string())
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// The mode bits (first 32) and the arming-disable flags of an MSP_STATUS_EX reply.
pub fn parse_status_ex(p: &[u8]) -> Option<(u32, u32)> {
    let modes = u32::from_le_bytes(p.get(6..10)?.try_into().ok()?);
    let extra = *p.get(15)? as usize;
    let at = 16 + extra + 1;
    let flags = u32::from_le_bytes(p.get(at..at + 4)?.try_into().ok()?);
    Some((modes, flags))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_ex_as_betaflight_4_6_sends_it() {
        // read from the SITL: armed, in angle mode, no arming-disable flag; then disarmed
        // and calibrating with the boot grace time
        let armed = hex("750000002300030000000000000400001d0000000000000004");
        assert_eq!(parse_status_ex(&armed), Some((3, 0)));
        let boot = hex("6d0000002300020000000000000400001d0012000000000004");
        assert_eq!(parse_status_ex(&boot), Some((2, (1 << 12) | (1 << 9))));
        assert_eq!(parse_status_ex(&boot[..18]), None);
    }

    #[test]
    fn arming_flags_are_named_as_the_firmware_names_them() {
        assert_eq!(arming_flags(0), "none");
        assert_eq!(arming_flags(4), "RXLOSS");
        assert_eq!(arming_flags((1 << 12) | (1 << 9)), "BOOTGRACE CALIB");
        assert_eq!(arming_flags((1 << 28) | (1 << 30)), "ARM_SWITCH bit30");
    }

    fn hex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }
}
