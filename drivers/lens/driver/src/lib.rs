//! Coax's tunable lens: the Optotune Lens Driver 4 (LD4) driving an EL-16-40-TC, over its USB
//! serial port, and a simulated LD4 that speaks the same bytes.
//!
//! - [`LensDriver`]: start-up, range-checked focal power confirmed by read-back, settling state,
//!   reconnection with backoff. It is generic over a [`Connector`] that opens [`Transport`]s:
//!   [`SerialConnector`] for the real port (by path or found by USB description),
//!   [`sim::SimConnector`] for the simulated device in memory.
//! - [`sim`]: the simulated LD4 (first-order optics, temperature drift, range limits, faults),
//!   reachable in memory or on a pseudo-terminal through the real serial code
//!   ([`sim::PtySimDevice`]).
//! - The protocol itself (no I/O) is the `coax-lens-protocol` crate, re-exported as
//!   [`protocol`].
//!
//! The node side (the lens_controller's `Lens` trait) wraps [`LensDriver`]: `set_power_dpt`,
//! `power_dpt`, `temperature_c`, `range_dpt`, `hardware_id` and `state`, each failing with an
//! [`Error`] whose [`ErrorKind`] says what to do about it.
#![forbid(unsafe_code)]
#![deny(missing_docs)]

mod driver;
mod error;
pub mod serial;
pub mod sim;
mod transport;

pub use coax_clock::{Clock, ManualClock, MonotonicClock};
pub use coax_lens_protocol as protocol;
pub use driver::{
    DeviceInfo, DriverConfig, DriverStats, HardwareId, LensDriver, LensState, LinkState, PowerRange,
    PowerSet, SerialLens, VersionProbe,
};
pub use error::{Error, ErrorKind, ProtocolDetail, Result};
pub use serial::{PortMatch, PortTarget, SerialConnector, SerialTransport};
pub use transport::{Connector, Transport};
