//! Coax's projector: a TI DLPC350 (DLP LightCrafter 4500 / DLP4500NIR) over USB HID, and a
//! simulated DLPC350 that speaks the same reports.
//!
//! - [`Dlpc350`]: requests with ACK/NACK, timeouts, retries and reconnects; status reads; the
//!   pattern-mode bring-up of hardware.md §2.5 as [`Dlpc350::program`]. Generic over a
//!   [`Connector`]: [`UsbConnector`] for the real device (rusb with vendored libusb, VID:PID
//!   0451:6401, interface 0, interrupt transfers), [`sim::SimConnector`] for the simulation.
//! - [`patterns`]: the sensor's patterns rendered for the 912×1140 diamond DMD, packed into
//!   24-bit flash images, and the LUT that shows them.
//! - The protocol itself (no I/O) is `coax-projector-protocol`, re-exported as [`protocol`].
#![forbid(unsafe_code)]
#![deny(missing_docs)]

mod driver;
mod error;
pub mod patterns;
pub mod sim;
mod transport;
pub mod usb;

pub use coax_clock::{Clock, ManualClock, MonotonicClock};
pub use coax_projector_protocol as protocol;
pub use driver::{DeviceInfo, Dlpc350, DriverConfig, DriverStats, SequenceProgram, Status, UsbDlpc350};
pub use error::{Error, ErrorKind, Result};
pub use transport::{Connector, Transport};
pub use usb::{UsbConnector, UsbTransport, list_usb_devices};
