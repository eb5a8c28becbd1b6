//! MultiWii Serial Protocol requests, v1 and v2, and MSP_SET_RAW_RC (id 200).
//!
//! - v1: `$M<`, payload size (u8), command (u8), payload, checksum = XOR of size, command
//!   and payload bytes.
//! - v2: `$X<`, flag (u8), command (u16 LE), payload size (u16 LE), payload, CRC-8/DVB-S2 over
//!   flag … payload.
//!
//! MSP_SET_RAW_RC's payload is the channels as little-endian u16 microseconds. Replies have
//! `>` where requests have `<`, and `!` when the flight controller refused the command.
//!
//! ```
//! let mut f = Vec::new();
//! dualcam_msp::encode_v1(dualcam_msp::MSP_API_VERSION as u8, &[], &mut f);
//! assert_eq!(f, b"$M<\x00\x01\x01");
//! ```

pub mod crc;

use crc::crc8_dvb_s2;

/// MSP_API_VERSION: protocol and API version.
pub const MSP_API_VERSION: u16 = 1;
/// MSP_RC: the channels the flight controller reads, u16 µs each.
pub const MSP_RC: u16 = 105;
/// MSP_ATTITUDE: roll, pitch (0.1°), yaw (°), i16 each.
pub const MSP_ATTITUDE: u16 = 108;
/// MSP_MOTOR: the motor outputs, u16 µs each.
pub const MSP_MOTOR: u16 = 104;
/// MSP_STATUS_EX: cycle time, sensors, flight-mode boxes, arming-disable flags.
pub const MSP_STATUS_EX: u16 = 150;

/// MSP_SET_RAW_RC.
pub const MSP_SET_RAW_RC: u16 = 200;
/// Most channels one MSP_SET_RAW_RC carries here.
pub const MAX_CHANNELS: usize = 16;

/// Errors of decoding a frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Fewer bytes than the frame needs.
    #[error("frame truncated")]
    Truncated,
    /// Not `$M<` or `$X<`.
    #[error("bad preamble")]
    Preamble,
    /// Checksum or CRC mismatch.
    #[error("checksum mismatch: computed {computed:#04x}, frame says {found:#04x}")]
    Checksum { computed: u8, found: u8 },
    /// The flight controller answered `!`: it does not know or refused the command.
    #[error("the flight controller refused MSP command {0}")]
    Refused(u16),
}

/// Encodes an MSP v1 request into `out` (cleared first). v1 carries at most 255 payload bytes
/// and command ids below 256.
pub fn encode_v1(cmd: u8, payload: &[u8], out: &mut Vec<u8>) {
    out.clear();
    let size = payload.len().min(255) as u8;
    out.extend_from_slice(b"$M<");
    out.push(size);
    out.push(cmd);
    out.extend_from_slice(&payload[..size as usize]);
    let ck = payload[..size as usize]
        .iter()
        .fold(size ^ cmd, |a, b| a ^ b);
    out.push(ck);
}

/// Encodes an MSP v2 request into `out` (cleared first).
pub fn encode_v2(cmd: u16, payload: &[u8], out: &mut Vec<u8>) {
    out.clear();
    let size = payload.len().min(u16::MAX as usize) as u16;
    out.extend_from_slice(b"$X<");
    out.push(0); // flag
    out.extend_from_slice(&cmd.to_le_bytes());
    out.extend_from_slice(&size.to_le_bytes());
    out.extend_from_slice(&payload[..size as usize]);
    let crc = crc8_dvb_s2(&out[3..]);
    out.push(crc);
}

/// The MSP_SET_RAW_RC payload for `channels` (µs), at most [`MAX_CHANNELS`].
pub fn raw_rc_payload(channels: &[u16], out: &mut Vec<u8>) {
    out.clear();
    for c in channels.iter().take(MAX_CHANNELS) {
        out.extend_from_slice(&c.to_le_bytes());
    }
}

/// A decoded MSP request: (command, payload, total length consumed).
pub fn decode(frame: &[u8]) -> Result<(u16, Vec<u8>, usize), DecodeError> {
    decode_as(frame, b'<')
}

/// A decoded MSP reply (`>`; `!` is [`DecodeError::Refused`]): (command, payload, total
/// length consumed).
pub fn decode_reply(frame: &[u8]) -> Result<(u16, Vec<u8>, usize), DecodeError> {
    match decode_as(frame, b'!') {
        Ok((cmd, _, _)) => Err(DecodeError::Refused(cmd)),
        Err(DecodeError::Preamble) => decode_as(frame, b'>'),
        Err(e) => Err(e),
    }
}

fn decode_as(frame: &[u8], dir: u8) -> Result<(u16, Vec<u8>, usize), DecodeError> {
    if frame.len() < 3 {
        return Err(DecodeError::Truncated);
    }
    match (&frame[..2], frame[2] == dir) {
        (_, false) => Err(DecodeError::Preamble),
        (b"$M", true) => {
            if frame.len() < 6 {
                return Err(DecodeError::Truncated);
            }
            let size = frame[3] as usize;
            let cmd = frame[4];
            let end = 5 + size;
            if frame.len() < end + 1 {
                return Err(DecodeError::Truncated);
            }
            let computed = frame[5..end].iter().fold(frame[3] ^ cmd, |a, b| a ^ b);
            if computed != frame[end] {
                return Err(DecodeError::Checksum {
                    computed,
                    found: frame[end],
                });
            }
            Ok((u16::from(cmd), frame[5..end].to_vec(), end + 1))
        }
        (b"$X", true) => {
            if frame.len() < 9 {
                return Err(DecodeError::Truncated);
            }
            let cmd = u16::from_le_bytes([frame[4], frame[5]]);
            let size = u16::from_le_bytes([frame[6], frame[7]]) as usize;
            let end = 8 + size;
            if frame.len() < end + 1 {
                return Err(DecodeError::Truncated);
            }
            let computed = crc8_dvb_s2(&frame[3..end]);
            if computed != frame[end] {
                return Err(DecodeError::Checksum {
                    computed,
                    found: frame[end],
                });
            }
            Ok((cmd, frame[8..end].to_vec(), end + 1))
        }
        _ => Err(DecodeError::Preamble),
    }
}

/// Channels of an MSP_SET_RAW_RC payload.
pub fn raw_rc_channels(payload: &[u8]) -> Vec<u16> {
    payload
        .chunks_exact(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn v1_known_answer() {
        // MSP_SET_RAW_RC, four channels 1500, 1500, 1000, 2000 µs, written out by hand from
        // the protocol definition
        let mut payload = Vec::new();
        raw_rc_payload(&[1500, 1500, 1000, 2000], &mut payload);
        assert_eq!(payload, [0xDC, 0x05, 0xDC, 0x05, 0xE8, 0x03, 0xD0, 0x07]);
        let mut f = Vec::new();
        encode_v1(200, &payload, &mut f);
        // checksum: 0x08 ^ 0xC8 ^ 0xDC^0x05^0xDC^0x05 ^ 0xE8^0x03 ^ 0xD0^0x07
        let ck = 0x08 ^ 0xC8 ^ 0xE8 ^ 0x03 ^ 0xD0 ^ 0x07;
        assert_eq!(
            f,
            [
                b'$', b'M', b'<', 0x08, 0xC8, 0xDC, 0x05, 0xDC, 0x05, 0xE8, 0x03, 0xD0, 0x07, ck
            ]
        );
        let (cmd, p, n) = decode(&f).unwrap();
        assert_eq!((cmd, p, n), (200, payload, f.len()));
    }

    #[test]
    fn v2_known_answer() {
        let mut f = Vec::new();
        encode_v2(200, &[0xDC, 0x05], &mut f);
        let body = [0x00, 0xC8, 0x00, 0x02, 0x00, 0xDC, 0x05];
        assert_eq!(&f[..3], b"$X<");
        assert_eq!(&f[3..10], &body);
        assert_eq!(f[10], crc8_dvb_s2(&body));
        assert_eq!(decode(&f).unwrap().0, 200);
    }

    #[test]
    fn replies_decode_and_refusals_are_errors() {
        // MSP_API_VERSION's reply as Betaflight 4.6 sends it: protocol 0, API 1.47
        let reply = [b'$', b'M', b'>', 3, 1, 0, 1, 47, 3 ^ 1 ^ 1 ^ 47];
        assert_eq!(decode_reply(&reply).unwrap(), (1, vec![0, 1, 47], 9));
        assert_eq!(decode(&reply), Err(DecodeError::Preamble));
        let refused = [b'$', b'M', b'!', 0, 250, 250];
        assert_eq!(decode_reply(&refused), Err(DecodeError::Refused(250)));
        assert_eq!(decode_reply(&reply[..6]), Err(DecodeError::Truncated));
    }

    #[test]
    fn corrupt_frames_are_refused() {
        let mut f = Vec::new();
        encode_v2(200, &[1, 2, 3, 4], &mut f);
        f[9] ^= 0x40;
        assert!(matches!(decode(&f), Err(DecodeError::Checksum { .. })));
        assert_eq!(decode(&f[..5]), Err(DecodeError::Truncated));
        assert_eq!(decode(b"$Q<\x00\x00\x00"), Err(DecodeError::Preamble));
    }
}
