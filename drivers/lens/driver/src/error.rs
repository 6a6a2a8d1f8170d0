//! The one error type of the lens driver, with a [`ErrorKind`] callers match on.

use std::time::Duration;

use coax_lens_protocol::{EncodeError, ErrorCode, ReplyParseError};

/// What kind of failure, for callers that react differently to each (the lens_controller node
/// keeps running on all of them; it reports `Disconnected`/`NoDevice` as a device state and
/// `OutOfRange` as a bad command).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum ErrorKind {
    /// No device at the path, or none matching the description; or never connected.
    NoDevice,
    /// The device went away during I/O (or is still away: a reconnect is scheduled).
    Disconnected,
    /// The device did not answer in time.
    Timeout,
    /// The device answered with bytes that are not the expected reply.
    Protocol,
    /// The device answered with an error reply.
    Device,
    /// A request outside the lens's range (or the protocol's fields).
    OutOfRange,
    /// A set command was sent but reading the value back did not show it.
    NotConfirmed,
    /// The device reports something this driver does not know how to drive.
    Unsupported,
    /// A bad argument or configuration.
    InvalidInput,
    /// Another I/O error from the operating system.
    Io,
}

/// Why a lens operation failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Nothing to talk to.
    #[error("no lens driver: {what}")]
    NoDevice {
        /// what was looked for, and what was found instead
        what: String,
    },
    /// The link is down.
    #[error("lens driver on {port} disconnected ({reason}){}", retry_note(.retry_in))]
    Disconnected {
        /// the port
        port: String,
        /// what the operating system said
        reason: String,
        /// when the next reconnect attempt is due, if one is scheduled
        retry_in: Option<Duration>,
    },
    /// No (complete) reply in time.
    #[error("{request} on {port}: no reply within {waited:?}")]
    Timeout {
        /// the port
        port: String,
        /// the request's mnemonic
        request: &'static str,
        /// how long the driver waited
        waited: Duration,
    },
    /// Bytes that were not the expected reply.
    #[error("{request} on {port}: {detail}")]
    Protocol {
        /// the port
        port: String,
        /// the request's mnemonic
        request: &'static str,
        /// what was wrong
        detail: ProtocolDetail,
    },
    /// The device sent an error reply.
    #[error("{request} on {port}: the device replied with an error ({})", device_error_text(.code))]
    Device {
        /// the port
        port: String,
        /// the request's mnemonic
        request: &'static str,
        /// the `E…` code bytes, or `None` for the old firmware's `N` (CRC error)
        code: Option<ErrorCode>,
    },
    /// Outside the lens's range.
    #[error(
        "{quantity} {requested:+.3} {unit} is outside the lens's range {min:+.3} … {max:+.3} {unit} ({why})"
    )]
    OutOfRange {
        /// what was asked for
        quantity: &'static str,
        /// the value asked for
        requested: f64,
        /// its unit
        unit: &'static str,
        /// lower end of the range
        min: f64,
        /// upper end of the range
        max: f64,
        /// where the range comes from
        why: String,
    },
    /// Sent but not confirmed by reading back.
    #[error(
        "{quantity} {requested:+.3} {unit} not confirmed on {port}: read back {read_back:+.3} {unit} after {attempts} attempts"
    )]
    NotConfirmed {
        /// the port
        port: String,
        /// what was set
        quantity: &'static str,
        /// the value sent
        requested: f64,
        /// the value read back last
        read_back: f64,
        /// its unit
        unit: &'static str,
        /// how many times it was sent
        attempts: u32,
    },
    /// Something this driver cannot drive.
    #[error("unsupported: {what}")]
    Unsupported {
        /// what
        what: String,
    },
    /// A bad argument or configuration.
    #[error("invalid input: {what}")]
    InvalidInput {
        /// what
        what: String,
    },
    /// A value the wire format cannot carry.
    #[error(transparent)]
    Encode(#[from] EncodeError),
    /// Another operating-system error.
    #[error("{port}: {source}")]
    Io {
        /// the port
        port: String,
        /// the error
        source: std::io::Error,
    },
}

/// What was wrong with a reply.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ProtocolDetail {
    /// The reply failed to parse.
    #[error(transparent)]
    Parse(#[from] ReplyParseError),
    /// The handshake was not answered with `Ready\r\n`.
    #[error("handshake answered with {got:02X?} instead of \"Ready\\r\\n\"")]
    Handshake {
        /// what came back
        got: Vec<u8>,
    },
    /// A reply that makes no sense (e.g. a maximum current of zero).
    #[error("{0}")]
    Implausible(String),
}

fn retry_note(retry_in: &Option<Duration>) -> String {
    retry_in.map(|d| format!("; next reconnect attempt in {d:?}")).unwrap_or_default()
}

fn device_error_text(code: &Option<ErrorCode>) -> String {
    match code {
        None => "N: CRC error, old firmware".to_string(),
        Some(code) => format!("E, code \"{code}\""),
    }
}

impl Error {
    /// The kind of failure.
    pub fn kind(&self) -> ErrorKind {
        match self {
            Error::NoDevice { .. } => ErrorKind::NoDevice,
            Error::Disconnected { .. } => ErrorKind::Disconnected,
            Error::Timeout { .. } => ErrorKind::Timeout,
            Error::Protocol { .. } => ErrorKind::Protocol,
            Error::Device { .. } => ErrorKind::Device,
            Error::OutOfRange { .. } => ErrorKind::OutOfRange,
            Error::NotConfirmed { .. } => ErrorKind::NotConfirmed,
            Error::Unsupported { .. } => ErrorKind::Unsupported,
            Error::InvalidInput { .. } => ErrorKind::InvalidInput,
            Error::Encode(EncodeError::OutOfField { .. }) => ErrorKind::OutOfRange,
            Error::Encode(_) => ErrorKind::InvalidInput,
            Error::Io { .. } => ErrorKind::Io,
        }
    }

    /// Whether sending the request again may help (timeouts, garbled or refused replies).
    pub fn is_transient(&self) -> bool {
        matches!(self.kind(), ErrorKind::Timeout | ErrorKind::Protocol | ErrorKind::Device)
    }
}

/// Result with the driver's error.
pub type Result<T, E = Error> = std::result::Result<T, E>;
