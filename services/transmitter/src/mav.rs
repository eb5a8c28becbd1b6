//! MAVLink out, and the flight controller's messages read back, with the `mavlink` crate
//! (the common dialect, MAVLink 2).
//!
//! Two outputs, for the two autopilot families a companion computer commands:
//!
//! - `mavlink-rc` (ArduPilot): `RC_CHANNELS_OVERRIDE`, the channel map's values, as a radio's
//!   would be. ArduPilot takes overrides only from its ground station's system id
//!   (`SYSID_MYGCS`, default 255, our default `system-id`); an override lapses after
//!   `RC_OVERRIDE_TIME` (default 3 s) without one, and its GCS failsafe (`FS_GCS_ENABLE`)
//!   acts on the loss of our heartbeat.
//! - `mavlink-attitude` (PX4 offboard): `SET_ATTITUDE_TARGET`, the controller's attitude
//!   set-point as a quaternion from local NED to body FRD, its yaw rate, and the collective
//!   thrust normalised 0..1 (`hover-thrust` at u1 = g, linear in u1, as PX4's
//!   `MPC_THR_HOVER`). PX4 leaves offboard after `COM_OF_LOSS_T` (default 1 s) without
//!   set-points and flies its `COM_OBL_RC_ACT` failsafe.
//!
//! Both send a `HEARTBEAT` once a second (an onboard controller, `MAV_AUTOPILOT_INVALID`)
//! and arm or disarm with `MAV_CMD_COMPONENT_ARM_DISARM` on each change of the arm switch
//! (edge-triggered, as a radio's switch: repeated once a second until the autopilot's
//! heartbeat shows the new state, at most [`ARM_TRIES`] times; a vehicle that disarmed
//! itself is never re-armed behind the user's back).
//!
//! Read back, by a thread per output ([`spawn_reader`]): the autopilot's `HEARTBEAT` (armed,
//! system state, autopilot, custom mode), `ATTITUDE`, `SYS_STATUS` (battery) and
//! `RC_CHANNELS` (what it reads), into a [`Peer`] that becomes `fc/status`.
//!
//! Frames: our W is z up, B is x forward, y left, z up. A set-point's roll and pitch (eq. 1,
//! Z-Y-X) become NED/FRD angles by the half turn about x (roll kept, pitch and yaw negated);
//! its heading is the autopilot's own, as it reports it (`ATTITUDE.yaw`), so that the yaw
//! reference of the two frames never matters: we steer heading by the yaw rate alone.

use std::io::Read;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use ::mavlink::dialects::common::{
    ATTITUDE_DATA, AttitudeTargetTypemask, COMMAND_LONG_DATA, HEARTBEAT_DATA, MavAutopilot, MavCmd,
    MavMessage, MavModeFlag, MavState, MavType, RC_CHANNELS_OVERRIDE_DATA,
    SET_ATTITUDE_TARGET_DATA,
};
use ::mavlink::{MavHeader, MavlinkReader, MavlinkVersion};
use dualcam_ipc::FcStatus;

use crate::arming::{Arm, FcView};

/// `MAV_CMD_COMPONENT_ARM_DISARM` is sent at most this many times per change of the switch.
pub const ARM_TRIES: u32 = 3;
const SECOND_NS: u64 = 1_000_000_000;
/// The autopilot's link is up while its heartbeats come at least this often.
pub const PEER_TIMEOUT_NS: u64 = 3 * SECOND_NS;
/// `fc/status`'s `source` for a read-back over MAVLink.
pub const SOURCE_MAVLINK: u8 = 2;

/// Which message carries the set-points.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// `RC_CHANNELS_OVERRIDE` (ArduPilot).
    RcOverride,
    /// `SET_ATTITUDE_TARGET` (PX4 offboard).
    AttitudeTarget,
}

/// The ids and the thrust scale of a MAVLink output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MavConfig {
    /// Our system and component id (ArduPilot: its `SYSID_MYGCS`).
    pub system_id: u8,
    pub component_id: u8,
    /// The autopilot addressed; 0 until its heartbeat names it.
    pub target_system: u8,
    pub target_component: u8,
    /// `mavlink-attitude`: the normalised thrust that hovers (u1 = g).
    pub hover_thrust: f64,
}

impl Default for MavConfig {
    fn default() -> Self {
        Self {
            system_id: 255,
            component_id: 190,
            target_system: 1,
            target_component: 1,
            hover_thrust: 0.5,
        }
    }
}

/// What one frame carries, already through the arbiter and the arm sequence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint<'a> {
    /// The channel map's values (µs), for `RC_CHANNELS_OVERRIDE`.
    pub channels: &'a [u16],
    /// The arm switch: the commands fly only at [`Arm::On`].
    pub arm: Arm,
    /// Thrust as u1 (m/s²), roll and pitch (rad, eq. 1), yaw rate (rad/s, about our z up).
    pub u1: f64,
    pub roll: f64,
    pub pitch: f64,
    pub yaw_rate: f64,
    /// g, for the thrust scale.
    pub g: f64,
}

/// The arm command's policy: one per change of the switch, repeated until the autopilot
/// shows the new state. No I/O; the clock is the caller's.
#[derive(Debug, Clone, Default)]
pub struct ArmCommander {
    wanted: Option<bool>,
    tries: u32,
    last_ns: u64,
    /// Arm and disarm commands sent.
    pub sent: u64,
}

impl ArmCommander {
    /// Whether to send `MAV_CMD_COMPONENT_ARM_DISARM` now, and with which value: `want` is
    /// the switch (on while arming or armed), `peer_armed` the autopilot's last heartbeat
    /// (`None`: none yet).
    pub fn due(&mut self, want: bool, peer_armed: Option<bool>, now_ns: u64) -> Option<bool> {
        if self.wanted != Some(want) {
            // the switch moved: a fresh series (but no disarm for a vehicle never armed)
            let first = self.wanted.is_none();
            self.wanted = Some(want);
            self.tries = 0;
            if first && !want {
                self.tries = ARM_TRIES;
            }
        }
        if peer_armed == Some(want) {
            // done: the series ends here (a later change of the vehicle's own is its own)
            self.tries = ARM_TRIES;
            return None;
        }
        if self.tries >= ARM_TRIES {
            return None;
        }
        if self.tries > 0 && now_ns.saturating_sub(self.last_ns) < SECOND_NS {
            return None;
        }
        self.tries += 1;
        self.last_ns = now_ns;
        self.sent += 1;
        Some(want)
    }
}

/// The encoder of one output: sequence numbers, the heartbeat's schedule, the arm command.
#[derive(Debug, Clone)]
pub struct Encoder {
    kind: Kind,
    cfg: MavConfig,
    seq: u8,
    next_heartbeat_ns: u64,
    started_ns: u64,
    pub arm: ArmCommander,
    /// Messages written, by kind.
    pub heartbeats: u64,
    pub setpoints: u64,
}

impl Encoder {
    pub fn new(kind: Kind, cfg: MavConfig, now_ns: u64) -> Self {
        Self {
            kind,
            cfg,
            seq: 0,
            next_heartbeat_ns: now_ns,
            started_ns: now_ns,
            arm: ArmCommander::default(),
            heartbeats: 0,
            setpoints: 0,
        }
    }

    fn push(&mut self, msg: &MavMessage, out: &mut Vec<u8>) {
        let header = MavHeader {
            system_id: u32::from(self.cfg.system_id),
            component_id: self.cfg.component_id,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        // a Vec never refuses a write
        let _ = ::mavlink::write_versioned_msg(out, MavlinkVersion::V2, header, msg);
    }

    /// The heartbeat alone into `out` (cleared first) when it is due; false when not.
    pub fn heartbeat_due(&mut self, now_ns: u64, out: &mut Vec<u8>) -> bool {
        out.clear();
        if now_ns < self.next_heartbeat_ns {
            return false;
        }
        self.next_heartbeat_ns = now_ns + SECOND_NS;
        self.heartbeats += 1;
        self.push(&heartbeat(), out);
        true
    }

    /// One frame into `out` (cleared first): the heartbeat when due, the arm command when
    /// due, then the set-point. `peer` is the autopilot as read back: its ids address the
    /// messages once it has named itself, its heading completes the attitude set-point.
    pub fn frame(&mut self, sp: &Setpoint, peer: &Peer, now_ns: u64, out: &mut Vec<u8>) {
        out.clear();
        let (ts, tc) = match peer.ids {
            Some((s, c)) if self.cfg.target_system == 0 => (s, c),
            _ => (self.cfg.target_system, self.cfg.target_component),
        };
        if now_ns >= self.next_heartbeat_ns {
            self.next_heartbeat_ns = now_ns + SECOND_NS;
            self.heartbeats += 1;
            self.push(&heartbeat(), out);
        }
        let peer_armed = peer.heartbeat_ns.map(|_| peer.armed);
        if let Some(arm) = self.arm.due(sp.arm != Arm::Off, peer_armed, now_ns) {
            self.push(&arm_command(arm, ts, tc), out);
        }
        let boot_ms = (now_ns.saturating_sub(self.started_ns) / 1_000_000) as u32;
        let msg = match self.kind {
            Kind::RcOverride => rc_override(sp.channels, ts, tc),
            Kind::AttitudeTarget => {
                attitude_target(sp, peer.attitude[2], self.cfg, ts, tc, boot_ms)
            }
        };
        self.setpoints += 1;
        self.push(&msg, out);
    }
}

/// Our heartbeat: an onboard controller, no autopilot of its own.
pub fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// `MAV_CMD_COMPONENT_ARM_DISARM`, param1 1 to arm, 0 to disarm (never forced).
pub fn arm_command(arm: bool, target_system: u8, target_component: u8) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: if arm { 1.0 } else { 0.0 },
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        target_system,
        target_component,
        ..Default::default()
    })
}

/// `RC_CHANNELS_OVERRIDE` of `channels` (µs, at most 18): the channels beyond the map are
/// released to the radio (0 for 1–8) or ignored (0 for 9–18), as the message defines.
pub fn rc_override(channels: &[u16], target_system: u8, target_component: u8) -> MavMessage {
    let c = |i: usize| channels.get(i).copied().unwrap_or(0);
    MavMessage::RC_CHANNELS_OVERRIDE(RC_CHANNELS_OVERRIDE_DATA {
        target_system,
        target_component,
        chan1_raw: c(0),
        chan2_raw: c(1),
        chan3_raw: c(2),
        chan4_raw: c(3),
        chan5_raw: c(4),
        chan6_raw: c(5),
        chan7_raw: c(6),
        chan8_raw: c(7),
        chan9_raw: c(8),
        chan10_raw: c(9),
        chan11_raw: c(10),
        chan12_raw: c(11),
        chan13_raw: c(12),
        chan14_raw: c(13),
        chan15_raw: c(14),
        chan16_raw: c(15),
        chan17_raw: c(16),
        chan18_raw: c(17),
    })
}

/// The quaternion (w, x, y, z) of NED → FRD for a Z-Y-X attitude in NED.
pub fn ned_quaternion(roll: f64, pitch: f64, yaw: f64) -> [f32; 4] {
    let (sr, cr) = (roll / 2.0).sin_cos();
    let (sp, cp) = (pitch / 2.0).sin_cos();
    let (sy, cy) = (yaw / 2.0).sin_cos();
    [
        (cr * cp * cy + sr * sp * sy) as f32,
        (sr * cp * cy - cr * sp * sy) as f32,
        (cr * sp * cy + sr * cp * sy) as f32,
        (cr * cp * sy - sr * sp * cy) as f32,
    ]
}

/// `SET_ATTITUDE_TARGET` of a set-point: roll as it is, pitch negated (our pitch is about y
/// left, positive nose down; NED's about y right, positive nose up), the heading the
/// autopilot reports (`heading`, its NED yaw), the yaw rate negated (about z down), the
/// roll and pitch rates ignored, the thrust normalised. Not armed on: level, zero thrust.
pub fn attitude_target(
    sp: &Setpoint,
    heading: f64,
    cfg: MavConfig,
    target_system: u8,
    target_component: u8,
    time_boot_ms: u32,
) -> MavMessage {
    let flying = sp.arm == Arm::On;
    let finite = |v: f64| if v.is_finite() { v } else { 0.0 };
    let (roll, pitch, rate, thrust) = if flying {
        (
            finite(sp.roll),
            -finite(sp.pitch),
            -finite(sp.yaw_rate),
            (cfg.hover_thrust * finite(sp.u1) / sp.g).clamp(0.0, 1.0),
        )
    } else {
        (0.0, 0.0, 0.0, 0.0)
    };
    MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        time_boot_ms,
        target_system,
        target_component,
        type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
        q: ned_quaternion(roll, pitch, finite(heading)),
        body_roll_rate: 0.0,
        body_pitch_rate: 0.0,
        body_yaw_rate: rate as f32,
        thrust: thrust as f32,
        thrust_body: [0.0; 3],
    })
}

/// The autopilot as read back.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Peer {
    /// Its system and component id, from its first heartbeat.
    pub ids: Option<(u8, u8)>,
    /// CLOCK_MONOTONIC of its last heartbeat.
    pub heartbeat_ns: Option<u64>,
    pub armed: bool,
    pub system_status: u8,
    pub autopilot: u8,
    pub vehicle_type: u8,
    pub custom_mode: u32,
    /// Roll, pitch, yaw (rad, its NED).
    pub attitude: [f64; 3],
    /// Battery volts (NaN: not sent), remaining percent (−1: not sent).
    pub battery_v: f64,
    pub battery_remaining: i8,
    /// The channels it reads (µs) and how many.
    pub rc: [u16; 16],
    pub rc_count: u8,
    /// Messages read, heartbeats among them, and bytes that were no valid message.
    pub messages: u64,
    pub heartbeats: u64,
    pub errors: u64,
}

impl Peer {
    pub fn new() -> Self {
        Self {
            battery_v: f64::NAN,
            battery_remaining: -1,
            ..Default::default()
        }
    }

    /// Takes one message from `header`'s sender at `now_ns`. Heartbeats of anything but an
    /// autopilot (another ground station, a camera) are counted and otherwise ignored.
    pub fn on_message(&mut self, header: &MavHeader, msg: &MavMessage, now_ns: u64) {
        self.messages += 1;
        match msg {
            MavMessage::HEARTBEAT(h) => {
                if h.autopilot == MavAutopilot::MAV_AUTOPILOT_INVALID {
                    return;
                }
                self.heartbeats += 1;
                self.heartbeat_ns = Some(now_ns);
                self.ids
                    .get_or_insert((header.system_id as u8, header.component_id));
                self.armed = h
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                self.system_status = h.system_status as u8;
                self.autopilot = h.autopilot as u8;
                self.vehicle_type = h.mavtype as u8;
                self.custom_mode = h.custom_mode;
            }
            MavMessage::ATTITUDE(ATTITUDE_DATA {
                roll, pitch, yaw, ..
            }) => {
                self.attitude = [f64::from(*roll), f64::from(*pitch), f64::from(*yaw)];
            }
            MavMessage::SYS_STATUS(s) => {
                self.battery_v = if s.voltage_battery == u16::MAX {
                    f64::NAN
                } else {
                    f64::from(s.voltage_battery) / 1000.0
                };
                self.battery_remaining = s.battery_remaining;
            }
            MavMessage::RC_CHANNELS(r) => {
                let all = [
                    r.chan1_raw,
                    r.chan2_raw,
                    r.chan3_raw,
                    r.chan4_raw,
                    r.chan5_raw,
                    r.chan6_raw,
                    r.chan7_raw,
                    r.chan8_raw,
                    r.chan9_raw,
                    r.chan10_raw,
                    r.chan11_raw,
                    r.chan12_raw,
                    r.chan13_raw,
                    r.chan14_raw,
                    r.chan15_raw,
                    r.chan16_raw,
                ];
                self.rc = all;
                self.rc_count = r.chancount.min(16);
            }
            _ => {}
        }
    }

    /// Its heartbeats come.
    pub fn link_up(&self, now_ns: u64) -> bool {
        self.heartbeat_ns
            .is_some_and(|t| now_ns.saturating_sub(t) <= PEER_TIMEOUT_NS)
    }

    /// Ready to arm: its state is standby (booted, calibrated, disarmed).
    pub fn ready(&self) -> bool {
        self.system_status == MavState::MAV_STATE_STANDBY as u8
    }

    /// The arm sequence's view (the flags: 0 when ready, else a marker bit that keeps it
    /// waiting), or None before the first heartbeat.
    pub fn view(&self, now_ns: u64) -> Option<FcView> {
        let stamp_ns = self.heartbeat_ns?;
        Some(FcView {
            stamp_ns,
            link_up: self.link_up(now_ns),
            armed: self.armed,
            flags: if self.ready() || self.armed { 0 } else { 1 },
        })
    }

    /// As `fc/status`.
    pub fn fc_status(&self, now_ns: u64) -> FcStatus {
        FcStatus {
            stamp_ns: self.heartbeat_ns.unwrap_or(0),
            link_up: u8::from(self.link_up(now_ns)),
            armed: u8::from(self.armed),
            // a state of critical or emergency: the autopilot's own failsafe
            failsafe: u8::from(
                self.system_status == MavState::MAV_STATE_CRITICAL as u8
                    || self.system_status == MavState::MAV_STATE_EMERGENCY as u8,
            ),
            rc: self.rc,
            rc_count: self.rc_count,
            attitude: self.attitude,
            replies: self.messages,
            source: SOURCE_MAVLINK,
            system_status: self.system_status,
            autopilot: self.autopilot,
            vehicle_type: self.vehicle_type,
            custom_mode: self.custom_mode,
            battery_v: self.battery_v,
            battery_remaining: self.battery_remaining,
            ..FcStatus::default()
        }
    }
}

/// `MAV_STATE`'s name for a value read back.
pub fn state_name(v: u8) -> String {
    <MavState as num_traits::FromPrimitive>::from_u8(v)
        .map(|s| format!("{s:?}").trim_start_matches("MAV_STATE_").to_owned())
        .unwrap_or_else(|| format!("unknown ({v})"))
}

/// `MAV_AUTOPILOT`'s name for a value read back.
pub fn autopilot_name(v: u8) -> String {
    <MavAutopilot as num_traits::FromPrimitive>::from_u8(v)
        .map(|s| {
            format!("{s:?}")
                .trim_start_matches("MAV_AUTOPILOT_")
                .to_owned()
        })
        .unwrap_or_else(|| format!("unknown ({v})"))
}

/// A UDP socket read as a byte stream: one datagram at a time, served whole.
struct UdpStream {
    socket: std::net::UdpSocket,
    buf: Vec<u8>,
    at: usize,
}

impl Read for UdpStream {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        if self.at >= self.buf.len() {
            self.buf.resize(65_536, 0);
            let n = self.socket.recv(&mut self.buf)?;
            self.buf.truncate(n);
            self.at = 0;
        }
        let n = out.len().min(self.buf.len() - self.at);
        out[..n].copy_from_slice(&self.buf[self.at..self.at + n]);
        self.at += n;
        Ok(n)
    }
}

/// A readable clone of a link's device.
pub enum Source {
    Serial(Box<dyn serialport::SerialPort>),
    Udp(std::net::UdpSocket),
}

/// The reading thread of one output, and its peer.
pub struct Reader {
    pub peer: Arc<Mutex<Peer>>,
    stop: Arc<AtomicBool>,
    done: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Reader {
    /// The thread ended (its device failed): the link's next reconnection gives a new one.
    pub fn finished(&self) -> bool {
        self.done.load(Ordering::Relaxed)
    }
}

impl Drop for Reader {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Reads MAVLink from `source` into `peer` until stopped or the device fails. Malformed
/// bytes are counted, never fatal; a read timeout lets the thread see its stop flag.
pub fn spawn_reader(source: Source, peer: Arc<Mutex<Peer>>) -> std::io::Result<Reader> {
    let stop = Arc::new(AtomicBool::new(false));
    let done = Arc::new(AtomicBool::new(false));
    let stream: Box<dyn Read + Send> = match source {
        Source::Serial(mut p) => {
            p.set_timeout(Duration::from_millis(100))?;
            Box::new(p)
        }
        Source::Udp(s) => {
            s.set_read_timeout(Some(Duration::from_millis(100)))?;
            Box::new(UdpStream {
                socket: s,
                buf: Vec::new(),
                at: 0,
            })
        }
    };
    let (p, s, d) = (peer.clone(), stop.clone(), done.clone());
    let thread = std::thread::Builder::new()
        .name("mavlink-read".into())
        .spawn(move || {
            let mut reader = MavlinkReader::new(stream);
            while !s.load(Ordering::Relaxed) {
                match reader.read_any_message::<MavMessage>() {
                    Ok((header, msg)) => {
                        let now = dualcam_runtime::now_ns();
                        if let Ok(mut peer) = p.lock() {
                            peer.on_message(&header, &msg, now);
                        }
                    }
                    Err(::mavlink::error::MessageReadError::Io(e)) => match e.kind() {
                        std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::Interrupted => {}
                        // a connected UDP socket hears of a closed port as a refusal: the
                        // autopilot may come (back) later
                        std::io::ErrorKind::ConnectionRefused => {
                            std::thread::sleep(Duration::from_millis(100));
                        }
                        std::io::ErrorKind::UnexpectedEof => {
                            std::thread::sleep(Duration::from_millis(10));
                        }
                        _ => {
                            tracing::warn!(
                                "mavlink read-back: {e}; stopped until the link reconnects"
                            );
                            break;
                        }
                    },
                    Err(_) => {
                        if let Ok(mut peer) = p.lock() {
                            peer.errors += 1;
                        }
                    }
                }
            }
            d.store(true, Ordering::Relaxed);
        })?;
    Ok(Reader {
        peer,
        stop,
        done,
        thread: Some(thread),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode_all(bytes: &[u8]) -> Vec<(MavHeader, MavMessage)> {
        let mut r = MavlinkReader::new(bytes);
        let mut out = Vec::new();
        while let Ok(m) = r.read_any_message::<MavMessage>() {
            out.push(m);
        }
        out
    }

    fn sp<'a>(channels: &'a [u16], arm: Arm) -> Setpoint<'a> {
        Setpoint {
            channels,
            arm,
            u1: 9.81,
            roll: 0.1,
            pitch: 0.2,
            yaw_rate: 0.3,
            g: 9.81,
        }
    }

    #[test]
    fn a_frame_carries_the_heartbeat_once_a_second_the_arm_command_once_and_the_override() {
        let mut e = Encoder::new(Kind::RcOverride, MavConfig::default(), 0);
        let ch = [1500u16, 1400, 1100, 1600, 2000, 1000];
        let peer = Peer::new();
        let mut out = Vec::new();
        e.frame(&sp(&ch, Arm::Arming), &peer, 0, &mut out);
        let msgs = decode_all(&out);
        assert_eq!(msgs.len(), 3, "{msgs:?}");
        assert!(matches!(msgs[0].1, MavMessage::HEARTBEAT(_)));
        let MavMessage::COMMAND_LONG(c) = &msgs[1].1 else {
            panic!("{msgs:?}")
        };
        assert_eq!(c.command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
        assert_eq!((c.param1, c.target_system, c.target_component), (1.0, 1, 1));
        let MavMessage::RC_CHANNELS_OVERRIDE(r) = &msgs[2].1 else {
            panic!("{msgs:?}")
        };
        assert_eq!(
            [
                r.chan1_raw,
                r.chan2_raw,
                r.chan3_raw,
                r.chan4_raw,
                r.chan5_raw,
                r.chan6_raw
            ],
            ch
        );
        assert_eq!((r.chan7_raw, r.chan9_raw), (0, 0), "released, ignored");
        assert_eq!((msgs[2].0.system_id, msgs[2].0.component_id), (255, 190));
        assert_eq!(msgs[2].0.sequence, 2, "one sequence over the messages");
        // 0.5 s later: the override alone
        e.frame(&sp(&ch, Arm::Arming), &peer, 500_000_000, &mut out);
        assert_eq!(decode_all(&out).len(), 1);
        // 1 s after the first: the heartbeat again, and the arm command's retry
        e.frame(&sp(&ch, Arm::Arming), &peer, 1_000_000_000, &mut out);
        assert_eq!(decode_all(&out).len(), 3);
    }

    #[test]
    fn the_arm_command_follows_the_switch_edges_and_gives_up() {
        let mut a = ArmCommander::default();
        // disarmed from the start: no disarm command for a vehicle never armed
        assert_eq!(a.due(false, None, 0), None);
        assert_eq!(a.due(false, Some(false), SECOND_NS), None);
        // the switch on: arm, retried once a second until the heartbeat says armed
        assert_eq!(a.due(true, Some(false), 2 * SECOND_NS), Some(true));
        assert_eq!(a.due(true, Some(false), 2 * SECOND_NS + 1), None);
        assert_eq!(a.due(true, Some(false), 3 * SECOND_NS), Some(true));
        assert_eq!(a.due(true, Some(true), 4 * SECOND_NS), None);
        // it disarms itself: no re-arming behind the user's back
        assert_eq!(a.due(true, Some(false), 9 * SECOND_NS), None);
        assert_eq!(a.due(true, Some(false), 20 * SECOND_NS), None);
        // the switch off and on again: a new series
        assert_eq!(a.due(false, Some(false), 21 * SECOND_NS), None);
        assert_eq!(a.due(true, Some(false), 22 * SECOND_NS), Some(true));
        assert_eq!(a.due(true, Some(true), 23 * SECOND_NS), None);
        // the switch off: disarm, until it shows disarmed; a refusal gives up after 3
        assert_eq!(a.due(false, Some(true), 24 * SECOND_NS), Some(false));
        assert_eq!(a.due(false, Some(true), 25 * SECOND_NS), Some(false));
        assert_eq!(a.due(false, Some(true), 26 * SECOND_NS), Some(false));
        assert_eq!(a.due(false, Some(true), 27 * SECOND_NS), None);
        assert_eq!(a.sent, 6);
    }

    #[test]
    fn the_attitude_target_is_ned_to_frd_with_the_autopilots_heading() {
        let cfg = MavConfig::default();
        let s = Setpoint {
            u1: 9.81 * 1.2,
            roll: 0.1,
            pitch: 0.2, // ours: nose down
            yaw_rate: 0.3,
            ..sp(&[], Arm::On)
        };
        let MavMessage::SET_ATTITUDE_TARGET(t) = attitude_target(&s, 1.0, cfg, 1, 1, 7) else {
            panic!()
        };
        // back to angles: roll kept, pitch nose down is NED pitch negative, heading its own
        let [w, x, y, z] = t.q.map(f64::from);
        let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
        let pitch = (2.0 * (w * y - z * x)).asin();
        let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
        assert!((roll - 0.1).abs() < 1e-6, "{roll}");
        assert!((pitch + 0.2).abs() < 1e-6, "{pitch}");
        assert!((yaw - 1.0).abs() < 1e-6, "{yaw}");
        assert!((t.body_yaw_rate + 0.3).abs() < 1e-6);
        assert!((t.thrust - 0.6).abs() < 1e-6, "hover 0.5 × 1.2");
        assert!(
            t.type_mask
                .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE)
        );
        assert!(
            !t.type_mask
                .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
        );
        // not flying: level and no thrust; NaN never goes out
        let off = Setpoint {
            arm: Arm::Arming,
            ..s
        };
        let MavMessage::SET_ATTITUDE_TARGET(t) = attitude_target(&off, 1.0, cfg, 1, 1, 7) else {
            panic!()
        };
        assert_eq!(t.thrust, 0.0);
        let bad = Setpoint {
            roll: f64::NAN,
            u1: f64::INFINITY,
            ..s
        };
        let MavMessage::SET_ATTITUDE_TARGET(t) = attitude_target(&bad, f64::NAN, cfg, 1, 1, 7)
        else {
            panic!()
        };
        assert!(
            t.q.iter().all(|v| v.is_finite()) && t.thrust == 0.0,
            "{t:?}"
        );
    }

    #[test]
    fn the_peer_reads_an_autopilots_heartbeat_attitude_and_battery() {
        let mut p = Peer::new();
        let h = |system_id| MavHeader {
            system_id,
            component_id: 1,
            sequence: 0,
        };
        // a second ground station's heartbeat is not the autopilot's
        p.on_message(&h(200), &heartbeat(), 1);
        assert_eq!((p.heartbeats, p.ids), (0, None));
        let hb = |armed: bool, state| {
            MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 4,
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                base_mode: if armed {
                    MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                } else {
                    MavModeFlag::empty()
                },
                system_status: state,
                mavlink_version: 3,
            })
        };
        p.on_message(&h(1), &hb(false, MavState::MAV_STATE_BOOT), 10);
        assert!(!p.view(10).unwrap().ready(), "booting: not ready");
        p.on_message(&h(1), &hb(false, MavState::MAV_STATE_STANDBY), 20);
        assert!(p.view(20).unwrap().ready());
        p.on_message(&h(1), &hb(true, MavState::MAV_STATE_ACTIVE), 30);
        p.on_message(
            &h(1),
            &MavMessage::SYS_STATUS(::mavlink::dialects::common::SYS_STATUS_DATA {
                voltage_battery: 12_600,
                battery_remaining: 87,
                ..Default::default()
            }),
            31,
        );
        p.on_message(
            &h(1),
            &MavMessage::ATTITUDE(ATTITUDE_DATA {
                roll: 0.5,
                yaw: -1.0,
                ..Default::default()
            }),
            32,
        );
        let st = p.fc_status(40);
        assert_eq!((st.link_up, st.armed, st.source), (1, 1, SOURCE_MAVLINK));
        assert_eq!((st.battery_v, st.battery_remaining), (12.6, 87));
        assert_eq!(st.attitude, [0.5, 0.0, -1.0]);
        assert_eq!((st.custom_mode, st.autopilot), (4, 3));
        assert_eq!(p.ids, Some((1, 1)));
        // silent for longer than the timeout: the link is down
        assert_eq!(p.fc_status(30 + PEER_TIMEOUT_NS + 1).link_up, 0);
    }

    #[test]
    fn garbage_between_messages_is_skipped_over_udp() {
        let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let tx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        tx.connect(rx.local_addr().unwrap()).unwrap();
        let peer = Arc::new(Mutex::new(Peer::new()));
        let reader = spawn_reader(Source::Udp(rx), peer.clone()).unwrap();
        let mut bytes = vec![0xFD, 0x09, 0x00, 0x42, 0x13];
        let mut e = Encoder::new(Kind::RcOverride, MavConfig::default(), 0);
        let mut hb = Vec::new();
        e.push(
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
                system_status: MavState::MAV_STATE_STANDBY,
                ..Default::default()
            }),
            &mut hb,
        );
        bytes.extend_from_slice(&hb);
        tx.send(&bytes).unwrap();
        tx.send(&[0x55; 40]).unwrap();
        tx.send(&hb).unwrap();
        let start = std::time::Instant::now();
        while peer.lock().unwrap().heartbeats < 2 && start.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(5));
        }
        let p = peer.lock().unwrap().clone();
        assert_eq!(p.heartbeats, 2, "{p:?}");
        assert!(p.ready());
        drop(reader);
    }
}
