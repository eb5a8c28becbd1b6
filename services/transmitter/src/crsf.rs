//! CRSF RC-channels frames (type 0x16) for a radio module at 420 000 baud.
//!
//! Frame: address 0xC8, length (type + payload + CRC = 24), type 0x16, 22 bytes of payload
//! holding 16 channels of 11 bits each packed little-endian (channel 0 in the lowest bits),
//! CRC-8/DVB-S2 over type and payload. Channel values are CRSF ticks: 992 is centre
//! (1500 µs), ticks = (µs − 1500)·8/5 + 992, 172..=1811 ↔ 988..=2012 µs.

use crate::crc::crc8_dvb_s2;

/// Flight-controller address (sync byte).
pub const ADDRESS_FC: u8 = 0xC8;
/// RC channels packed.
pub const TYPE_RC_CHANNELS: u8 = 0x16;
/// Bytes of a whole RC-channels frame.
pub const FRAME_LEN: usize = 26;
/// CRSF's baud rate.
pub const BAUD: u32 = 420_000;

/// µs → CRSF ticks, clamped to the 11-bit range CRSF uses (172..=1811).
pub fn ticks_from_us(us: u16) -> u16 {
    let t = (i32::from(us) - 1500) * 8 / 5 + 992;
    t.clamp(172, 1811) as u16
}

/// CRSF ticks → µs.
pub fn us_from_ticks(t: u16) -> u16 {
    ((i32::from(t) - 992) * 5 / 8 + 1500) as u16
}

/// Encodes 16 channels (ticks, 11 bits used) as a complete frame.
pub fn encode(channels: &[u16; 16]) -> [u8; FRAME_LEN] {
    let mut f = [0u8; FRAME_LEN];
    f[0] = ADDRESS_FC;
    f[1] = 24;
    f[2] = TYPE_RC_CHANNELS;
    let mut acc: u32 = 0;
    let mut nbits = 0;
    let mut i = 3;
    for &c in channels {
        acc |= u32::from(c & 0x7FF) << nbits;
        nbits += 11;
        while nbits >= 8 {
            f[i] = acc as u8;
            i += 1;
            acc >>= 8;
            nbits -= 8;
        }
    }
    f[25] = crc8_dvb_s2(&f[2..25]);
    f
}

/// Errors of decoding a frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CrsfError {
    /// Not an RC-channels frame of the right length.
    #[error("not a CRSF RC-channels frame")]
    NotRcChannels,
    /// CRC mismatch.
    #[error("CRC mismatch")]
    Crc,
}

/// Decodes a complete frame back to its 16 channels.
pub fn decode(f: &[u8]) -> Result<[u16; 16], CrsfError> {
    if f.len() < FRAME_LEN || f[1] != 24 || f[2] != TYPE_RC_CHANNELS {
        return Err(CrsfError::NotRcChannels);
    }
    if crc8_dvb_s2(&f[2..25]) != f[25] {
        return Err(CrsfError::Crc);
    }
    let mut out = [0u16; 16];
    for (k, o) in out.iter_mut().enumerate() {
        let bit = k * 11;
        let mut v = 0u32;
        for b in 0..11 {
            let pos = bit + b;
            let byte = f[3 + pos / 8];
            v |= u32::from((byte >> (pos % 8)) & 1) << b;
        }
        *o = v as u16;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn all_centre_frame_known_answer() {
        let f = encode(&[992; 16]);
        let payload = [
            0xE0, 0x03, 0x1F, 0xF8, 0xC0, 0x07, 0x3E, 0xF0, 0x81, 0x0F, 0x7C, 0xE0, 0x03, 0x1F,
            0xF8, 0xC0, 0x07, 0x3E, 0xF0, 0x81, 0x0F, 0x7C,
        ];
        assert_eq!(&f[..3], &[0xC8, 24, 0x16]);
        assert_eq!(&f[3..25], &payload);
        assert_eq!(f[25], 0xAD);
    }

    #[test]
    fn tick_mapping_end_points() {
        assert_eq!(ticks_from_us(1500), 992);
        assert_eq!(ticks_from_us(1000), 192);
        assert_eq!(ticks_from_us(2000), 1792);
        assert_eq!(ticks_from_us(0), 172);
        assert_eq!(us_from_ticks(992), 1500);
    }

    proptest! {
        #[test]
        fn round_trip(ch in proptest::array::uniform16(0u16..2048)) {
            let f = encode(&ch);
            prop_assert_eq!(decode(&f).unwrap(), ch);
        }
    }
}
