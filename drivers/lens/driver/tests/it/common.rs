//! Shared set-up.

use std::sync::Arc;
use std::time::Duration;

use coax_lens::sim::{SimConnector, SimDevice, SimLensConfig};
use coax_lens::{DriverConfig, LensDriver, ManualClock};

/// Short timeouts: the simulated device answers at once, and tests that provoke a timeout
/// should not sit long. No test asserts how long anything takes.
pub fn test_config() -> DriverConfig {
    DriverConfig {
        reply_timeout: Duration::from_millis(100),
        handshake_timeout: Duration::from_millis(200),
        ..DriverConfig::default()
    }
}

pub struct Rig {
    pub clock: Arc<ManualClock>,
    pub device: SimDevice,
    pub lens: LensDriver<SimConnector>,
}

/// A simulated LD4 in memory and a connected driver, on a manual clock.
pub fn rig_with(sim: SimLensConfig, cfg: DriverConfig) -> Rig {
    let clock = ManualClock::new();
    let device = SimDevice::new(sim, clock.clone()).unwrap();
    let mut lens = LensDriver::new(device.connector(), cfg, clock.clone()).unwrap();
    lens.connect().unwrap();
    Rig { clock, device, lens }
}

pub fn rig() -> Rig {
    rig_with(SimLensConfig::default(), test_config())
}

pub const MS: Duration = Duration::from_millis(1);
