//! CRC-8/DVB-S2 (polynomial 0xD5, init 0, no reflection, no final XOR): the checksum of both
//! MSP v2 and CRSF frames.

const fn table() -> [u8; 256] {
    let mut t = [0u8; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u8;
        let mut b = 0;
        while b < 8 {
            c = if c & 0x80 != 0 {
                (c << 1) ^ 0xD5
            } else {
                c << 1
            };
            b += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
}

static TABLE: [u8; 256] = table();

/// CRC-8/DVB-S2 of `data`.
pub fn crc8_dvb_s2(data: &[u8]) -> u8 {
    data.iter().fold(0u8, |crc, &b| TABLE[(crc ^ b) as usize])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn catalogue_check_value() {
        // the CRC catalogue's check value of CRC-8/DVB-S2 over "123456789"
        assert_eq!(crc8_dvb_s2(b"123456789"), 0xBC);
        assert_eq!(crc8_dvb_s2(&[]), 0);
    }

    #[test]
    fn table_matches_the_bitwise_definition() {
        for b in 0..=255u8 {
            let mut c = b;
            for _ in 0..8 {
                c = if c & 0x80 != 0 {
                    (c << 1) ^ 0xD5
                } else {
                    c << 1
                };
            }
            assert_eq!(crc8_dvb_s2(&[b]), c);
        }
    }
}
