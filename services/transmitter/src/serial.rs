//! The serial link to a flight controller (MSP) or a radio module (CRSF), through
//! `serialport`. A fault (device gone, EIO, write timeout) closes the port and reports the
//! error once; [`SerialLink::write_frame`] then reconnects with exponential backoff
//! (100 ms doubling to 5 s) and never panics, so the caller can stay in failsafe meanwhile.

use std::io::Write;
use std::time::{Duration, Instant};

use crate::{crsf, msp};

/// The protocol spoken on the link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Protocol {
    /// MSP v1 MSP_SET_RAW_RC.
    MspV1,
    /// MSP v2 MSP_SET_RAW_RC.
    MspV2,
    /// CRSF RC channels (16 channels; those the map does not use sit at centre).
    Crsf,
    /// The Betaflight SITL's RC packet (its receiver's stand-in, UDP): an f64 stamp, then 16
    /// u16 channels (µs); those the map does not use sit at 1000.
    SitlRc,
    /// MAVLink 2 (`mavlink-rc`: RC_CHANNELS_OVERRIDE; `mavlink-attitude`:
    /// SET_ATTITUDE_TARGET), with a heartbeat and the arm command; stateful, so its frames
    /// come from a [`crate::mav::Encoder`], not from [`encode`].
    Mavlink(crate::mav::Kind),
}

impl Protocol {
    /// The MAVLink kind, for a MAVLink output.
    pub fn mavlink(self) -> Option<crate::mav::Kind> {
        match self {
            Self::Mavlink(k) => Some(k),
            _ => None,
        }
    }
}

impl std::str::FromStr for Protocol {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "msp-v1" => Ok(Self::MspV1),
            "msp-v2" => Ok(Self::MspV2),
            "crsf" => Ok(Self::Crsf),
            "sitl-rc" => Ok(Self::SitlRc),
            "mavlink-rc" => Ok(Self::Mavlink(crate::mav::Kind::RcOverride)),
            "mavlink-attitude" => Ok(Self::Mavlink(crate::mav::Kind::AttitudeTarget)),
            other => Err(format!(
                "unknown protocol {other:?} (msp-v1, msp-v2, crsf, sitl-rc, mavlink-rc, \
                 mavlink-attitude)"
            )),
        }
    }
}

/// Encodes one frame of `channels` (µs) in `protocol` into `out` (MAVLink: nothing, its
/// frames carry more than channels and come from [`crate::mav::Encoder`]).
pub fn encode(protocol: Protocol, channels: &[u16], out: &mut Vec<u8>) {
    match protocol {
        Protocol::Mavlink(_) => out.clear(),
        Protocol::MspV1 | Protocol::MspV2 => {
            let mut payload = Vec::with_capacity(32);
            msp::raw_rc_payload(channels, &mut payload);
            if protocol == Protocol::MspV1 {
                msp::encode_v1(msp::MSP_SET_RAW_RC as u8, &payload, out);
            } else {
                msp::encode_v2(msp::MSP_SET_RAW_RC, &payload, out);
            }
        }
        Protocol::Crsf => {
            let mut ticks = [crsf::ticks_from_us(1500); 16];
            for (t, &c) in ticks.iter_mut().zip(channels) {
                *t = crsf::ticks_from_us(c);
            }
            out.clear();
            out.extend_from_slice(&crsf::encode(&ticks));
        }
        Protocol::SitlRc => {
            out.clear();
            let t = dualcam_runtime::now_ns() as f64 * 1e-9;
            out.extend_from_slice(&t.to_le_bytes());
            for i in 0..SITL_RC_CHANNELS {
                let c = channels.get(i).copied().unwrap_or(1000);
                out.extend_from_slice(&c.to_le_bytes());
            }
        }
    }
}

/// Channels in a SITL RC packet.
pub const SITL_RC_CHANNELS: usize = 16;

/// The channels of a SITL RC packet (an f64 stamp, 16 u16), or None when it is not one.
pub fn sitl_rc_channels(packet: &[u8]) -> Option<[u16; SITL_RC_CHANNELS]> {
    if packet.len() != 8 + 2 * SITL_RC_CHANNELS {
        return None;
    }
    let mut ch = [0u16; SITL_RC_CHANNELS];
    for (i, c) in ch.iter_mut().enumerate() {
        *c = u16::from_le_bytes([packet[8 + 2 * i], packet[9 + 2 * i]]);
    }
    Some(ch)
}

/// A serial port, a UDP socket (`udp:HOST:PORT`, the SITL's RC input, a MAVLink router),
/// or a TCP stream (`tcp:HOST:PORT`, the SITL's UARTs: MSP on UART2 at 5762).
enum Device {
    Serial(Box<dyn serialport::SerialPort>),
    Udp(std::net::UdpSocket),
    Tcp(std::net::TcpStream),
}

impl Device {
    fn write_all(&mut self, buf: &[u8]) -> std::io::Result<()> {
        match self {
            Device::Serial(p) => p.write_all(buf).and_then(|()| p.flush()),
            // a connected UDP socket reports the ICMP of an earlier datagram to a port nobody
            // listens on as a refused send: the socket is sound, the peer (an autopilot, a
            // firmware) is not up yet; the datagram is dropped as UDP drops it, and the link
            // stays up (it had flapped down and up every 100 ms, two log lines each time)
            Device::Udp(s) => match s.send(buf) {
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {
                    Err(std::io::Error::other(Unheard))
                }
                r => r.map(|_| ()),
            },
            Device::Tcp(s) => {
                drain(s)?;
                s.write_all(buf)
            }
        }
    }
}

/// A UDP datagram refused by the peer's host: nothing listens there (yet).
#[derive(Debug)]
struct Unheard;

impl std::fmt::Display for Unheard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("nothing listens there")
    }
}

impl std::error::Error for Unheard {}

/// Reads and drops what the peer sent (an MSP firmware acknowledges each MSP_SET_RAW_RC):
/// the stream's receive buffer never fills. A closed peer is an error (the link faults).
fn drain(s: &mut std::net::TcpStream) -> std::io::Result<()> {
    use std::io::Read;
    s.set_nonblocking(true)?;
    let mut buf = [0u8; 512];
    let r = loop {
        match s.read(&mut buf) {
            Ok(0) => {
                break Err(std::io::Error::new(
                    std::io::ErrorKind::ConnectionAborted,
                    "the peer closed the connection",
                ));
            }
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => break Err(e),
        }
    };
    s.set_nonblocking(false)?;
    r
}

/// State of the link.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkState {
    /// Open and writing.
    Up,
    /// Closed after a fault; the next attempt is due at the given instant.
    Down {
        since: Instant,
        next_try: Instant,
        reason: String,
    },
}

/// A serial port that survives faults.
pub struct SerialLink {
    path: String,
    baud: u32,
    timeout: Duration,
    port: Option<Device>,
    backoff: Duration,
    state: LinkState,
    /// Frames written.
    pub written: u64,
    /// Faults seen.
    pub faults: u64,
    /// UDP datagrams the peer's host refused (nothing listening yet): not faults.
    pub refused: u64,
    reconnects: u64,
    buf: Vec<u8>,
}

/// What went wrong on a serial link.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SerialError {
    /// The port did not open (no such device, busy, a baud rate it refuses).
    #[error("opening serial port {port} at {baud} baud: {detail}")]
    Open {
        /// The device.
        port: String,
        /// The baud rate asked for.
        baud: u32,
        /// The system's reason.
        detail: String,
    },
    /// A write failed; the link is down and reconnects on its backoff.
    #[error("writing to serial port {port}: {detail}; reconnecting")]
    Write {
        /// The device.
        port: String,
        /// The system's reason.
        detail: String,
    },
    /// The link is down and its next reconnection is not due yet.
    #[error("serial port {port} is down")]
    Down {
        /// The device.
        port: String,
    },
}

impl SerialLink {
    /// Opens `path` at `baud`; a refusal (no such device, busy, a baud rate the port
    /// refuses) is returned as a clear error so the process can fail at start-up.
    ///
    /// A `tcp:` link whose peer does not listen yet (a firmware that starts after this
    /// process) starts down instead and connects on the backoff schedule.
    pub fn open(path: &str, baud: u32, timeout: Duration) -> Result<Self, SerialError> {
        let (port, state) = match Self::connect(path, baud, timeout) {
            Ok(p) => (Some(p), LinkState::Up),
            Err(e) if path.starts_with("tcp:") => {
                tracing::warn!("{e}; connecting when it listens");
                let now = Instant::now();
                let state = LinkState::Down {
                    since: now,
                    next_try: now + Duration::from_millis(100),
                    reason: e.to_string(),
                };
                (None, state)
            }
            Err(e) => return Err(e),
        };
        Ok(Self {
            path: path.into(),
            baud,
            timeout,
            port,
            backoff: Duration::from_millis(100),
            state,
            written: 0,
            faults: 0,
            refused: 0,
            reconnects: 0,
            buf: Vec::with_capacity(64),
        })
    }

    fn connect(path: &str, baud: u32, timeout: Duration) -> Result<Device, SerialError> {
        if let Some(addr) = path.strip_prefix("udp:") {
            let open = || -> std::io::Result<std::net::UdpSocket> {
                let s = std::net::UdpSocket::bind(("0.0.0.0", 0))?;
                s.connect(addr)?;
                s.set_write_timeout(Some(timeout))?;
                Ok(s)
            };
            return open().map(Device::Udp).map_err(|e| SerialError::Open {
                port: path.into(),
                baud,
                detail: format!("{e} (give udp:HOST:PORT, e.g. udp:127.0.0.1:9004)"),
            });
        }
        if let Some(addr) = path.strip_prefix("tcp:") {
            let open = || -> std::io::Result<std::net::TcpStream> {
                use std::net::ToSocketAddrs;
                let to = addr.to_socket_addrs()?.next().ok_or_else(|| {
                    std::io::Error::new(std::io::ErrorKind::NotFound, "no such address")
                })?;
                let s = std::net::TcpStream::connect_timeout(&to, Duration::from_secs(1))?;
                s.set_nodelay(true)?;
                s.set_write_timeout(Some(timeout))?;
                Ok(s)
            };
            return open().map(Device::Tcp).map_err(|e| SerialError::Open {
                port: path.into(),
                baud,
                detail: format!("{e} (give tcp:HOST:PORT, e.g. tcp:127.0.0.1:5762)"),
            });
        }
        serialport::new(path, baud)
            .timeout(timeout)
            .open()
            .map(Device::Serial)
            .map_err(|e| SerialError::Open {
                port: path.into(),
                baud,
                detail: e.to_string(),
            })
    }

    /// The link's state.
    pub fn state(&self) -> &LinkState {
        &self.state
    }

    /// Writes one frame of `channels`. On a fault the port is closed and `Err` says why; while
    /// down, calls retry the connection on the backoff schedule and return `Err` until it is
    /// back.
    pub fn write_frame(&mut self, protocol: Protocol, channels: &[u16]) -> Result<(), SerialError> {
        let mut buf = std::mem::take(&mut self.buf);
        encode(protocol, channels, &mut buf);
        let r = self.write_bytes(&buf);
        self.buf = buf;
        r
    }

    /// A second handle on the open device, for reading what the peer sends (None while the
    /// link is down, or when the device cannot be cloned).
    pub fn reader(&self) -> Option<crate::mav::Source> {
        match self.port.as_ref()? {
            Device::Serial(p) => p.try_clone().ok().map(crate::mav::Source::Serial),
            Device::Udp(s) => s.try_clone().ok().map(crate::mav::Source::Udp),
            // a TCP link's replies are drained by its writes
            Device::Tcp(_) => None,
        }
    }

    /// Times the link came up again after a fault (a reader of the old device is stale).
    pub fn reconnects(&self) -> u64 {
        self.reconnects
    }

    /// Writes one encoded frame, with the fault handling of [`SerialLink::write_frame`].
    pub fn write_bytes(&mut self, bytes: &[u8]) -> Result<(), SerialError> {
        let now = Instant::now();
        if self.port.is_none() {
            let LinkState::Down { next_try, .. } = &self.state else {
                unreachable!("no port means the link is down")
            };
            if now < *next_try {
                return Err(SerialError::Down {
                    port: self.path.clone(),
                });
            }
            match Self::connect(&self.path, self.baud, self.timeout) {
                Ok(p) => {
                    self.port = Some(p);
                    self.reconnects += 1;
                    self.state = LinkState::Up;
                    self.backoff = Duration::from_millis(100);
                }
                Err(e) => {
                    self.backoff = (self.backoff * 2).min(Duration::from_secs(5));
                    if let LinkState::Down { next_try, .. } = &mut self.state {
                        *next_try = now + self.backoff;
                    }
                    return Err(e);
                }
            }
        }
        let result = match self.port.as_mut() {
            Some(port) => port.write_all(bytes),
            None => {
                return Err(SerialError::Down {
                    port: self.path.clone(),
                });
            }
        };
        match result {
            Ok(()) => {
                self.written += 1;
                Ok(())
            }
            Err(e) if e.get_ref().is_some_and(|i| i.is::<Unheard>()) => {
                if self.refused == 0 {
                    tracing::warn!(
                        port = %self.path,
                        "nothing listens at {} yet; sending regardless",
                        self.path
                    );
                }
                self.refused += 1;
                Ok(())
            }
            Err(e) => {
                self.faults += 1;
                self.port = None;
                let err = SerialError::Write {
                    port: self.path.clone(),
                    detail: e.to_string(),
                };
                self.state = LinkState::Down {
                    since: now,
                    next_try: now + self.backoff,
                    reason: err.to_string(),
                };
                Err(err)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serialport::SerialPort;
    use std::io::Read;

    #[test]
    fn sitl_rc_goes_out_over_udp_in_the_sitl_layout() {
        let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        rx.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        let at = format!("udp:{}", rx.local_addr().unwrap());
        let mut link = SerialLink::open(&at, 115_200, Duration::from_millis(20)).unwrap();
        link.write_frame(Protocol::SitlRc, &[1500, 1400, 1300, 1500, 2000])
            .unwrap();
        let mut buf = [0u8; 128];
        let n = rx.recv(&mut buf).unwrap();
        assert_eq!(n, 40);
        let ch = sitl_rc_channels(&buf[..n]).unwrap();
        assert_eq!(&ch[..6], &[1500, 1400, 1300, 1500, 2000, 1000]);
        let stamp = f64::from_le_bytes(buf[..8].try_into().unwrap());
        assert!(stamp > 0.0);
        assert!(SerialLink::open("udp:nowhere", 115_200, Duration::from_millis(20)).is_err());
    }

    #[test]
    fn msp_goes_out_over_tcp_the_replies_are_drained_and_a_closed_peer_faults() {
        let server = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let at = format!("tcp:{}", server.local_addr().unwrap());
        let mut link = SerialLink::open(&at, 115_200, Duration::from_millis(200)).unwrap();
        let (mut peer, _) = server.accept().unwrap();
        peer.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        let channels = [1500u16, 1500, 1000, 1500, 2000, 1000, 1000, 1000];
        let mut want = Vec::new();
        encode(Protocol::MspV2, &channels, &mut want);
        for _ in 0..3 {
            // the firmware's acknowledgements, never read by anyone else
            peer.write_all(&[b'$', b'X', b'>', 0, 200, 0, 0, 0, 0x8d])
                .unwrap();
            link.write_frame(Protocol::MspV2, &channels).unwrap();
        }
        let mut got = vec![0u8; 3 * want.len()];
        peer.read_exact(&mut got).unwrap();
        for frame in got.chunks(want.len()) {
            let (cmd, payload, _) = msp::decode(frame).expect("a valid MSP frame");
            assert_eq!(cmd, msp::MSP_SET_RAW_RC);
            assert_eq!(msp::raw_rc_channels(&payload), channels);
        }
        drop(peer);
        std::thread::sleep(Duration::from_millis(50));
        let e = link.write_frame(Protocol::MspV2, &channels).unwrap_err();
        assert!(e.to_string().contains("closed"), "{e}");
        assert!(matches!(link.state(), LinkState::Down { .. }));
        // a peer not listening yet: the link starts down, and connects once it listens
        let server = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = server.local_addr().unwrap();
        drop(server);
        let at = format!("tcp:{addr}");
        let mut link = SerialLink::open(&at, 115_200, Duration::from_millis(50)).unwrap();
        assert!(matches!(link.state(), LinkState::Down { .. }));
        let e = link.write_frame(Protocol::MspV2, &channels).unwrap_err();
        assert!(e.to_string().contains(&at), "{e}");
        let server = std::net::TcpListener::bind(addr).unwrap();
        let start = Instant::now();
        while link.write_frame(Protocol::MspV2, &channels).is_err() {
            assert!(start.elapsed() < Duration::from_secs(5), "never connected");
            std::thread::sleep(Duration::from_millis(20));
        }
        let (mut peer, _) = server.accept().unwrap();
        peer.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        let mut one = vec![0u8; want.len()];
        peer.read_exact(&mut one).unwrap();
        assert_eq!(one, want);
    }

    #[test]
    fn a_udp_peer_not_listening_yet_is_no_fault_and_is_heard_once_it_listens() {
        let closed = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let addr = closed.local_addr().unwrap();
        drop(closed);
        let at = format!("udp:{addr}");
        let mut link = SerialLink::open(&at, 115_200, Duration::from_millis(20)).unwrap();
        for _ in 0..20 {
            link.write_frame(Protocol::SitlRc, &[1500; 8]).unwrap();
            std::thread::sleep(Duration::from_millis(2));
        }
        assert_eq!(link.state(), &LinkState::Up);
        assert_eq!(link.faults, 0);
        assert!(link.refused > 0, "the refusals are counted");
        // the peer comes up on that port: the same link reaches it
        let rx = std::net::UdpSocket::bind(addr).unwrap();
        rx.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        link.write_frame(Protocol::SitlRc, &[1600; 8]).unwrap();
        let mut buf = [0u8; 64];
        let n = rx.recv(&mut buf).unwrap();
        assert_eq!(sitl_rc_channels(&buf[..n]).unwrap()[0], 1600);
    }

    fn read_some(master: &mut serialport::TTYPort, n: usize) -> Vec<u8> {
        let mut out = Vec::new();
        let mut buf = [0u8; 256];
        let start = Instant::now();
        while out.len() < n && start.elapsed() < Duration::from_secs(5) {
            match master.read(&mut buf) {
                Ok(k) => out.extend_from_slice(&buf[..k]),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(e) => panic!("reading the pty: {e}"),
            }
        }
        out
    }

    #[test]
    fn every_protocol_decodes_on_a_pseudo_terminal() {
        let (mut master, slave) = serialport::TTYPort::pair().expect("a pty pair");
        master.set_timeout(Duration::from_millis(100)).unwrap();
        let name = slave.name().expect("the pty has a name");
        let mut link = SerialLink::open(&name, 115_200, Duration::from_millis(200)).unwrap();
        let channels = [1500u16, 1600, 1100, 1400, 2000, 1000, 1000, 1000];
        for proto in [Protocol::MspV1, Protocol::MspV2] {
            link.write_frame(proto, &channels).unwrap();
            let mut want = Vec::new();
            encode(proto, &channels, &mut want);
            let got = read_some(&mut master, want.len());
            let (cmd, payload, n) = msp::decode(&got).expect("a valid MSP frame");
            assert_eq!((cmd, n), (msp::MSP_SET_RAW_RC, want.len()));
            assert_eq!(msp::raw_rc_channels(&payload), channels);
        }
        link.write_frame(Protocol::Crsf, &channels).unwrap();
        let got = read_some(&mut master, crsf::FRAME_LEN);
        let ticks = crsf::decode(&got).expect("a valid CRSF frame");
        for (i, &c) in channels.iter().enumerate() {
            let back = crsf::us_from_ticks(ticks[i]);
            assert!(back.abs_diff(c) <= 1, "channel {i}: {c} → {back}");
        }
        assert_eq!(ticks[8], 992, "unused channels at centre");
        drop(slave);
    }

    #[test]
    fn a_missing_device_is_a_clear_error() {
        let e = SerialLink::open("/dev/no-such-tty", 115_200, Duration::from_millis(50))
            .err()
            .unwrap();
        assert!(e.to_string().contains("/dev/no-such-tty"), "{e}");
        assert!(
            "rs485"
                .parse::<Protocol>()
                .unwrap_err()
                .contains("unknown protocol")
        );
    }

    #[test]
    fn closing_the_peer_faults_the_link_and_retries_without_panicking() {
        let (master, slave) = serialport::TTYPort::pair().expect("a pty pair");
        let name = slave.name().unwrap();
        let mut link = SerialLink::open(&name, 115_200, Duration::from_millis(50)).unwrap();
        drop(master); // the other end goes away: writes fail with EIO
        let mut failed = false;
        for _ in 0..50 {
            if link.write_frame(Protocol::MspV1, &[1500; 8]).is_err() {
                failed = true;
                break;
            }
        }
        assert!(failed, "writing to a pty without a master must fail");
        assert!(matches!(link.state(), LinkState::Down { .. }));
        assert_eq!(link.faults, 1);
        // while the device is gone, retries fail without panicking
        assert!(link.write_frame(Protocol::MspV1, &[1500; 8]).is_err());
    }
}
