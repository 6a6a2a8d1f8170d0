//! The one error type of the bag crate, and the kinds of damage a scan reports.
//!
//! Every failure that depends on file content names the byte offset in the file where the
//! problem was found, so a user can tell a truncated recording (offset near the end) from a
//! damaged one (offset in the middle) and compare with `xxd`/`mcap doctor` output. The variants
//! say *what* is wrong: a file that ends early ([`BagError::Truncated`]), a length field that
//! cannot be right ([`BagError::CorruptLength`]), bytes that fail their CRC
//! ([`BagError::CrcMismatch`]), a byte that starts no record ([`BagError::BadOpcode`]), or any
//! other malformed field ([`BagError::Corrupt`]).

use std::path::PathBuf;

/// Errors of the bag writer, reader, recorder and player.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    /// The operating system refused a read, write or open.
    #[error("I/O error on {path}: {source}")]
    Io {
        /// File the operation was on.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file has no bytes at all: nothing to read, nothing to recover.
    #[error("bag {path} is empty (0 bytes): there is nothing to read or recover")]
    Empty {
        /// The file opened.
        path: PathBuf,
    },
    /// The file ends before a record or structure that it announces.
    #[error("bag truncated at byte offset {offset}: {reason} (file is {file_size_bytes} bytes)")]
    Truncated {
        /// Offset of the record or structure that is cut off.
        offset: u64,
        /// What was expected there.
        reason: String,
        /// Size of the file as opened.
        file_size_bytes: u64,
    },
    /// A record's length field cannot be right: it runs past the end of a file that is
    /// otherwise complete, is above any size the reader accepts, or disagrees with the
    /// record's own fields (or with the summary's index).
    #[error(
        "bag corrupt at byte offset {offset}: corrupt length field: record opcode 0x{opcode:02x} \
         claims {length_bytes} content bytes, {reason}"
    )]
    CorruptLength {
        /// Offset of the record (its opcode byte).
        offset: u64,
        /// The record's opcode.
        opcode: u8,
        /// The value of the length field.
        length_bytes: u64,
        /// Why that value cannot be right.
        reason: String,
    },
    /// Bytes whose CRC-32 differs from the one stored for them.
    #[error(
        "bag corrupt at byte offset {offset}: {what} CRC mismatch: stored 0x{stored:08x}, computed \
         0x{computed:08x}"
    )]
    CrcMismatch {
        /// Offset of the record (or section) the CRC covers.
        offset: u64,
        /// What the CRC covers: `chunk`, `summary`, `data section`, `attachment`.
        what: &'static str,
        /// CRC stored in the file.
        stored: u32,
        /// CRC of the bytes as read.
        computed: u32,
    },
    /// No record starts here: the opcode byte is not one the MCAP spec defines at this place.
    #[error(
        "bag corrupt at byte offset {offset}: no record starts here (opcode byte 0x{opcode:02x}: {reason})"
    )]
    BadOpcode {
        /// Offset of the byte.
        offset: u64,
        /// The byte found.
        opcode: u8,
        /// What was expected.
        reason: String,
    },
    /// The bytes at `offset` do not form a valid MCAP structure.
    #[error("bag corrupt at byte offset {offset}: {reason}")]
    Corrupt {
        /// Offset of the offending record (or field, where known).
        offset: u64,
        /// What is wrong.
        reason: String,
    },
    /// A chunk uses a compression this crate cannot decode.
    #[error("chunk at byte offset {offset} uses unsupported compression {compression:?}")]
    UnsupportedCompression {
        /// Offset of the chunk record.
        offset: u64,
        /// The chunk's compression string.
        compression: String,
    },
    /// A caller-supplied option is out of range.
    #[error("invalid option {name}: {reason}")]
    InvalidOption {
        /// Option name as the CLI spells it.
        name: &'static str,
        /// Why it was rejected.
        reason: String,
    },
    /// `write` was given a channel id this writer did not hand out.
    #[error("unknown channel id {channel_id}")]
    UnknownChannel {
        /// The id passed in.
        channel_id: u16,
    },
    /// The MCAP writer library failed (usually an I/O error underneath).
    // the cause is the source (printed by `{:#}` and error reporters), not repeated here
    #[error("the MCAP writer failed")]
    Mcap(#[from] mcap::McapError),
}

/// What kind of damage a scan found (the machine-readable half of a
/// [`ScanIssue`](crate::ScanIssue)).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DamageKind {
    /// The file ends inside a record, or without a Footer.
    Truncated,
    /// A length field that cannot be right.
    CorruptLength,
    /// Bytes that fail their stored CRC.
    CrcMismatch,
    /// A byte where a record should start is no valid opcode.
    BadOpcode,
    /// The magic at the start or the end is missing or wrong.
    BadMagic,
    /// A field that does not parse (bad string, bad framing inside a chunk, …).
    Malformed,
    /// The summary's index disagrees with the data section.
    IndexMismatch,
    /// Messages of an intact chunk on a channel whose Channel record was lost with the
    /// damage (they cannot be given a topic or type).
    UnknownChannel,
    /// A chunk compression this crate cannot decode.
    UnsupportedCompression,
}

impl BagError {
    /// Byte offset in the file that the error refers to, if it refers to file content.
    pub fn offset(&self) -> Option<u64> {
        match self {
            BagError::Truncated { offset, .. }
            | BagError::CorruptLength { offset, .. }
            | BagError::CrcMismatch { offset, .. }
            | BagError::BadOpcode { offset, .. }
            | BagError::Corrupt { offset, .. }
            | BagError::UnsupportedCompression { offset, .. } => Some(*offset),
            BagError::Empty { .. } => Some(0),
            _ => None,
        }
    }

    /// The kind of damage, for errors about file content.
    pub fn damage_kind(&self) -> Option<DamageKind> {
        Some(match self {
            BagError::Truncated { .. } | BagError::Empty { .. } => DamageKind::Truncated,
            BagError::CorruptLength { .. } => DamageKind::CorruptLength,
            BagError::CrcMismatch { .. } => DamageKind::CrcMismatch,
            BagError::BadOpcode { .. } => DamageKind::BadOpcode,
            BagError::Corrupt { .. } => DamageKind::Malformed,
            BagError::UnsupportedCompression { .. } => DamageKind::UnsupportedCompression,
            BagError::Io { .. }
            | BagError::InvalidOption { .. }
            | BagError::UnknownChannel { .. }
            | BagError::Mcap(_) => return None,
        })
    }

    /// The message without its "bag corrupt at byte offset N: " lead (scan reports carry the
    /// offset in a field of their own).
    pub fn detail(&self) -> String {
        let full = self.to_string();
        if let Some(off) = self.offset() {
            for lead in [
                format!("bag corrupt at byte offset {off}: "),
                format!("bag truncated at byte offset {off}: "),
            ] {
                if let Some(rest) = full.strip_prefix(&lead) {
                    return rest.to_string();
                }
            }
        }
        full
    }

    pub(crate) fn corrupt(offset: u64, reason: impl Into<String>) -> Self {
        BagError::Corrupt { offset, reason: reason.into() }
    }

    pub(crate) fn corrupt_length(
        offset: u64,
        opcode: u8,
        length_bytes: u64,
        reason: impl Into<String>,
    ) -> Self {
        BagError::CorruptLength { offset, opcode, length_bytes, reason: reason.into() }
    }
}
