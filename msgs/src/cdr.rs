//! XCDR1 little-endian codec as ROS 2 (FastCDR, `DDS_CDR`) writes it.
//!
//! Hand-written rather than built on the `cdr` crate: decoding here must be total (every length is
//! checked against the bytes left before anything is allocated), `uint8[]` payloads of 4.5 MB raw
//! frames must be a single `memcpy` each way, and alignment must be measured from the first byte
//! after the 4-byte encapsulation header exactly as FastCDR does. Byte-identity with ROS 2 is pinned
//! by golden vectors produced by the Python `rosbags` serializer (see `msgs/tests/golden.rs`).

use thiserror::Error;

/// Encapsulation header for CDR little endian, options 0 (`00 01 00 00`).
pub const ENCAPSULATION_CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// Encapsulation header for CDR big endian (accepted only to report it clearly).
pub const ENCAPSULATION_CDR_BE: [u8; 4] = [0x00, 0x00, 0x00, 0x00];

/// Why a CDR payload could not be decoded. Offsets are byte offsets into the whole payload,
/// encapsulation header included.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[non_exhaustive]
pub enum CdrError {
    /// The payload is shorter than the 4-byte encapsulation header.
    #[error("payload of {len} bytes is shorter than the 4-byte CDR encapsulation header")]
    MissingHeader {
        /// payload length in bytes
        len: usize,
    },
    /// The encapsulation header names a representation this codec does not read.
    #[error("unsupported CDR encapsulation {found:02x?} (expected CDR little endian 00 01 00 00)")]
    UnsupportedEncapsulation {
        /// the four header bytes found
        found: [u8; 4],
    },
    /// The payload ended inside a field.
    #[error("payload truncated at byte {offset} while reading {what}: needed {needed} more bytes")]
    Truncated {
        /// offset where the read started
        offset: usize,
        /// how many bytes were missing
        needed: usize,
        /// which field was being read
        what: &'static str,
    },
    /// A length prefix claims more elements than the remaining bytes could hold.
    #[error("length prefix {count} at byte {offset} for {what} exceeds the {remaining} bytes left")]
    LengthTooLarge {
        /// claimed element count
        count: u64,
        /// offset of the prefix
        offset: usize,
        /// bytes left after the prefix
        remaining: usize,
        /// which field was being read
        what: &'static str,
    },
    /// A string has length 0 (ROS 2 always counts the terminating NUL) or lacks its NUL.
    #[error("string at byte {offset} is not NUL-terminated (length prefix {len})")]
    BadString {
        /// offset of the length prefix
        offset: usize,
        /// length prefix value
        len: u32,
    },
    /// A string is not valid UTF-8.
    #[error("string at byte {offset} is not valid UTF-8")]
    InvalidUtf8 {
        /// offset of the string bytes
        offset: usize,
    },
    /// A bool byte other than 0 or 1.
    #[error("bool at byte {offset} has value {value} (must be 0 or 1)")]
    InvalidBool {
        /// offset
        offset: usize,
        /// the byte found
        value: u8,
    },
    /// Bytes left over after the message (ROS 2 adds no trailing padding beyond alignment 8).
    #[error("{extra} trailing bytes after the message ended at byte {offset}")]
    TrailingBytes {
        /// where the message ended
        offset: usize,
        /// how many bytes followed
        extra: usize,
    },
    /// A value violates a constraint of the message definition (e.g. a fixed-size field).
    #[error("invalid value for {what} at byte {offset}: {reason}")]
    InvalidValue {
        /// offset
        offset: usize,
        /// field
        what: &'static str,
        /// why
        reason: String,
    },
}

/// Serializer into a growable buffer. Alignment origin is the first byte after the header.
#[derive(Debug, Default)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl CdrWriter {
    /// A writer with the encapsulation header already written and `capacity` body bytes reserved.
    pub fn with_capacity(capacity: usize) -> Self {
        let mut buf = Vec::with_capacity(capacity + 4);
        buf.extend_from_slice(&ENCAPSULATION_CDR_LE);
        Self { buf }
    }

    /// The finished payload (header + body).
    pub fn into_bytes(self) -> Vec<u8> {
        self.buf
    }

    fn align(&mut self, n: usize) {
        let pos = self.buf.len() - 4;
        let pad = (n - pos % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    /// Write a 1-byte value.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    /// Write a bool as 0/1.
    pub fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }
    /// Write an aligned 2-byte value.
    pub fn u16(&mut self, v: u16) {
        self.align(2);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    /// Write an aligned 4-byte value.
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    /// Write an aligned 8-byte value.
    pub fn u64(&mut self, v: u64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    /// Write a string: u32 length including the NUL, bytes, NUL.
    pub fn string(&mut self, s: &str) {
        self.u32(cdr_len(s.len() + 1));
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }
    /// Write a sequence length prefix.
    pub fn seq_len(&mut self, n: usize) {
        self.u32(cdr_len(n));
    }
    /// Write raw bytes (no prefix, no alignment): the body of a `uint8[]` or `uint8[N]`.
    pub fn raw(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }
    /// Align for an element of `n` bytes (used before bulk primitive arrays).
    pub fn align_to(&mut self, n: usize) {
        self.align(n);
    }
}

/// CDR lengths are u32; a message over 4 GiB cannot be represented in ROS 2 either. Saturating
/// keeps the writer panic-free; such a payload is refused by every reader.
fn cdr_len(n: usize) -> u32 {
    u32::try_from(n).unwrap_or(u32::MAX)
}

/// Deserializer over a borrowed payload (header included).
#[derive(Debug)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    /// Check the encapsulation header and position the reader at the body.
    pub fn new(payload: &'a [u8]) -> Result<Self, CdrError> {
        if payload.len() < 4 {
            return Err(CdrError::MissingHeader { len: payload.len() });
        }
        let header = [payload[0], payload[1], payload[2], payload[3]];
        // Options bytes are reserved in XCDR1; FastCDR writes 0 and ignores them on read.
        if header[0..2] != ENCAPSULATION_CDR_LE[0..2] {
            return Err(CdrError::UnsupportedEncapsulation { found: header });
        }
        Ok(Self { buf: payload, pos: 4 })
    }

    /// Current offset into the whole payload.
    pub fn offset(&self) -> usize {
        self.pos
    }

    /// Bytes not consumed yet.
    pub fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }

    /// Fail unless the whole payload was consumed.
    pub fn finish(self) -> Result<(), CdrError> {
        if self.pos == self.buf.len() {
            Ok(())
        } else {
            Err(CdrError::TrailingBytes { offset: self.pos, extra: self.buf.len() - self.pos })
        }
    }

    fn align(&mut self, n: usize, what: &'static str) -> Result<(), CdrError> {
        let body = self.pos - 4;
        let pad = (n - body % n) % n;
        self.take(pad, what).map(|_| ())
    }

    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], CdrError> {
        if self.remaining() < n {
            return Err(CdrError::Truncated { offset: self.pos, needed: n - self.remaining(), what });
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn array<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], CdrError> {
        let s = self.take(N, what)?;
        let mut out = [0u8; N];
        out.copy_from_slice(s);
        Ok(out)
    }

    /// Read a 1-byte value.
    pub fn u8(&mut self, what: &'static str) -> Result<u8, CdrError> {
        Ok(self.array::<1>(what)?[0])
    }
    /// Read a bool, rejecting values other than 0/1.
    pub fn bool(&mut self, what: &'static str) -> Result<bool, CdrError> {
        let offset = self.pos;
        match self.u8(what)? {
            0 => Ok(false),
            1 => Ok(true),
            value => Err(CdrError::InvalidBool { offset, value }),
        }
    }
    /// Read an aligned 2-byte value.
    pub fn u16(&mut self, what: &'static str) -> Result<u16, CdrError> {
        self.align(2, what)?;
        Ok(u16::from_le_bytes(self.array(what)?))
    }
    /// Read an aligned 4-byte value.
    pub fn u32(&mut self, what: &'static str) -> Result<u32, CdrError> {
        self.align(4, what)?;
        Ok(u32::from_le_bytes(self.array(what)?))
    }
    /// Read an aligned 8-byte value.
    pub fn u64(&mut self, what: &'static str) -> Result<u64, CdrError> {
        self.align(8, what)?;
        Ok(u64::from_le_bytes(self.array(what)?))
    }
    /// Read a string.
    pub fn string(&mut self, what: &'static str) -> Result<String, CdrError> {
        let offset = self.pos;
        let len = self.u32(what)?;
        if len as usize > self.remaining() {
            return Err(CdrError::LengthTooLarge {
                count: u64::from(len),
                offset,
                remaining: self.remaining(),
                what,
            });
        }
        let bytes = self.take(len as usize, what)?;
        match bytes.split_last() {
            Some((0, body)) => std::str::from_utf8(body)
                .map(str::to_owned)
                .map_err(|_| CdrError::InvalidUtf8 { offset: offset + 4 }),
            _ => Err(CdrError::BadString { offset, len }),
        }
    }
    /// Read a sequence length prefix and check that `count * min_elem_bytes` bytes remain, so a
    /// corrupt prefix can never make the caller allocate more than the payload justifies.
    pub fn seq_len(&mut self, min_elem_bytes: usize, what: &'static str) -> Result<usize, CdrError> {
        let offset = self.pos;
        let count = self.u32(what)?;
        let needed = (count as usize).saturating_mul(min_elem_bytes.max(1));
        if needed > self.remaining() {
            return Err(CdrError::LengthTooLarge {
                count: u64::from(count),
                offset,
                remaining: self.remaining(),
                what,
            });
        }
        Ok(count as usize)
    }
    /// Borrow `n` raw bytes.
    pub fn raw(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], CdrError> {
        self.take(n, what)
    }
    /// Align for an element of `n` bytes (before bulk primitive arrays).
    pub fn align_to(&mut self, n: usize, what: &'static str) -> Result<(), CdrError> {
        self.align(n, what)
    }
}
