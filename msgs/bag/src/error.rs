//! The one error type of the bag crate.
//!
//! Every failure that depends on file content names the byte offset in the file where the
//! problem was found, so a user can tell a truncated recording (offset near the end) from a
//! damaged one (offset in the middle) and compare with `xxd`/`mcap doctor` output.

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
    /// The file ends before a record or structure that it announces.
    #[error(
        "bag truncated at byte offset {offset}: {reason} (file is {file_size_bytes} bytes; \
         a killed recording can be opened with recovery)"
    )]
    Truncated {
        /// Offset of the record or structure that is cut off.
        offset: u64,
        /// What was expected there.
        reason: String,
        /// Size of the file as opened.
        file_size_bytes: u64,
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
    #[error("MCAP writer error: {0}")]
    Mcap(#[from] mcap::McapError),
}

impl BagError {
    /// Byte offset in the file that the error refers to, if it refers to file content.
    pub fn offset(&self) -> Option<u64> {
        match self {
            BagError::Truncated { offset, .. }
            | BagError::Corrupt { offset, .. }
            | BagError::UnsupportedCompression { offset, .. } => Some(*offset),
            _ => None,
        }
    }

    pub(crate) fn corrupt(offset: u64, reason: impl Into<String>) -> Self {
        BagError::Corrupt { offset, reason: reason.into() }
    }
}
