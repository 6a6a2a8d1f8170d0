//! The 33-byte rmw_zenoh attachment carried by every sample (interop.md §1.4).
//!
//! rmw_zenoh ≥ Jazzy 0.2.4 builds it with the zenoh-ext serializer as `(i64 seq, i64 ts, [u8; 16])`;
//! zenoh-ext writes integers as fixed-width little endian and arrays with a LEB128 length prefix,
//! so the layout is fixed:
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 8 | sequence number, i64 LE, 1 for the first sample of a publisher |
//! | 8 | 8 | source timestamp, i64 LE, ns since the UNIX epoch |
//! | 16 | 1 | GID length (VarInt), always `0x10` |
//! | 17 | 16 | publisher GID |
//!
//! Hand-written rather than pulling zenoh-ext: the format is 33 fixed bytes and zenoh-ext would
//! add a second copy of zenoh's feature set to the build.

use thiserror::Error;

/// Attachment size in bytes.
pub const ATTACHMENT_LEN: usize = 33;
/// Size of a ROS 2 GID (`RMW_GID_STORAGE_SIZE` since Iron).
pub const GID_LEN: usize = 16;

/// Why an attachment was rejected.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[non_exhaustive]
pub enum AttachmentError {
    /// The attachment is not 33 bytes long (e.g. the pre-0.2.4 key/value format).
    #[error("attachment is {len} bytes, expected {ATTACHMENT_LEN}")]
    WrongLength {
        /// length found
        len: usize,
    },
    /// The GID length prefix is not 16.
    #[error("attachment GID length prefix is {len}, expected {GID_LEN}")]
    BadGidLength {
        /// prefix byte found
        len: u8,
    },
}

/// Per-sample metadata as rmw_zenoh exchanges it (`rmw_message_info_t` on the receiving side).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Attachment {
    /// publication sequence number, 1 for a publisher's first sample, +1 per sample
    pub sequence_number: i64,
    /// source timestamp, nanoseconds since the UNIX epoch
    pub source_timestamp_ns: i64,
    /// GID of the publisher
    pub source_gid: [u8; GID_LEN],
}

impl Attachment {
    /// The 33 wire bytes.
    pub fn encode(&self) -> [u8; ATTACHMENT_LEN] {
        let mut out = [0u8; ATTACHMENT_LEN];
        out[0..8].copy_from_slice(&self.sequence_number.to_le_bytes());
        out[8..16].copy_from_slice(&self.source_timestamp_ns.to_le_bytes());
        out[16] = GID_LEN as u8;
        out[17..].copy_from_slice(&self.source_gid);
        out
    }

    /// Parse the 33 wire bytes; anything else is an error, never a panic.
    pub fn parse(bytes: &[u8]) -> Result<Self, AttachmentError> {
        let bytes: &[u8; ATTACHMENT_LEN] =
            bytes.try_into().map_err(|_| AttachmentError::WrongLength { len: bytes.len() })?;
        if bytes[16] != GID_LEN as u8 {
            return Err(AttachmentError::BadGidLength { len: bytes[16] });
        }
        let mut seq = [0u8; 8];
        seq.copy_from_slice(&bytes[0..8]);
        let mut ts = [0u8; 8];
        ts.copy_from_slice(&bytes[8..16]);
        let mut source_gid = [0u8; GID_LEN];
        source_gid.copy_from_slice(&bytes[17..]);
        Ok(Self {
            sequence_number: i64::from_le_bytes(seq),
            source_timestamp_ns: i64::from_le_bytes(ts),
            source_gid,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// interop.md §1.4: zenoh_ext::ZSerializer output for `(7i64, ts, [0xAB; 16])`.
    #[rustfmt::skip]
    const GOLDEN: [u8; 33] = [
        0x07, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
        0x15, 0xcd, 0x85, 0x3d, 0xfe, 0x9c, 0x97, 0x17,
        0x10,
        0xab, 0xab, 0xab, 0xab, 0xab, 0xab, 0xab, 0xab,
        0xab, 0xab, 0xab, 0xab, 0xab, 0xab, 0xab, 0xab,
    ];
    const GOLDEN_TS_NS: i64 = i64::from_le_bytes([0x15, 0xcd, 0x85, 0x3d, 0xfe, 0x9c, 0x97, 0x17]);

    #[test]
    fn golden_vector_encodes_and_parses() {
        let a = Attachment { sequence_number: 7, source_timestamp_ns: GOLDEN_TS_NS, source_gid: [0xAB; 16] };
        assert_eq!(a.encode(), GOLDEN);
        assert_eq!(Attachment::parse(&GOLDEN).unwrap(), a);
        // the timestamp is a plausible 2023 epoch time, i.e. the vector is what we think it is
        assert!((1_600_000_000_000_000_000..1_800_000_000_000_000_000).contains(&GOLDEN_TS_NS));
    }

    #[test]
    fn round_trip_extremes() {
        for (seq, ts) in [(1, 0), (i64::MAX, i64::MIN), (-1, 1)] {
            let gid: [u8; 16] = core::array::from_fn(|i| i as u8);
            let a = Attachment { sequence_number: seq, source_timestamp_ns: ts, source_gid: gid };
            assert_eq!(Attachment::parse(&a.encode()).unwrap(), a);
        }
    }

    #[test]
    fn rejects_wrong_lengths() {
        for len in [0, 1, 17, 32, 34, 64] {
            let bytes = vec![0x10; len];
            assert_eq!(Attachment::parse(&bytes), Err(AttachmentError::WrongLength { len }));
        }
    }

    #[test]
    fn rejects_gid_length_other_than_16() {
        let mut bytes = GOLDEN;
        // 24 would be the pre-Iron RMW_GID_STORAGE_SIZE
        bytes[16] = 24;
        assert_eq!(Attachment::parse(&bytes), Err(AttachmentError::BadGidLength { len: 24 }));
    }
}
