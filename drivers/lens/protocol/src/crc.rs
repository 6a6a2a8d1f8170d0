//! CRC-16/ARC, the checksum of every LD4 frame except the handshake (hardware.md §1.3).
//!
//! Polynomial 0x8005 reflected (0xA001 in the right-shift form), init 0x0000, xorout 0x0000. The
//! manual calls it "CRC-16-IBM". It is appended low byte first. Running the CRC over a payload
//! followed by its own CRC bytes (low, high) gives 0, which is how received frames are checked.

/// Reflected polynomial of CRC-16/ARC.
const POLY_REFLECTED: u16 = 0xA001;

/// The CRC table, built at compile time (one entry per byte value).
const TABLE: [u16; 256] = build_table();

const fn build_table() -> [u16; 256] {
    let mut table = [0u16; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = i as u16;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 1 != 0 { (crc >> 1) ^ POLY_REFLECTED } else { crc >> 1 };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
}

/// Feeds one byte into a running CRC-16/ARC.
#[inline]
pub const fn crc16_update(crc: u16, byte: u8) -> u16 {
    (crc >> 8) ^ TABLE[((crc ^ byte as u16) & 0xFF) as usize]
}

/// CRC-16/ARC of `bytes` (init 0).
pub fn crc16(bytes: &[u8]) -> u16 {
    bytes.iter().fold(0, |crc, &b| crc16_update(crc, b))
}

/// The two CRC bytes as they go on the wire: low byte first.
pub fn crc16_bytes(bytes: &[u8]) -> [u8; 2] {
    crc16(bytes).to_le_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bit-by-bit reference, written from the definition rather than the table.
    fn crc16_bitwise(bytes: &[u8]) -> u16 {
        let mut crc = 0u16;
        for &b in bytes {
            crc ^= u16::from(b);
            for _ in 0..8 {
                crc = if crc & 1 != 0 { (crc >> 1) ^ POLY_REFLECTED } else { crc >> 1 };
            }
        }
        crc
    }

    #[test]
    fn check_value_of_123456789() {
        assert_eq!(crc16(b"123456789"), 0xBB3D);
        assert_eq!(crc16_bitwise(b"123456789"), 0xBB3D);
    }

    #[test]
    fn empty_input_is_zero() {
        assert_eq!(crc16(&[]), 0);
    }

    #[test]
    fn table_matches_bitwise_on_every_single_byte() {
        for b in 0..=255u8 {
            assert_eq!(crc16(&[b]), crc16_bitwise(&[b]), "byte {b:#04x}");
        }
    }

    #[test]
    fn residue_of_frame_with_its_crc_is_zero() {
        let payload = b"PwDA\x01\x2c\x00\x00";
        let mut frame = payload.to_vec();
        frame.extend_from_slice(&crc16_bytes(payload));
        assert_eq!(crc16(&frame), 0);
    }

    mod proptests {
        use super::*;
        use proptest::prelude::*;

        proptest! {
            #[test]
            fn table_matches_bitwise(bytes in proptest::collection::vec(any::<u8>(), 0..64)) {
                prop_assert_eq!(crc16(&bytes), crc16_bitwise(&bytes));
            }

            #[test]
            fn residue_is_zero(bytes in proptest::collection::vec(any::<u8>(), 0..64)) {
                let mut frame = bytes.clone();
                frame.extend_from_slice(&crc16_bytes(&bytes));
                prop_assert_eq!(crc16(&frame), 0);
            }

            #[test]
            fn any_single_bit_flip_is_detected(
                bytes in proptest::collection::vec(any::<u8>(), 1..32),
                bit in any::<proptest::sample::Index>(),
            ) {
                let mut frame = bytes.clone();
                frame.extend_from_slice(&crc16_bytes(&bytes));
                let bit = bit.index(frame.len() * 8);
                frame[bit / 8] ^= 1 << (bit % 8);
                prop_assert_ne!(crc16(&frame), 0);
            }
        }
    }
}
