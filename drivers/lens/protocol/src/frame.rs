//! The pieces both parsers share: a small fixed-capacity frame buffer for encoding, the result of
//! scanning the start of a byte buffer, and the byte queue that makes a scanner a streaming parser.
//!
//! Invariant of every scanner: its verdict on a buffer depends only on the bytes in it, and it
//! decides (frame or error) by [`MAX_FRAME_LEN`] bytes at the latest. That makes the parsers'
//! output independent of how the input is split, and bounds what they keep pending.

use crate::crc::crc16_bytes;

/// Longest frame either direction uses (the `IR` device-ID reply is 14 bytes; an `E…` error
/// reply is accepted up to [`crate::reply::MAX_ERROR_FRAME_LEN`]).
pub const MAX_FRAME_LEN: usize = 16;

/// An encoded frame: up to [`MAX_FRAME_LEN`] bytes, no allocation.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Frame {
    buf: [u8; MAX_FRAME_LEN],
    len: u8,
}

impl Frame {
    pub(crate) const fn new() -> Self {
        Self { buf: [0; MAX_FRAME_LEN], len: 0 }
    }

    /// Appends bytes. Every frame the crate builds has a fixed size below the capacity (tested
    /// for each request and reply kind), so nothing is ever cut; if it were, the frame would be
    /// short and fail its CRC on the other side rather than panic here.
    pub(crate) fn extend(&mut self, bytes: &[u8]) {
        for &b in bytes {
            let i = usize::from(self.len);
            if let Some(slot) = self.buf.get_mut(i) {
                *slot = b;
                self.len += 1;
            }
        }
    }

    /// Appends the CRC-16/ARC of everything so far, low byte first.
    pub(crate) fn push_crc(&mut self) {
        let crc = crc16_bytes(self.as_bytes());
        self.extend(&crc);
    }

    /// The frame's bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf[..usize::from(self.len)]
    }
}

impl std::ops::Deref for Frame {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        self.as_bytes()
    }
}

impl AsRef<[u8]> for Frame {
    fn as_ref(&self) -> &[u8] {
        self.as_bytes()
    }
}

impl std::fmt::Debug for Frame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Frame({:02X?})", self.as_bytes())
    }
}

/// What a scanner says about the start of a buffer.
#[derive(Debug)]
pub(crate) enum Scan<T, E> {
    /// The bytes so far are a valid prefix of a frame: wait for more.
    Incomplete,
    /// A whole frame of `len` bytes.
    Done { value: T, len: usize },
    /// The first byte cannot start a valid frame (or the frame it starts is broken).
    Invalid(E),
}

/// Bytes received but not yet consumed by a scanner.
#[derive(Debug, Default, Clone)]
pub(crate) struct ByteQueue {
    buf: Vec<u8>,
    start: usize,
}

impl ByteQueue {
    pub(crate) fn feed(&mut self, bytes: &[u8]) {
        self.compact();
        self.buf.extend_from_slice(bytes);
    }

    pub(crate) fn pending(&self) -> &[u8] {
        &self.buf[self.start..]
    }

    pub(crate) fn consume(&mut self, n: usize) {
        self.start = (self.start + n).min(self.buf.len());
        if self.start == self.buf.len() {
            self.buf.clear();
            self.start = 0;
        }
    }

    pub(crate) fn clear(&mut self) {
        self.buf.clear();
        self.start = 0;
    }

    fn compact(&mut self) {
        if self.start > 0 && self.start >= self.buf.len() / 2 {
            self.buf.drain(..self.start);
            self.start = 0;
        }
    }

    /// Runs `scan` on the pending bytes: a frame is consumed whole, an error consumes one byte.
    pub(crate) fn poll<T, E>(&mut self, scan: impl Fn(&[u8]) -> Scan<T, E>) -> Option<Result<T, E>> {
        let pending = self.pending();
        if pending.is_empty() {
            return None;
        }
        match scan(pending) {
            Scan::Incomplete => None,
            Scan::Done { value, len } => {
                self.consume(len.max(1));
                Some(Ok(value))
            }
            Scan::Invalid(e) => {
                self.consume(1);
                Some(Err(e))
            }
        }
    }
}

/// Big-endian `i16` at `at` (the caller has checked the length).
pub(crate) fn be_i16(b: &[u8], at: usize) -> i16 {
    match b.get(at..at + 2) {
        Some(&[hi, lo]) => i16::from_be_bytes([hi, lo]),
        _ => 0,
    }
}

/// Big-endian `u16` at `at` (the caller has checked the length).
pub(crate) fn be_u16(b: &[u8], at: usize) -> u16 {
    match b.get(at..at + 2) {
        Some(&[hi, lo]) => u16::from_be_bytes([hi, lo]),
        _ => 0,
    }
}

/// `N` bytes at `at` (the caller has checked the length).
pub(crate) fn array<const N: usize>(b: &[u8], at: usize) -> [u8; N] {
    let mut out = [0u8; N];
    if let Some(src) = b.get(at..at + N) {
        out.copy_from_slice(src);
    }
    out
}

/// Checks a byte at `at` against the allowed set: `None` if it has not arrived yet.
pub(crate) fn byte_in(b: &[u8], at: usize, allowed: &[u8]) -> Option<Result<u8, u8>> {
    b.get(at).map(|&x| if allowed.contains(&x) { Ok(x) } else { Err(x) })
}
