//! Errors of the protocol crate: a request that cannot be encoded, a payload that does not
//! decode, bytes that are not a report.

use crate::Command;

/// A request the wire format cannot carry.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum EncodeError {
    /// A field beyond its bits.
    #[error("{field} {value} does not fit its field (at most {max})")]
    OutOfField {
        /// the field
        field: &'static str,
        /// the value
        value: u32,
        /// the largest it can be
        max: u32,
    },
    /// A LUT bit depth outside 1–8.
    #[error("LUT bit depth {0} is not 1–8")]
    BitDepth(u8),
    /// A count field outside its range.
    #[error("{field} {value} is outside {min}–{max}")]
    Count {
        /// the field
        field: &'static str,
        /// the value
        value: usize,
        /// least
        min: usize,
        /// most
        max: usize,
    },
    /// More than a message or table can hold.
    #[error("{what} of {len} is longer than the {max} allowed")]
    TooLong {
        /// what
        what: &'static str,
        /// its length
        len: usize,
        /// the limit
        max: usize,
    },
    /// A write to a register that can only be read.
    #[error("{0} is read-only")]
    ReadOnly(Command),
    /// A read of a command that has nothing to read.
    #[error("{0} cannot be read")]
    NotReadable(Command),
}

/// A payload that is not what its command carries.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum DecodeError {
    /// Wrong number of data bytes.
    #[error("{command} carries {expected} data bytes, got {got}")]
    Length {
        /// the command
        command: Command,
        /// bytes it carries
        expected: usize,
        /// bytes received
        got: usize,
    },
    /// A value the command does not define.
    #[error("{command}: byte {byte:#04x} is not a defined value")]
    Value {
        /// the command
        command: Command,
        /// the byte
        byte: u8,
    },
    /// A command word Coax does not know.
    #[error("unknown command word {0:#06x}")]
    UnknownCommand(u16),
    /// A write to a read-only register, or a read of a write-only one.
    #[error("{command} cannot be {}", if *.read { "read" } else { "written" })]
    Direction {
        /// the command
        command: Command,
        /// whether it was a read
        read: bool,
    },
}

/// Why a parser discarded a byte. After every error the parser drops exactly one byte (the first
/// of the failed report) and scans again, so a good report behind garbage is still found.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ParseError {
    /// A flags byte with a reserved bit set or an unknown destination.
    #[error("byte {0:#04x} is not a flags byte (reserved bits 4:3 set or unknown destination)")]
    BadFlags(u8),
    /// A length beyond any message.
    #[error("length {len} is beyond the {max}-byte message limit")]
    BadLength {
        /// the length field
        len: usize,
        /// the limit
        max: usize,
    },
    /// A request whose length cannot hold a command word.
    #[error("request length {0} cannot hold a command word (needs at least 2)")]
    ShortRequest(usize),
    /// A report cut off when the input was declared over.
    #[error("report cut off after {0} bytes")]
    Truncated(usize),
}
