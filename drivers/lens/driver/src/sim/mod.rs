//! The simulated LD4: the same protocol crate on the device side, a lens model with first-order
//! dynamics and temperature drift, fault injection, and two ways to reach it — in memory
//! ([`SimDevice::connector`]) or over a pseudo-terminal through the real serial stack
//! ([`PtySimDevice`], Unix only).
//!
//! ```
//! use coax_lens::sim::{SimDevice, SimLensConfig};
//! use coax_lens::{DriverConfig, LensDriver, ManualClock};
//!
//! let clock = ManualClock::new();
//! let device = SimDevice::new(SimLensConfig::default(), clock.clone())?;
//! let mut lens = LensDriver::new(device.connector(), DriverConfig::default(), clock.clone())?;
//! lens.set_power_dpt(1.25)?;
//! assert_eq!(lens.power_dpt()?, 1.25);
//! assert!(!lens.state().settled);
//! clock.advance(std::time::Duration::from_millis(25));
//! assert!(lens.state().settled);
//! assert!((device.optical_power_dpt() - 1.25).abs() < 0.02);
//! # Ok::<(), coax_lens::Error>(())
//! ```

mod device;
mod model;
#[cfg(unix)]
mod pty;
mod wire;

pub use device::{SimConnector, SimDevice, SimTransport};
pub use model::{OpticsModel, SimLens, SimLensConfig, ThermalModel};
#[cfg(unix)]
pub use pty::PtySimDevice;
pub use wire::{Fault, SimWire, WireStats};
