//! The one error type of the GigE Vision driver.
//!
//! [`GigeError::kind`] sorts every failure into what a caller does about it: reconnect
//! ([`ErrorKind::Disconnected`]), report a missing device ([`ErrorKind::NoDevice`]), fix the
//! request ([`ErrorKind::Request`]) or give up on a device that does not offer a feature
//! ([`ErrorKind::Unsupported`]).

use std::net::IpAddr;

/// What to do about a [`GigeError`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum ErrorKind {
    /// No camera answered (discovery, connect).
    NoDevice,
    /// The control link is gone (heartbeat lost, timeouts): reconnect.
    Disconnected,
    /// Another application holds the control privilege.
    ControlDenied,
    /// The device lacks a feature Coax needs, under every SFNC name tried.
    Unsupported,
    /// A value or entry the device refused (out of range, not an entry).
    Request,
    /// No frame within the timeout while streaming.
    FrameTimeout,
    /// Anything else the device or the library reported.
    Device,
}

/// Why the GigE Vision camera could not do what was asked.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GigeError {
    /// Discovery found nothing, or the camera at an address did not answer.
    #[error("no GigE Vision camera {what}")]
    NoDevice {
        /// where it was looked for ("at 10.0.0.5", "on 192.168.1.2 with serial X")
        what: String,
    },
    /// The camera at `addr` failed; `error` says how. (Not a `source`: the message carries
    /// it already, and an error chain would print it twice.)
    #[error("GigE Vision camera {addr}: {error}")]
    Camera {
        /// the camera
        addr: IpAddr,
        /// what telegenic reported
        error: telegenic::GenicamError,
    },
    /// A feature Coax needs is absent under all of its SFNC names.
    #[error("GigE Vision camera {addr} has no {role} feature (looked for {names})")]
    MissingFeature {
        /// the camera
        addr: IpAddr,
        /// what it is for ("exposure time")
        role: &'static str,
        /// the names tried, comma separated
        names: String,
    },
    /// A request the driver refuses before it reaches the device.
    #[error("GigE Vision camera {addr}: {message}")]
    Request {
        /// the camera
        addr: IpAddr,
        /// why
        message: String,
    },
    /// No frame arrived in time while streaming.
    #[error("GigE Vision camera {addr}: no frame within {timeout_ms} ms")]
    FrameTimeout {
        /// the camera
        addr: IpAddr,
        /// how long it waited, ms
        timeout_ms: u64,
    },
    /// Discovery itself failed (no usable adapter, socket errors).
    #[error("GigE Vision discovery: {0}")]
    Discovery(telegenic::CameraError),
}

impl GigeError {
    /// What to do about it.
    pub fn kind(&self) -> ErrorKind {
        use telegenic::{CameraError as C, GenicamError as G};
        match self {
            Self::NoDevice { .. } => ErrorKind::NoDevice,
            Self::MissingFeature { .. } => ErrorKind::Unsupported,
            Self::Request { .. } => ErrorKind::Request,
            Self::FrameTimeout { .. } => ErrorKind::FrameTimeout,
            Self::Discovery(_) => ErrorKind::NoDevice,
            Self::Camera { error, .. } => match error {
                G::NotFound(_) | G::WrongType(_) => ErrorKind::Unsupported,
                G::NoSuchEntry(..) | G::OutOfRange { .. } | G::Access(_) => ErrorKind::Request,
                G::FrameTimeout => ErrorKind::FrameTimeout,
                G::Camera(C::ControlDenied) => ErrorKind::ControlDenied,
                G::Camera(C::ConnectTimeout) => ErrorKind::NoDevice,
                G::Camera(C::Disconnected | C::ControlLost | C::Timeout) => ErrorKind::Disconnected,
                _ => ErrorKind::Device,
            },
        }
    }
}

/// Result of the driver.
pub type Result<T> = std::result::Result<T, GigeError>;
