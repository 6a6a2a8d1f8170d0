//! Shared set-up: a simulated DLPC350 on a manual clock and a driver with short timeouts.

use std::sync::Arc;
use std::time::Duration;

use coax_projector::protocol::{ExposurePeriod, LedSelect, LutEntry, TriggerType};
use coax_projector::sim::{SimConfig, SimConnector, SimDlpc350};
use coax_projector::{Dlpc350, DriverConfig, ManualClock, SequenceProgram};

pub fn quick() -> DriverConfig {
    DriverConfig {
        reply_timeout: Duration::from_millis(20),
        validation_timeout: Duration::from_millis(200),
        state_timeout: Duration::from_millis(200),
        poll_interval: Duration::ZERO,
        second_start_delay: Duration::from_millis(1),
        ..DriverConfig::default()
    }
}

pub fn rig(cfg: SimConfig) -> (SimDlpc350, Dlpc350<SimConnector>, Arc<ManualClock>) {
    let clock = ManualClock::new();
    let device = SimDlpc350::new(cfg, clock.clone());
    let driver = Dlpc350::new(device.connector(), quick()).unwrap();
    (device, driver, clock)
}

/// Five shifts on two images (planes G R B, then G R) plus a dark frame first.
pub fn five_shifts(exposure_us: u32, period_us: u32) -> SequenceProgram {
    let blue = LedSelect::BLUE;
    let mut lut = vec![LutEntry::eight_bit(TriggerType::Internal, 0, LedSelect::NONE, true)];
    for k in 0..5u8 {
        lut.push(LutEntry::eight_bit(TriggerType::Internal, k % 3, blue, k == 3));
    }
    SequenceProgram {
        lut,
        images: vec![3, 4],
        exposure: ExposurePeriod { exposure_us, period_us },
        repeat: true,
        trig_out2_every: 6,
        led_level: [0, 0, 100],
    }
}
