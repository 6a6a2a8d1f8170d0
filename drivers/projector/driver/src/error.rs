//! The one error type of the projector driver, with an [`ErrorKind`] callers match on.

use std::time::Duration;

use coax_projector_protocol::{Command, EncodeError, ValidationStatus};

/// What kind of failure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum ErrorKind {
    /// No DLPC350 attached (or not yet connected).
    NoDevice,
    /// The device went away during I/O.
    Disconnected,
    /// No reply in time.
    Timeout,
    /// Bytes that were not the expected reply.
    Protocol,
    /// The controller refused a command (NACK).
    Refused,
    /// The pattern LUT or its timing failed validation.
    Validation,
    /// A bad argument or configuration.
    InvalidInput,
    /// A USB error from libusb.
    Usb,
}

/// Why a projector operation failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Nothing to talk to.
    #[error("DLPC350 device not found (VID:PID 0451:6401): {what}")]
    NoDevice {
        /// what was looked for and found instead
        what: String,
    },
    /// The link went away.
    #[error("DLPC350 on {device} disconnected: {reason}")]
    Disconnected {
        /// the device
        device: String,
        /// what the transport said
        reason: String,
    },
    /// No (complete) reply in time.
    #[error("{command} on {device}: no reply within {waited:?}")]
    Timeout {
        /// the device
        device: String,
        /// the command
        command: Command,
        /// how long the driver waited
        waited: Duration,
    },
    /// A reply that does not answer the command.
    #[error("{command} on {device}: {detail}")]
    Protocol {
        /// the device
        device: String,
        /// the command
        command: Command,
        /// what was wrong
        detail: String,
    },
    /// NACK.
    #[error("{command} on {device}: the controller refused it ({why})")]
    Refused {
        /// the device
        device: String,
        /// the command
        command: Command,
        /// the refusal
        why: String,
    },
    /// LUT validation failed or never finished.
    #[error("pattern LUT validation {}: {}", if .status.busy() { "did not finish" } else { "failed" }, .status.describe().join(", "))]
    Validation {
        /// the LUT_VALID byte read last
        status: ValidationStatus,
    },
    /// A state the controller did not reach in time (power-up, stop, pattern mode).
    #[error("{what} on {device}: not reached within {waited:?}")]
    NotReached {
        /// the device
        device: String,
        /// what was waited for
        what: &'static str,
        /// how long
        waited: Duration,
    },
    /// A bad argument or configuration.
    #[error("invalid input: {what}")]
    InvalidInput {
        /// what
        what: String,
    },
    /// A request the wire format cannot carry.
    #[error(transparent)]
    Encode(#[from] EncodeError),
    /// libusb.
    #[error("USB: {what}: {source}")]
    Usb {
        /// what was being done
        what: String,
        /// libusb's error
        source: rusb::Error,
    },
}

impl Error {
    /// The kind of failure.
    pub fn kind(&self) -> ErrorKind {
        match self {
            Error::NoDevice { .. } => ErrorKind::NoDevice,
            Error::Disconnected { .. } => ErrorKind::Disconnected,
            Error::Timeout { .. } | Error::NotReached { .. } => ErrorKind::Timeout,
            Error::Protocol { .. } => ErrorKind::Protocol,
            Error::Refused { .. } => ErrorKind::Refused,
            Error::Validation { .. } => ErrorKind::Validation,
            Error::InvalidInput { .. } | Error::Encode(_) => ErrorKind::InvalidInput,
            Error::Usb { .. } => ErrorKind::Usb,
        }
    }

    /// Whether sending the request again may help.
    pub fn is_transient(&self) -> bool {
        matches!(self.kind(), ErrorKind::Timeout | ErrorKind::Protocol)
    }
}

/// Result with the driver's error.
pub type Result<T, E = Error> = std::result::Result<T, E>;
