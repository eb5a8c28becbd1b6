//! Sony VISCA, the serial protocol of the EVI-D30 pan/tilt/zoom camera, as bytes: the
//! commands a controller sends, the replies a camera sends, and a splitter that cuts a byte
//! stream into packets. No I/O: the driver and the simulated device both use it.
//!
//! A packet is a header byte, a message of 1 to 14 bytes, and the terminator `FF`. The
//! header of a packet from the controller (address 0) to camera `a` (1–7) is `8a`; `88`
//! broadcasts. A camera's reply has the header `(8 + a) << 4`, e.g. `90` from camera 1.
//! A command is first acknowledged (`y0 4z FF`, z the socket, 1 or 2, it occupies) and then
//! completed (`y0 5z FF`); an inquiry is answered by one completion carrying data; an error
//! is `y0 6z ee FF`.
//!
//! Numbers travel as nibbles, one per byte (`0p 0q 0r 0s` for a 16-bit value): positions
//! are signed 16-bit two's complement.

//!
//! - [`device`]: a simulated EVI-D30 (the head's motion within its limits and speeds, the
//!   lag of its position replies) answering VISCA like the real unit;
//! - [`pty`]: that device on a pseudo-terminal, for the real driver to drive (the simulated
//!   ground camera hosts one, as the real camera carries its own VISCA port).
//!
//! A library below the services (as `dualcam-model` is): the head's service
//! (`dualcam-pantilt`) drives a unit with it, and the simulated camera is one.

pub mod device;
pub mod pty;

use std::fmt;

/// The terminator of every packet.
pub const TERMINATOR: u8 = 0xFF;

/// The longest packet VISCA allows (header, 14 message bytes, terminator).
pub const MAX_PACKET: usize = 16;

/// The broadcast header (address set, IF clear to every camera).
pub const BROADCAST: u8 = 0x88;

/// The EVI-D30's head, in its own units (its technical manual, D30 mode of the D70/D100
/// manuals): pan FC90h..0370h is −100°..+100°, tilt FED4h..012Ch is −25°..+25°; pan speed
/// code n is n × 80/24 °/s, tilt speed code n is n × 2.5 °/s.
pub mod evi_d30 {
    /// Pan limit, units (±).
    pub const PAN_LIMIT: i16 = 0x0370;
    /// Tilt limit, units (±).
    pub const TILT_LIMIT: i16 = 0x012C;
    /// Pan limit, degrees (±).
    pub const PAN_LIMIT_DEG: f64 = 100.0;
    /// Tilt limit, degrees (±).
    pub const TILT_LIMIT_DEG: f64 = 25.0;
    /// The fastest pan, °/s (speed code 18h).
    pub const PAN_SPEED_MAX_DEG_S: f64 = 80.0;
    /// The fastest tilt, °/s (speed code 14h).
    pub const TILT_SPEED_MAX_DEG_S: f64 = 50.0;
    /// Serial line: 9600 baud, 8 data bits, no parity, 1 stop bit, no flow control.
    pub const BAUD: u32 = 9600;

    /// Pan units to degrees.
    pub fn pan_deg(units: i16) -> f64 {
        f64::from(units) * PAN_LIMIT_DEG / f64::from(PAN_LIMIT)
    }

    /// Tilt units to degrees.
    pub fn tilt_deg(units: i16) -> f64 {
        f64::from(units) * TILT_LIMIT_DEG / f64::from(TILT_LIMIT)
    }

    /// Degrees to pan units, rounded and held within the head's range.
    pub fn pan_units(deg: f64) -> i16 {
        units(deg, PAN_LIMIT_DEG, PAN_LIMIT)
    }

    /// Degrees to tilt units, rounded and held within the head's range.
    pub fn tilt_units(deg: f64) -> i16 {
        units(deg, TILT_LIMIT_DEG, TILT_LIMIT)
    }

    fn units(deg: f64, limit_deg: f64, limit: i16) -> i16 {
        if !deg.is_finite() {
            return 0;
        }
        let l = f64::from(limit);
        (deg * l / limit_deg).round().clamp(-l, l) as i16
    }

    /// The pan rate of speed code `code` (1–18h), °/s.
    pub fn pan_speed_deg_s(code: u8) -> f64 {
        f64::from(code.clamp(1, super::PAN_SPEED_MAX)) * PAN_SPEED_MAX_DEG_S
            / f64::from(super::PAN_SPEED_MAX)
    }

    /// The tilt rate of speed code `code` (1–14h), °/s.
    pub fn tilt_speed_deg_s(code: u8) -> f64 {
        f64::from(code.clamp(1, super::TILT_SPEED_MAX)) * TILT_SPEED_MAX_DEG_S
            / f64::from(super::TILT_SPEED_MAX)
    }
}

/// A pan/tilt direction of the drive command (the `0p 0t` pair).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    Up,
    Down,
    Left,
    Right,
    UpLeft,
    UpRight,
    DownLeft,
    DownRight,
    Stop,
}

impl Direction {
    /// The pan and tilt codes (1 left/up, 2 right/down, 3 stop).
    fn codes(self) -> (u8, u8) {
        match self {
            Direction::Up => (3, 1),
            Direction::Down => (3, 2),
            Direction::Left => (1, 3),
            Direction::Right => (2, 3),
            Direction::UpLeft => (1, 1),
            Direction::UpRight => (2, 1),
            Direction::DownLeft => (1, 2),
            Direction::DownRight => (2, 2),
            Direction::Stop => (3, 3),
        }
    }

    fn from_codes(p: u8, t: u8) -> Option<Self> {
        [
            Direction::Up,
            Direction::Down,
            Direction::Left,
            Direction::Right,
            Direction::UpLeft,
            Direction::UpRight,
            Direction::DownLeft,
            Direction::DownRight,
            Direction::Stop,
        ]
        .into_iter()
        .find(|d| d.codes() == (p, t))
    }
}

/// Pan speed 1–0x18 and tilt speed 1–0x14 (the EVI-D30's ranges).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Speed {
    pub pan: u8,
    pub tilt: u8,
}

/// The fastest pan speed code.
pub const PAN_SPEED_MAX: u8 = 0x18;
/// The fastest tilt speed code.
pub const TILT_SPEED_MAX: u8 = 0x14;

impl Speed {
    /// A speed, each code clamped into its range.
    pub fn new(pan: u8, tilt: u8) -> Self {
        Self {
            pan: pan.clamp(1, PAN_SPEED_MAX),
            tilt: tilt.clamp(1, TILT_SPEED_MAX),
        }
    }

    /// The fastest.
    pub const MAX: Speed = Speed {
        pan: PAN_SPEED_MAX,
        tilt: TILT_SPEED_MAX,
    };
}

/// What a controller sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// Broadcast: number the cameras of the daisy chain from 1 (`88 30 01 FF`).
    AddressSet,
    /// Clear the command buffers of a camera (`8x 01 00 01 FF`; to all: header `88`).
    IfClear,
    /// Move in a direction at a speed until told otherwise (`8x 01 06 01 VV WW 0p 0t FF`).
    Drive(Speed, Direction),
    /// Go to a position, in the camera's units (`8x 01 06 02 VV WW 0Y0Y0Y0Y 0Z0Z0Z0Z FF`).
    Absolute(Speed, i16, i16),
    /// Move by an offset (`8x 01 06 03 VV WW …`).
    Relative(Speed, i16, i16),
    /// To the home position, centred (`8x 01 06 04 FF`).
    Home,
    /// Re-initialise the head (`8x 01 06 05 FF`).
    Reset,
    /// Where the head is (`8x 09 06 12 FF`).
    PositionInquiry,
    /// Cancel the command in socket `z` (`8x 2z FF`).
    Cancel(u8),
}

/// The header of a packet to camera `address` (1–7), or the broadcast header for 8.
pub fn header_to(address: u8) -> u8 {
    0x80 | (address & 0x0F)
}

/// The header of a reply from camera `address`.
pub fn header_from(address: u8) -> u8 {
    (0x08 + (address & 0x07)) << 4
}

fn nibbles(v: i16) -> [u8; 4] {
    let u = v as u16;
    [
        ((u >> 12) & 0xF) as u8,
        ((u >> 8) & 0xF) as u8,
        ((u >> 4) & 0xF) as u8,
        (u & 0xF) as u8,
    ]
}

fn from_nibbles(b: &[u8]) -> Option<i16> {
    if b.len() != 4 || b.iter().any(|x| *x > 0x0F) {
        return None;
    }
    let u =
        (u16::from(b[0]) << 12) | (u16::from(b[1]) << 8) | (u16::from(b[2]) << 4) | u16::from(b[3]);
    Some(u as i16)
}

impl Command {
    /// The packet for camera `address` (1–7; address set and a broadcast IF clear ignore it
    /// when `address` is 8).
    pub fn encode(&self, address: u8) -> Vec<u8> {
        let h = header_to(address);
        let mut p = match *self {
            Command::AddressSet => vec![BROADCAST, 0x30, 0x01],
            Command::IfClear => vec![h, 0x01, 0x00, 0x01],
            Command::Drive(s, d) => {
                let (pc, tc) = d.codes();
                vec![h, 0x01, 0x06, 0x01, s.pan, s.tilt, pc, tc]
            }
            Command::Absolute(s, pan, tilt) | Command::Relative(s, pan, tilt) => {
                let kind = if matches!(self, Command::Absolute(..)) {
                    0x02
                } else {
                    0x03
                };
                let mut v = vec![h, 0x01, 0x06, kind, s.pan, s.tilt];
                v.extend_from_slice(&nibbles(pan));
                v.extend_from_slice(&nibbles(tilt));
                v
            }
            Command::Home => vec![h, 0x01, 0x06, 0x04],
            Command::Reset => vec![h, 0x01, 0x06, 0x05],
            Command::PositionInquiry => vec![h, 0x09, 0x06, 0x12],
            Command::Cancel(z) => vec![h, 0x20 | (z & 0x0F)],
        };
        p.push(TERMINATOR);
        p
    }

    /// Reads a packet a controller sent (what a simulated camera receives): the command and
    /// the address it was sent to (8 for a broadcast).
    pub fn decode(p: &[u8]) -> Result<(u8, Command), ViscaError> {
        let (h, m) = split(p)?;
        if h & 0xF0 != 0x80 || h & 0x0F == 0 || h & 0x0F > 8 {
            return Err(ViscaError::Header(h));
        }
        let address = h & 0x0F;
        let speed = |m: &[u8]| -> Result<Speed, ViscaError> {
            let (pan, tilt) = (m[3], m[4]);
            if !(1..=PAN_SPEED_MAX).contains(&pan) || !(1..=TILT_SPEED_MAX).contains(&tilt) {
                return Err(ViscaError::Syntax(p.to_vec()));
            }
            Ok(Speed { pan, tilt })
        };
        let c = match m {
            [0x30, 0x01] => Command::AddressSet,
            [0x01, 0x00, 0x01] => Command::IfClear,
            [0x01, 0x06, 0x01, _, _, pc, tc] => Command::Drive(
                speed(m)?,
                Direction::from_codes(*pc, *tc).ok_or_else(|| ViscaError::Syntax(p.to_vec()))?,
            ),
            [0x01, 0x06, kind @ (0x02 | 0x03), _, _, rest @ ..] if rest.len() == 8 => {
                let pan = from_nibbles(&rest[..4]).ok_or_else(|| ViscaError::Syntax(p.to_vec()))?;
                let tilt =
                    from_nibbles(&rest[4..]).ok_or_else(|| ViscaError::Syntax(p.to_vec()))?;
                let s = speed(m)?;
                if *kind == 0x02 {
                    Command::Absolute(s, pan, tilt)
                } else {
                    Command::Relative(s, pan, tilt)
                }
            }
            [0x01, 0x06, 0x04] => Command::Home,
            [0x01, 0x06, 0x05] => Command::Reset,
            [0x09, 0x06, 0x12] => Command::PositionInquiry,
            [k] if k & 0xF0 == 0x20 && matches!(k & 0x0F, 1 | 2) => Command::Cancel(k & 0x0F),
            _ => return Err(ViscaError::Syntax(p.to_vec())),
        };
        Ok((address, c))
    }
}

/// A camera's error codes (`y0 6z ee FF`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorCode {
    /// 02: the packet is not a command the camera knows.
    Syntax,
    /// 03: both sockets are busy.
    BufferFull,
    /// 04: a command was cancelled.
    Cancelled,
    /// 05: no command runs in the socket named.
    NoSocket,
    /// 41: the command cannot run now (e.g. the head is initialising).
    NotExecutable,
    /// Any other code.
    Other(u8),
}

impl ErrorCode {
    fn of(b: u8) -> Self {
        match b {
            0x02 => ErrorCode::Syntax,
            0x03 => ErrorCode::BufferFull,
            0x04 => ErrorCode::Cancelled,
            0x05 => ErrorCode::NoSocket,
            0x41 => ErrorCode::NotExecutable,
            x => ErrorCode::Other(x),
        }
    }

    fn byte(self) -> u8 {
        match self {
            ErrorCode::Syntax => 0x02,
            ErrorCode::BufferFull => 0x03,
            ErrorCode::Cancelled => 0x04,
            ErrorCode::NoSocket => 0x05,
            ErrorCode::NotExecutable => 0x41,
            ErrorCode::Other(x) => x,
        }
    }
}

impl fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ErrorCode::Syntax => write!(f, "syntax error"),
            ErrorCode::BufferFull => write!(f, "command buffer full"),
            ErrorCode::Cancelled => write!(f, "command cancelled"),
            ErrorCode::NoSocket => write!(f, "no socket"),
            ErrorCode::NotExecutable => write!(f, "command not executable"),
            ErrorCode::Other(x) => write!(f, "error {x:#04x}"),
        }
    }
}

/// What a camera sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reply {
    /// The address-set reply: the next free address (`88 30 0n FF`; one camera answers 2).
    AddressSet(u8),
    /// A broadcast IF clear, passed along the chain back to the controller (`88 01 00 01 FF`).
    IfClearEcho,
    /// A command was accepted into socket `z` (`y0 4z FF`).
    Ack(u8),
    /// A command (socket `z`, 0 for IF clear) finished (`y0 5z FF`).
    Completion(u8),
    /// The position inquiry's answer (`y0 50 0w0w0w0w 0z0z0z0z FF`): pan, tilt.
    Position(i16, i16),
    /// An error in socket `z` (0 when no socket applies).
    Error(u8, ErrorCode),
}

impl Reply {
    /// The packet of this reply from camera `address`.
    pub fn encode(&self, address: u8) -> Vec<u8> {
        let y = header_from(address);
        let mut p = match *self {
            Reply::AddressSet(n) => vec![BROADCAST, 0x30, n & 0x0F],
            Reply::IfClearEcho => vec![BROADCAST, 0x01, 0x00, 0x01],
            Reply::Ack(z) => vec![y, 0x40 | (z & 0x0F)],
            Reply::Completion(z) => vec![y, 0x50 | (z & 0x0F)],
            Reply::Position(pan, tilt) => {
                let mut v = vec![y, 0x50];
                v.extend_from_slice(&nibbles(pan));
                v.extend_from_slice(&nibbles(tilt));
                v
            }
            Reply::Error(z, e) => vec![y, 0x60 | (z & 0x0F), e.byte()],
        };
        p.push(TERMINATOR);
        p
    }

    /// Reads a camera's packet: the camera's address and the reply.
    pub fn decode(p: &[u8]) -> Result<(u8, Reply), ViscaError> {
        let (h, m) = split(p)?;
        if h == BROADCAST {
            return match m {
                [0x30, n] if *n <= 0x0F => Ok((8, Reply::AddressSet(*n))),
                [0x01, 0x00, 0x01] => Ok((8, Reply::IfClearEcho)),
                _ => Err(ViscaError::Syntax(p.to_vec())),
            };
        }
        if h & 0x0F != 0 || !(0x90..=0xF0).contains(&h) {
            return Err(ViscaError::Header(h));
        }
        let address = (h >> 4) - 8;
        let r = match m {
            [k] if k & 0xF0 == 0x40 => Reply::Ack(k & 0x0F),
            [k] if k & 0xF0 == 0x50 => Reply::Completion(k & 0x0F),
            [0x50, rest @ ..] if rest.len() == 8 => Reply::Position(
                from_nibbles(&rest[..4]).ok_or_else(|| ViscaError::Syntax(p.to_vec()))?,
                from_nibbles(&rest[4..]).ok_or_else(|| ViscaError::Syntax(p.to_vec()))?,
            ),
            [k, e] if k & 0xF0 == 0x60 => Reply::Error(k & 0x0F, ErrorCode::of(*e)),
            _ => return Err(ViscaError::Syntax(p.to_vec())),
        };
        Ok((address, r))
    }
}

/// A packet that is not VISCA.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ViscaError {
    /// Too short, too long, or not ended by `FF`.
    #[error("not a VISCA packet (3 to 16 bytes ending in FF): {0:02X?}")]
    Framing(Vec<u8>),
    /// A header byte that no sender uses.
    #[error("VISCA header {0:#04x} is neither a controller's (8x) nor a camera's (y0)")]
    Header(u8),
    /// A well-framed packet that means nothing.
    #[error("VISCA packet {0:02X?} is no command or reply this driver knows")]
    Syntax(Vec<u8>),
}

/// Header and message of a framed packet.
fn split(p: &[u8]) -> Result<(u8, &[u8]), ViscaError> {
    if p.len() < 3 || p.len() > MAX_PACKET || p[p.len() - 1] != TERMINATOR {
        return Err(ViscaError::Framing(p.to_vec()));
    }
    let m = &p[1..p.len() - 1];
    if m.contains(&TERMINATOR) {
        return Err(ViscaError::Framing(p.to_vec()));
    }
    Ok((p[0], m))
}

/// Cuts a byte stream into packets at each `FF`. Bytes that run past the longest packet
/// without a terminator are dropped (counted), so noise on the line cannot grow the buffer;
/// a header byte (bit 7 set) in the middle of a packet starts a new one, as a camera does.
#[derive(Debug, Default)]
pub struct Splitter {
    buf: Vec<u8>,
    /// Bytes thrown away as not part of any packet.
    pub discarded: u64,
}

impl Splitter {
    /// Feeds `bytes`; calls `packet` with every complete packet (terminator included).
    pub fn feed(&mut self, bytes: &[u8], mut packet: impl FnMut(&[u8])) {
        for &b in bytes {
            if self.buf.is_empty() && b & 0x80 == 0 {
                // a packet starts with a header byte: anything else is line noise
                self.discarded += 1;
                continue;
            }
            if b & 0x80 != 0 && b != TERMINATOR && !self.buf.is_empty() {
                // message bytes are below 80: a header here means the last packet was cut
                self.discarded += self.buf.len() as u64;
                self.buf.clear();
            }
            self.buf.push(b);
            if b == TERMINATOR {
                packet(&self.buf);
                self.buf.clear();
            } else if self.buf.len() >= MAX_PACKET {
                self.discarded += self.buf.len() as u64;
                self.buf.clear();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    // the byte sequences of the EVI-D30's command list, camera 1
    #[test]
    fn commands_are_the_documented_bytes() {
        let kat: [(Command, &[u8]); 11] = [
            (Command::AddressSet, &[0x88, 0x30, 0x01, 0xFF]),
            (Command::IfClear, &[0x81, 0x01, 0x00, 0x01, 0xFF]),
            (
                Command::Drive(Speed::new(0x18, 0x14), Direction::Up),
                &[0x81, 0x01, 0x06, 0x01, 0x18, 0x14, 0x03, 0x01, 0xFF],
            ),
            (
                Command::Drive(Speed::new(1, 1), Direction::Left),
                &[0x81, 0x01, 0x06, 0x01, 0x01, 0x01, 0x01, 0x03, 0xFF],
            ),
            (
                Command::Drive(Speed::new(5, 5), Direction::Stop),
                &[0x81, 0x01, 0x06, 0x01, 0x05, 0x05, 0x03, 0x03, 0xFF],
            ),
            // pan −880 (FC90, fully left), tilt +300 (012C, fully up)
            (
                Command::Absolute(Speed::new(0x18, 0x14), -880, 300),
                &[
                    0x81, 0x01, 0x06, 0x02, 0x18, 0x14, 0x0F, 0x0C, 0x09, 0x00, 0x00, 0x01, 0x02,
                    0x0C, 0xFF,
                ],
            ),
            (
                Command::Relative(Speed::new(2, 3), 16, -1),
                &[
                    0x81, 0x01, 0x06, 0x03, 0x02, 0x03, 0x00, 0x00, 0x01, 0x00, 0x0F, 0x0F, 0x0F,
                    0x0F, 0xFF,
                ],
            ),
            (Command::Home, &[0x81, 0x01, 0x06, 0x04, 0xFF]),
            (Command::Reset, &[0x81, 0x01, 0x06, 0x05, 0xFF]),
            (Command::PositionInquiry, &[0x81, 0x09, 0x06, 0x12, 0xFF]),
            (Command::Cancel(2), &[0x81, 0x22, 0xFF]),
        ];
        for (c, bytes) in kat {
            assert_eq!(c.encode(1), bytes, "{c:?}");
            let (addr, back) = Command::decode(bytes).unwrap();
            assert_eq!(back, c);
            assert_eq!(addr, if c == Command::AddressSet { 8 } else { 1 });
        }
        // camera 2's header
        assert_eq!(Command::Home.encode(2)[0], 0x82);
    }

    #[test]
    fn replies_are_the_documented_bytes() {
        let kat: [(Reply, &[u8]); 8] = [
            (Reply::AddressSet(2), &[0x88, 0x30, 0x02, 0xFF]),
            (Reply::IfClearEcho, &[0x88, 0x01, 0x00, 0x01, 0xFF]),
            (Reply::Ack(1), &[0x90, 0x41, 0xFF]),
            (Reply::Completion(2), &[0x90, 0x52, 0xFF]),
            (Reply::Completion(0), &[0x90, 0x50, 0xFF]),
            (
                Reply::Position(880, -300),
                &[
                    0x90, 0x50, 0x00, 0x03, 0x07, 0x00, 0x0F, 0x0E, 0x0D, 0x04, 0xFF,
                ],
            ),
            (
                Reply::Error(0, ErrorCode::Syntax),
                &[0x90, 0x60, 0x02, 0xFF],
            ),
            (
                Reply::Error(1, ErrorCode::NotExecutable),
                &[0x90, 0x61, 0x41, 0xFF],
            ),
        ];
        for (r, bytes) in kat {
            assert_eq!(r.encode(1), bytes, "{r:?}");
            let (addr, back) = Reply::decode(bytes).unwrap();
            assert_eq!(back, r);
            let broadcast = matches!(r, Reply::AddressSet(_) | Reply::IfClearEcho);
            assert_eq!(addr, if broadcast { 8 } else { 1 });
        }
        assert_eq!(
            Reply::decode(&[0x90, 0x60, 0x03, 0xFF]).unwrap().1,
            Reply::Error(0, ErrorCode::BufferFull)
        );
        assert_eq!(
            Reply::decode(&[0xA0, 0x62, 0x04, 0xFF]).unwrap(),
            (2, Reply::Error(2, ErrorCode::Cancelled))
        );
    }

    #[test]
    fn the_heads_units_and_speeds_are_the_d30s() {
        use evi_d30::*;
        assert_eq!(pan_deg(-880), -100.0);
        assert_eq!(tilt_deg(300), 25.0);
        // 88 units are 10° of pan (the manual's relative-step example)
        assert!((pan_deg(88) - 10.0).abs() < 1e-12);
        assert_eq!(pan_units(45.0), 396);
        assert_eq!(pan_units(500.0), PAN_LIMIT);
        assert_eq!(tilt_units(-90.0), -TILT_LIMIT);
        assert_eq!(pan_units(f64::NAN), 0);
        assert_eq!(pan_speed_deg_s(0x18), 80.0);
        assert_eq!(tilt_speed_deg_s(0x14), 50.0);
        assert!((pan_speed_deg_s(1) - 3.333).abs() < 1e-3);
        assert_eq!(tilt_speed_deg_s(0), 2.5);
    }

    #[test]
    fn nonsense_is_refused_naming_the_bytes() {
        for bad in [
            &[0x81u8, 0x01][..],
            &[0x81, 0x01, 0x06, 0x04][..],
            &[0x81, 0xFF, 0x06, 0xFF][..],
            &[0x81; 17][..],
        ] {
            assert!(
                matches!(Command::decode(bad), Err(ViscaError::Framing(_))),
                "{bad:02X?}"
            );
        }
        // a speed out of range, a direction code that does not exist, a nibble above 0F
        for bad in [
            &[0x81u8, 0x01, 0x06, 0x01, 0x19, 0x01, 0x03, 0x03, 0xFF][..],
            &[0x81, 0x01, 0x06, 0x01, 0x01, 0x01, 0x04, 0x03, 0xFF][..],
            &[
                0x81, 0x01, 0x06, 0x02, 0x01, 0x01, 0x10, 0, 0, 0, 0, 0, 0, 0, 0xFF,
            ][..],
        ] {
            let e = Command::decode(bad).unwrap_err();
            assert!(matches!(e, ViscaError::Syntax(_)), "{bad:02X?}: {e}");
            assert!(e.to_string().contains("81"), "{e}");
        }
        assert!(matches!(
            Reply::decode(&[0x91, 0x41, 0xFF]),
            Err(ViscaError::Header(0x91))
        ));
        assert!(matches!(
            Command::decode(&[0x90, 0x41, 0xFF]),
            Err(ViscaError::Header(0x90))
        ));
    }

    #[test]
    fn the_splitter_finds_packets_in_noise_and_never_grows() {
        let mut s = Splitter::default();
        let mut got = Vec::new();
        let mut stream = vec![0x00, 0x12];
        stream.extend(Reply::Ack(1).encode(1));
        stream.extend([0x90; 20]);
        stream.extend(Reply::Position(5, -5).encode(1));
        s.feed(&stream[..7], |p| got.push(p.to_vec()));
        s.feed(&stream[7..], |p| got.push(p.to_vec()));
        assert_eq!(got.len(), 2, "{got:02X?}");
        assert_eq!(Reply::decode(&got[0]).unwrap().1, Reply::Ack(1));
        assert_eq!(Reply::decode(&got[1]).unwrap().1, Reply::Position(5, -5));
        // two noise bytes, then twenty cut packets (each a lone header)
        assert_eq!(s.discarded, 2 + 20);
    }

    proptest! {
        #[test]
        fn positions_round_trip(pan in any::<i16>(), tilt in any::<i16>(), ps in 1u8..=0x18, ts in 1u8..=0x14) {
            let c = Command::Absolute(Speed::new(ps, ts), pan, tilt);
            prop_assert_eq!(Command::decode(&c.encode(3)).unwrap(), (3, c));
            let r = Reply::Position(pan, tilt);
            prop_assert_eq!(Reply::decode(&r.encode(3)).unwrap(), (3, r));
        }

        #[test]
        fn any_bytes_decode_or_are_refused_never_a_panic(bytes in proptest::collection::vec(any::<u8>(), 0..40)) {
            let _ = Command::decode(&bytes);
            let _ = Reply::decode(&bytes);
            let mut s = Splitter::default();
            s.feed(&bytes, |p| {
                assert!(p.len() <= MAX_PACKET && p.ends_with(&[TERMINATOR]));
                let _ = Reply::decode(p);
            });
        }
    }
}
