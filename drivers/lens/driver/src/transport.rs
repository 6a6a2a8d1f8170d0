//! The byte link to a lens driver, and what makes one.
//!
//! [`Transport`] is all the driver needs from a link: send bytes, receive what arrives within a
//! timeout, discard what is waiting. [`Connector`] opens a fresh transport, which is how the
//! driver reconnects after the device went away (a USB device comes back as a new port). The
//! serial port ([`crate::serial`]) and the simulated device ([`crate::sim`]) implement both.

use std::time::Duration;

use crate::error::Result;

/// A byte link to one lens driver.
///
/// Errors: [`crate::ErrorKind::Disconnected`] when the link is gone (the driver then drops it and
/// reconnects through its [`Connector`]); anything else is reported as it is.
pub trait Transport: Send {
    /// Writes all of `bytes`.
    fn send(&mut self, bytes: &[u8]) -> Result<()>;

    /// Waits up to `timeout` for bytes and reads what has arrived into `buf`. `Ok(0)` means the
    /// timeout passed with nothing received.
    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize>;

    /// Reads and returns what has already arrived, without waiting (stray bytes, e.g. an error
    /// reply to an earlier silent set command).
    fn take_pending(&mut self) -> Result<Vec<u8>>;

    /// The port's name, for messages.
    fn port_name(&self) -> &str;
}

/// Opens transports to one device.
pub trait Connector: Send {
    /// The transport it opens.
    type Transport: Transport;

    /// Opens a new link. [`crate::ErrorKind::NoDevice`] if there is no such device (yet).
    fn connect(&mut self) -> Result<Self::Transport>;

    /// What it connects to, for messages.
    fn describe(&self) -> String;
}

impl<T: Transport + ?Sized> Transport for Box<T> {
    fn send(&mut self, bytes: &[u8]) -> Result<()> {
        (**self).send(bytes)
    }
    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize> {
        (**self).recv(buf, timeout)
    }
    fn take_pending(&mut self) -> Result<Vec<u8>> {
        (**self).take_pending()
    }
    fn port_name(&self) -> &str {
        (**self).port_name()
    }
}
