//! The RC gate: the transmitter's RC packets reach the SITL's RC input (UDP 9004) only once
//! the firmware has finished its start-up.
//!
//! Why a gate: the SITL takes its receiver from the first RC packet it gets (`sitl.c`,
//! `udpRCThread`, once per process), and the firmware's `rxInit` then resets the receiver to
//! the configured one (MSP). A packet that arrives during the boot is lost for good: the
//! firmware never reads the UDP channels and reports RXLOSS until it is restarted. A radio
//! receiver on a real board has no such race; the gate removes it from the simulation. It
//! closes whenever the bridge restarts the firmware and opens when the firmware answers MSP
//! (its scheduler runs, so `rxInit` is behind it).
//!
//! The gate is also the receiver's link-loss detection, which the SITL's RC input lacks: it
//! reports every frame complete, for ever, so when the transmitter stops (killed, say) the
//! firmware flies on with the last sticks and never fails safe. A real receiver knows its
//! link is lost; one set to send failsafe positions tells the firmware through a switch.
//! [`LossDetector`] does that: after [`SILENCE_NS`] without a packet (the time Betaflight
//! itself takes to reach its stage 2 with a receiver that stops its frames) the gate sends
//! the last channels with AUX3 high, Betaflight's FAILSAFE mode switch ([`crate::setup`] puts it
//! there, `failsafe_switch_mode = STAGE2`: the firmware's failsafe procedure at once), every
//! [`FAILSAFE_REPEAT_NS`] until the transmitter is heard again.

use std::collections::VecDeque;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context;

use crate::sitl;

/// What the gate did, shared with the service.
#[derive(Debug, Default)]
pub struct GateCounts {
    /// Packets passed to the firmware.
    pub forwarded: AtomicU64,
    /// Packets that arrived while the firmware was starting, not passed.
    pub held_back: AtomicU64,
    /// Datagrams of the wrong size (not an RC packet), not passed.
    pub malformed: AtomicU64,
    /// Failsafe packets sent while the transmitter was lost, and the losses.
    pub failsafe_packets: AtomicU64,
    pub losses: AtomicU64,
    /// Read-backs of the firmware's channels (MSP_RC) equal to a packet just passed, and
    /// read-backs equal to none of them.
    pub readback_matched: AtomicU64,
    pub readback_unmatched: AtomicU64,
}

/// How many passed packets a read-back is compared with (0.3 s at 100 Hz: the read-back
/// lags the packets by up to its own period).
const RECENT: usize = 32;

/// A transmitter silent this long is lost: Betaflight's own time from the last frame of a
/// receiver to its failsafe's stage 2, `failsafe_delay` (0.5 s, [`crate::setup`]), counted
/// from that last valid frame (`failsafeCheckDataFailurePeriod` in its `flight/failsafe.c`;
/// the 150 ms RXLOSS detection falls inside it). Measured on the MSP link, whose receiver is
/// the firmware's own: SIGKILL of the transmitter to stage 2 in 0.55 s. Shorter, a stall of a
/// loaded host drops a flying vehicle (100 ms did).
pub const SILENCE_NS: u64 = crate::setup::FAILSAFE_DELAY_DS as u64 * 100_000_000;
/// The failsafe packets' period while it is lost (50 Hz).
pub const FAILSAFE_REPEAT_NS: u64 = 20_000_000;
/// The channel of the failsafe switch in the transmitter's packet (`AETR1234`: AUX3).
pub const FAILSAFE_CHANNEL: usize = 6;

/// When the transmitter counts as lost and a failsafe packet is due. Policy only: the clock
/// is the caller's.
#[derive(Debug, Clone, Default)]
pub struct LossDetector {
    last_packet_ns: Option<u64>,
    last_failsafe_ns: Option<u64>,
    /// Times the transmitter was lost.
    pub losses: u64,
}

impl LossDetector {
    /// A packet from the transmitter at `now_ns`.
    pub fn on_packet(&mut self, now_ns: u64) {
        self.last_packet_ns = Some(now_ns);
        self.last_failsafe_ns = None;
    }

    /// Whether a failsafe packet is due at `now_ns` (never before the first packet: a
    /// firmware that never heard the transmitter has no link to lose).
    pub fn failsafe_due(&mut self, now_ns: u64) -> bool {
        let Some(last) = self.last_packet_ns else {
            return false;
        };
        if now_ns.saturating_sub(last) < SILENCE_NS {
            return false;
        }
        match self.last_failsafe_ns {
            Some(t) if now_ns.saturating_sub(t) < FAILSAFE_REPEAT_NS => false,
            prev => {
                if prev.is_none() {
                    self.losses += 1;
                }
                self.last_failsafe_ns = Some(now_ns);
                true
            }
        }
    }

    /// Whether the transmitter is lost now.
    pub fn lost(&self) -> bool {
        self.last_failsafe_ns.is_some()
    }
}

/// The failsafe packet: `last` (an RC packet) with the failsafe switch high.
pub fn failsafe_packet(last: &[u8; sitl::RC_LEN]) -> [u8; sitl::RC_LEN] {
    let mut p = *last;
    let at = 8 + 2 * FAILSAFE_CHANNEL;
    p[at..at + 2].copy_from_slice(&2000u16.to_le_bytes());
    p
}

/// The channels compared: sticks and AUX1..4 (the firmware reads all 16; the rest are ours
/// unused).
pub const COMPARED: usize = 8;

/// The gate's handle: open it, read its counts.
#[derive(Clone)]
pub struct Gate {
    open: Arc<AtomicBool>,
    /// Its counts.
    pub counts: Arc<GateCounts>,
    /// Where it listens.
    pub listen: SocketAddr,
    recent: Arc<Mutex<VecDeque<[u16; COMPARED]>>>,
}

impl Gate {
    /// Binds `listen` and starts the thread that forwards to the SITL's RC input on
    /// `firmware`. Closed until [`Gate::open`].
    pub fn start(listen: SocketAddr, firmware: SocketAddr) -> anyhow::Result<Self> {
        let rx = UdpSocket::bind(listen).with_context(|| {
            format!(
                "binding UDP {listen} for the transmitter's RC packets (is another dualcam-fc \
                 running? choose another port with --rc-listen and the transmitter's port)"
            )
        })?;
        // a timeout, so the thread notices a silent transmitter and a closed service
        rx.set_read_timeout(Some(Duration::from_millis(5)))?;
        let tx = UdpSocket::bind(("127.0.0.1", 0))?;
        tx.connect(firmware)?;
        let gate = Self {
            open: Arc::new(AtomicBool::new(false)),
            counts: Arc::default(),
            listen: rx.local_addr()?,
            recent: Arc::default(),
        };
        let g = gate.clone();
        std::thread::Builder::new()
            .name("fc-rc".into())
            .spawn(move || g.forward(&rx, &tx))?;
        Ok(gate)
    }

    /// Lets packets through.
    pub fn open(&self) {
        self.open.store(true, Ordering::Release);
    }

    /// Holds packets back (the firmware is restarting).
    pub fn close(&self) {
        self.open.store(false, Ordering::Release);
    }

    /// Compares the channels the firmware reads (its MSP_RC reply, in its order: roll,
    /// pitch, yaw, throttle, AUX1 …) with the packets just passed (ours: roll, pitch,
    /// throttle, yaw, AUX1 … with the `AETR1234` map) and counts the result. Nothing is
    /// counted before the first packet passed.
    pub fn check_readback(&self, rc: &[u16]) -> Option<bool> {
        let recent = self.recent.lock().unwrap_or_else(|e| e.into_inner());
        if recent.is_empty() || rc.len() < COMPARED {
            return None;
        }
        let mut fw = [0u16; COMPARED];
        fw.copy_from_slice(&rc[..COMPARED]);
        // AETR: the packet's channel 3 is throttle, 4 yaw; the firmware lists yaw, then throttle
        fw.swap(2, 3);
        let hit = recent.iter().any(|p| *p == fw);
        let c = &self.counts;
        if hit {
            c.readback_matched.fetch_add(1, Ordering::Relaxed);
        } else {
            c.readback_unmatched.fetch_add(1, Ordering::Relaxed);
        }
        Some(hit)
    }

    fn remember(&self, packet: &[u8]) {
        let mut ch = [0u16; COMPARED];
        for (i, c) in ch.iter_mut().enumerate() {
            *c = u16::from_le_bytes([packet[8 + 2 * i], packet[9 + 2 * i]]);
        }
        let mut recent = self.recent.lock().unwrap_or_else(|e| e.into_inner());
        if recent.len() == RECENT {
            recent.pop_front();
        }
        recent.push_back(ch);
    }

    /// The thread: until the last other handle is gone.
    fn forward(&self, rx: &UdpSocket, tx: &UdpSocket) {
        let mut buf = [0u8; 256];
        let mut last = [0u8; sitl::RC_LEN];
        let mut loss = LossDetector::default();
        let c = &self.counts;
        while Arc::strong_count(&self.open) > 1 {
            let got = rx.recv(&mut buf);
            let now = dualcam_runtime::now_ns();
            let open = self.open.load(Ordering::Acquire);
            match got {
                Ok(n) if n != sitl::RC_LEN => {
                    c.malformed.fetch_add(1, Ordering::Relaxed);
                }
                Ok(_) if !open => {
                    c.held_back.fetch_add(1, Ordering::Relaxed);
                }
                Ok(n) => {
                    if loss.lost() {
                        tracing::warn!(
                            "the transmitter is heard again: its RC goes to the firmware"
                        );
                    }
                    loss.on_packet(now);
                    last.copy_from_slice(&buf[..n]);
                    // a refused send: the firmware's socket is gone (it is restarting); the
                    // next packet tries again
                    if tx.send(&buf[..n]).is_ok() {
                        c.forwarded.fetch_add(1, Ordering::Relaxed);
                        self.remember(&buf[..n]);
                    }
                }
                Err(_) => {}
            }
            if open && loss.failsafe_due(now) {
                if loss.losses > c.losses.load(Ordering::Relaxed) {
                    c.losses.store(loss.losses, Ordering::Relaxed);
                    tracing::warn!(
                        silent_ms = SILENCE_NS / 1_000_000,
                        "the transmitter is silent: the receiver's failsafe (AUX3 high, the \
                         firmware's FAILSAFE switch) goes to the firmware"
                    );
                }
                let p = failsafe_packet(&last);
                if tx.send(&p).is_ok() {
                    c.failsafe_packets.fetch_add(1, Ordering::Relaxed);
                    self.remember(&p);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn packet(v: u16) -> Vec<u8> {
        let mut p = 0.5f64.to_le_bytes().to_vec();
        for _ in 0..16 {
            p.extend_from_slice(&v.to_le_bytes());
        }
        p
    }

    /// A gate (closed) and the socket standing in for the firmware's RC input.
    fn gate_to_firmware() -> (Gate, UdpSocket) {
        let firmware = UdpSocket::bind("127.0.0.1:0").unwrap();
        firmware
            .set_read_timeout(Some(Duration::from_secs(2)))
            .unwrap();
        let gate = Gate::start(
            "127.0.0.1:0".parse().unwrap(),
            firmware.local_addr().unwrap(),
        )
        .unwrap();
        (gate, firmware)
    }

    #[test]
    fn holds_back_until_open_then_forwards_whole_packets_only() {
        let (gate, firmware) = gate_to_firmware();
        let radio = UdpSocket::bind("127.0.0.1:0").unwrap();
        radio.connect(gate.listen).unwrap();
        radio.send(&packet(1000)).unwrap();
        // the gate counts what it holds back: wait for it, not for a time
        while gate.counts.held_back.load(Ordering::Relaxed) == 0 {
            std::thread::yield_now();
        }
        gate.open();
        radio.send(&packet(1500)[..20]).unwrap();
        radio.send(&packet(1600)).unwrap();
        let mut buf = [0u8; 64];
        let n = firmware.recv(&mut buf).unwrap();
        assert_eq!(&buf[..n], &packet(1600)[..]);
        // counted just after the send
        while gate.counts.forwarded.load(Ordering::Relaxed) == 0 {
            std::thread::yield_now();
        }
        assert_eq!(gate.counts.malformed.load(Ordering::Relaxed), 1);
        assert_eq!(gate.counts.forwarded.load(Ordering::Relaxed), 1);
        gate.close();
        radio.send(&packet(1700)).unwrap();
        while gate.counts.held_back.load(Ordering::Relaxed) < 2 {
            std::thread::yield_now();
        }
        firmware.set_nonblocking(true).unwrap();
        assert!(
            firmware.recv(&mut buf).is_err(),
            "a closed gate passed a packet"
        );
        // the firmware's read-back (yaw before throttle) against what passed
        let mut fw = [1600u16; 16];
        assert_eq!(gate.check_readback(&fw), Some(true));
        fw[3] = 1601;
        assert_eq!(gate.check_readback(&fw), Some(false));
        assert_eq!(gate.check_readback(&fw[..4]), None);
        assert_eq!(gate.counts.readback_matched.load(Ordering::Relaxed), 1);
        assert_eq!(gate.counts.readback_unmatched.load(Ordering::Relaxed), 1);
    }

    #[test]
    fn a_silent_transmitter_is_lost_after_500_ms_and_failsafe_packets_repeat_at_50_hz() {
        const MS: u64 = 1_000_000;
        let mut d = LossDetector::default();
        // no link yet: nothing to lose
        assert!(!d.failsafe_due(10_000 * MS));
        assert_eq!(SILENCE_NS, 500 * MS);
        d.on_packet(0);
        assert!(!d.failsafe_due(499 * MS));
        assert!(d.failsafe_due(500 * MS) && d.lost());
        assert!(!d.failsafe_due(510 * MS));
        assert!(d.failsafe_due(520 * MS));
        assert_eq!(d.losses, 1);
        // heard again, then lost again: a second loss
        d.on_packet(700 * MS);
        assert!(!d.lost() && !d.failsafe_due(1_150 * MS));
        assert!(d.failsafe_due(1_200 * MS));
        assert_eq!(d.losses, 2);
        // the packet: the last one with AUX3 high, nothing else changed
        let mut last = [0u8; sitl::RC_LEN];
        last[8..10].copy_from_slice(&1510u16.to_le_bytes());
        let p = failsafe_packet(&last);
        assert_eq!(u16::from_le_bytes([p[20], p[21]]), 2000);
        assert_eq!(u16::from_le_bytes([p[8], p[9]]), 1510);
        assert_eq!(p[..20], last[..20]);
        assert_eq!(p[22..], last[22..]);
    }

    #[test]
    fn the_gate_sends_the_failsafe_when_the_transmitter_goes_silent() {
        let (gate, firmware) = gate_to_firmware();
        gate.open();
        let radio = UdpSocket::bind("127.0.0.1:0").unwrap();
        radio.send_to(&packet(1500), gate.listen).unwrap();
        let mut buf = [0u8; 64];
        let n = firmware.recv(&mut buf).unwrap();
        assert_eq!(&buf[..n], &packet(1500)[..]);
        // silence: the next packets the firmware gets are the failsafe's
        let n = firmware.recv(&mut buf).unwrap();
        let mut want = packet(1500);
        want[20..22].copy_from_slice(&2000u16.to_le_bytes());
        assert_eq!(&buf[..n], &want[..]);
        assert_eq!(gate.counts.losses.load(Ordering::Relaxed), 1);
    }

    #[test]
    fn the_readback_is_compared_in_the_firmwares_channel_order() {
        let (gate, firmware) = gate_to_firmware();
        assert_eq!(gate.check_readback(&[1500; 16]), None, "nothing passed yet");
        gate.open();
        // ours: A E T R 1 2 3 4
        let mut p = 0.0f64.to_le_bytes().to_vec();
        for v in [1510u16, 1490, 1300, 1520, 2000, 1000, 1000, 1000] {
            p.extend_from_slice(&v.to_le_bytes());
        }
        p.resize(sitl::RC_LEN, 0);
        let radio = UdpSocket::bind("127.0.0.1:0").unwrap();
        radio.send_to(&p, gate.listen).unwrap();
        let mut buf = [0u8; 64];
        firmware.recv(&mut buf).unwrap();
        // remembered just after the send
        while gate.counts.forwarded.load(Ordering::Relaxed) == 0 {
            std::thread::yield_now();
        }
        // the firmware's: roll, pitch, yaw, throttle, AUX1 …
        let fw = [1510, 1490, 1520, 1300, 2000, 1000, 1000, 1000, 1500];
        assert_eq!(gate.check_readback(&fw), Some(true));
        let swapped = [1510, 1490, 1300, 1520, 2000, 1000, 1000, 1000];
        assert_eq!(gate.check_readback(&swapped), Some(false));
    }
}
