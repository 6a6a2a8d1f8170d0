//! Errors of the protocol crate: a value that cannot be encoded, a byte stream that does not parse.

use std::fmt;

/// A physical value that the LD4 wire format cannot carry.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum EncodeError {
    /// NaN or infinite.
    #[error("{quantity} must be a finite number of {unit}")]
    NotFinite {
        /// what was being encoded
        quantity: &'static str,
        /// its unit
        unit: &'static str,
    },
    /// Beyond what the 16-bit field (or the documented code range) can represent.
    #[error("{quantity} {value} {unit} does not fit the protocol field ({min} … {max} {unit})")]
    OutOfField {
        /// what was being encoded
        quantity: &'static str,
        /// the value asked for
        value: f64,
        /// its unit
        unit: &'static str,
        /// smallest representable value
        min: f64,
        /// largest representable value
        max: f64,
    },
}

/// Why some bytes were discarded by a parser. `K` names the kind of frame that was being read
/// ([`crate::ReplyKind`] for replies, the command mnemonic for requests).
///
/// After every error the parser drops exactly one byte (the first byte of the failed frame) and
/// scans again from the next one, so a valid frame that follows garbage is still found.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ParseError<K: fmt::Debug + fmt::Display> {
    /// A byte that no frame starts with.
    #[error("byte {byte:#04x} does not start any frame")]
    UnknownLead {
        /// the byte
        byte: u8,
    },
    /// A frame's fixed letters did not match (e.g. `M` followed by a byte that is no mode).
    #[error("frame starting {lead:?}: byte {byte:#04x} at offset {at} is not allowed there")]
    UnexpectedByte {
        /// first byte of the frame, as a char
        lead: char,
        /// offset of the offending byte in the frame
        at: usize,
        /// the offending byte
        byte: u8,
    },
    /// A reply that did not end with `\r\n` where its length says it ends.
    #[error("{kind} reply does not end with CR LF (got {got:02x?})")]
    BadTerminator {
        /// the frame being read
        kind: K,
        /// the two bytes found instead
        got: [u8; 2],
    },
    /// The frame's CRC-16/ARC did not match its payload.
    #[error("{kind} frame has CRC {received:#06x}, its payload gives {computed:#06x}")]
    Crc {
        /// the frame being read
        kind: K,
        /// CRC carried by the frame
        received: u16,
        /// CRC computed over its payload
        computed: u16,
    },
    /// A frame that had not ended when the input was declared quiet (see
    /// [`crate::ReplyParser::end_of_input`]).
    #[error("frame starting {lead:?} cut off after {len} bytes")]
    Truncated {
        /// first byte of the frame, as a char
        lead: char,
        /// bytes it had
        len: usize,
    },
    /// A variable-length error frame (`E…`) that never ended with a valid CRC and CR LF.
    #[error("{kind} frame of {len} bytes never ended with a valid CRC and CR LF")]
    Unterminated {
        /// the frame being read
        kind: K,
        /// bytes examined
        len: usize,
    },
}

impl<K: fmt::Debug + fmt::Display> ParseError<K> {
    /// The frame kind the error is about, when it got far enough to know it.
    pub fn kind(&self) -> Option<&K> {
        match self {
            ParseError::BadTerminator { kind, .. }
            | ParseError::Crc { kind, .. }
            | ParseError::Unterminated { kind, .. } => Some(kind),
            ParseError::UnknownLead { .. }
            | ParseError::UnexpectedByte { .. }
            | ParseError::Truncated { .. } => None,
        }
    }
}
