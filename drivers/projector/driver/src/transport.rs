//! The report link to a DLPC350, and what opens one.
//!
//! [`Transport`] is what the driver needs: send a 64-byte report, receive what arrives within a
//! timeout. [`Connector`] opens a fresh one, which is how the driver reconnects after the
//! device went away. The USB transport ([`crate::usb`]) and the simulated controller
//! ([`crate::sim`]) implement both.

use std::time::Duration;

use coax_projector_protocol::Report;

use crate::error::Result;

/// A link to one DLPC350.
///
/// Errors: [`crate::ErrorKind::Disconnected`] when the link is gone (the driver drops it and
/// reconnects through its [`Connector`]).
pub trait Transport: Send {
    /// Sends one report.
    fn send_report(&mut self, report: &Report, timeout: Duration) -> Result<()>;

    /// Waits up to `timeout` for bytes and reads what arrived (normally one report) into `buf`.
    /// `Ok(0)`: nothing arrived.
    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize>;

    /// The device, for messages.
    fn name(&self) -> String;
}

/// Opens links to one device.
pub trait Connector: Send {
    /// The link it opens.
    type Transport: Transport;

    /// Opens a new link; [`crate::ErrorKind::NoDevice`] if there is no such device.
    fn connect(&mut self) -> Result<Self::Transport>;

    /// What it connects to, for messages.
    fn describe(&self) -> String;
}
