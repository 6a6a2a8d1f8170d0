//! The driver against the simulated LD4 in memory, on a manual clock: start-up, focal power,
//! range checks, settling, temperature, current mode, firmware variants.

use std::time::Duration;

use coax_lens::protocol::{FocalPowerEncoding, OperatingMode, Request, VersionForm};
use coax_lens::sim::{SimDevice, SimLensConfig};
use coax_lens::{DriverConfig, ErrorKind, LensDriver, ManualClock, PowerRange};

use super::common::{MS, rig, rig_with, test_config};

#[test]
fn start_up_reads_identity_limits_and_range() {
    let r = rig();
    let info = r.lens.info().unwrap();
    let hw = &info.hardware;
    assert_eq!(hw.firmware_type.as_char(), 'F');
    assert_eq!(hw.firmware_version.unwrap().to_string(), "3.10.2.0");
    assert_eq!(hw.version_form, Some(VersionForm::WithZero));
    assert_eq!(hw.serial_number, "SIM00001");
    assert_eq!(hw.device_id.as_deref(), Some("LD4SIM01"));
    assert_eq!(hw.max_current_ma, 292.84);
    let (lo, hi) = info.current_limits_ma.unwrap();
    assert!((lo + 292.77).abs() < 0.01 && (hi - 292.77).abs() < 0.01, "{lo} {hi}");
    assert_eq!(info.encoding, FocalPowerEncoding::Plain);
    assert_eq!(info.range, PowerRange { min_dpt: -2.0, max_dpt: 3.0 });
    assert_eq!(r.lens.range_dpt().unwrap(), info.range);
    assert_eq!(r.device.mode(), OperatingMode::FocalPower);
    assert!(r.lens.hardware_id().unwrap().to_string().contains("lens SIM00001"));

    // The start-up sequence, as the device saw it.
    let history = r.device.history();
    assert_eq!(history[0], Request::Handshake);
    assert_eq!(history[1], Request::FirmwareType);
    assert_eq!(history[2], Request::FirmwareVersion(VersionForm::WithZero));
    let limits_at = history.iter().position(|q| matches!(q, Request::SetTemperatureLimits { .. })).unwrap();
    let mode_at = history.iter().position(|q| *q == Request::SetMode(OperatingMode::FocalPower)).unwrap();
    assert!(limits_at < mode_at, "temperature limits must come before focal-power mode: {history:?}");
    assert_eq!(history[limits_at], Request::SetTemperatureLimits { max: 40 * 16, min: 20 * 16 });
}

#[test]
fn set_power_is_read_back_and_settles_with_the_lens() {
    let mut r = rig();
    let start = r.device.optical_power_dpt();
    let set = r.lens.set_power_dpt(2.0).unwrap();
    assert_eq!(set.read_back_dpt, 2.0);
    assert_eq!(set.attempts, 1);
    assert_eq!(set.settles_in, Duration::from_millis(25));
    assert_eq!(r.lens.power_dpt().unwrap(), 2.0);
    let s = r.lens.state();
    assert!(s.connected && !s.settled);
    assert_eq!(s.target_dpt, Some(2.0));

    // The driver's settled flag against the simulated membrane.
    r.clock.advance(5 * MS);
    let moved = (r.device.optical_power_dpt() - start) / (2.0 - start);
    assert!(moved > 0.5 && moved < 0.8, "one time constant: {moved}");
    assert!(!r.lens.state().settled);
    r.clock.advance(20 * MS);
    assert!(r.lens.state().settled);
    let left = (2.0 - r.device.optical_power_dpt()) / (2.0 - start);
    assert!(left.abs() < 0.01, "within 1 % of the step when reported settled: {left}");

    // Setting the same power again does not restart settling.
    let again = r.lens.set_power_dpt(2.0).unwrap();
    assert_eq!(again.settles_in, Duration::ZERO);
    assert!(r.lens.state().settled);
    // A new power does.
    r.lens.set_power_dpt(-1.5).unwrap();
    assert!(!r.lens.state().settled);
}

#[test]
fn requests_are_quantized_to_the_wire_resolution() {
    let mut r = rig();
    let set = r.lens.set_power_dpt(1.2345).unwrap();
    assert_eq!(set.read_back_dpt, 1.235);
    assert!(r.device.history().contains(&Request::SetFocalPower(247)));
}

#[test]
fn out_of_range_is_refused_naming_the_range() {
    let mut r = rig();
    let before = r.device.history().len();
    let err = r.lens.set_power_dpt(3.5).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::OutOfRange);
    let text = err.to_string();
    assert!(text.contains("+3.500"), "{text}");
    assert!(text.contains("-2.000 … +3.000 dpt"), "{text}");
    assert!(text.contains("20…40 °C"), "{text}");
    let err = r.lens.set_power_dpt(-2.01).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::OutOfRange);
    // Nothing was sent for either.
    assert!(!r.device.history()[before..].iter().any(|q| matches!(q, Request::SetFocalPower(_))));
    // The ends themselves are accepted.
    r.lens.set_power_dpt(3.0).unwrap();
    r.lens.set_power_dpt(-2.0).unwrap();
    assert_eq!(r.lens.set_power_dpt(f64::NAN).unwrap_err().kind(), ErrorKind::InvalidInput);
}

#[test]
fn a_configured_limit_narrows_the_range_and_says_so() {
    let cfg = DriverConfig { limit_dpt: Some((-1.0, 1.0)), ..test_config() };
    let mut r = rig_with(SimLensConfig::default(), cfg);
    assert_eq!(r.lens.range_dpt().unwrap(), PowerRange { min_dpt: -1.0, max_dpt: 1.0 });
    let text = r.lens.set_power_dpt(1.5).unwrap_err().to_string();
    assert!(text.contains("-1.000 … +1.000 dpt") && text.contains("limited by the configuration"), "{text}");
    r.lens.set_power_dpt(0.75).unwrap();
}

#[test]
fn a_wider_temperature_window_gives_a_narrower_range() {
    let cfg = DriverConfig { temperature_limits_c: (-20.0, 65.0), ..test_config() };
    let r = rig_with(SimLensConfig::default(), cfg);
    let range = r.lens.range_dpt().unwrap();
    let (lo, hi) = r.device.guaranteed_range_dpt();
    assert!(range.min_dpt > -2.0 && range.max_dpt < 3.0, "{range}");
    assert!(
        (range.min_dpt - lo).abs() <= 0.005 && (range.max_dpt - hi).abs() <= 0.005,
        "{range} vs {lo} {hi}"
    );
    assert!(range.min_dpt >= lo && range.max_dpt <= hi, "reported range must lie inside the true one");
}

#[test]
fn firmware_type_a_uses_the_offset_encoding() {
    let sim = SimLensConfig { firmware_type: b'A', ..SimLensConfig::default() };
    let mut r = rig_with(sim, test_config());
    assert_eq!(r.lens.info().unwrap().encoding, FocalPowerEncoding::OffsetFive);
    assert_eq!(r.lens.range_dpt().unwrap(), PowerRange { min_dpt: -2.0, max_dpt: 3.0 });
    r.lens.set_power_dpt(1.5).unwrap();
    assert!(r.device.history().contains(&Request::SetFocalPower(1300)));
    assert_eq!(r.lens.power_dpt().unwrap(), 1.5);
    r.clock.advance(100 * MS);
    assert!((r.device.optical_power_dpt() - 1.5).abs() < 1e-6);
}

#[test]
fn an_undocumented_firmware_type_is_refused_unless_overridden() {
    let sim = SimLensConfig { firmware_type: b'Z', ..SimLensConfig::default() };
    let clock = ManualClock::new();
    let device = SimDevice::new(sim, clock.clone()).unwrap();
    let mut lens = LensDriver::new(device.connector(), test_config(), clock.clone()).unwrap();
    let err = lens.connect().unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Unsupported);
    assert!(err.to_string().contains("focal_power_encoding"), "{err}");

    let cfg = DriverConfig { focal_power_encoding: Some(FocalPowerEncoding::Plain), ..test_config() };
    let mut lens = LensDriver::new(device.connector(), cfg, clock).unwrap();
    lens.connect().unwrap();
    lens.set_power_dpt(0.5).unwrap();
}

#[test]
fn the_version_request_form_is_detected() {
    let sim = SimLensConfig { version_form: Some(VersionForm::Short), ..SimLensConfig::default() };
    let r = rig_with(sim, test_config());
    let hw = r.lens.hardware_id().unwrap();
    assert_eq!(hw.version_form, Some(VersionForm::Short));
    assert!(hw.firmware_version.is_some());
    // `V\0` was sent first, went unanswered, and was not retried; then `V` was answered.
    let history = r.device.history();
    let long = history.iter().filter(|q| **q == Request::FirmwareVersion(VersionForm::WithZero)).count();
    let short_at = history.iter().position(|q| *q == Request::FirmwareVersion(VersionForm::Short)).unwrap();
    assert_eq!(long, 1);
    assert_eq!(history[short_at - 1], Request::FirmwareVersion(VersionForm::WithZero));
}

#[test]
fn temperature_is_read_and_drift_is_compensated_only_in_focal_power_mode() {
    let mut r = rig();
    assert_eq!(r.lens.temperature_c().unwrap(), 25.0);
    r.device.set_temperature_c(33.3);
    assert_eq!(r.lens.temperature_c().unwrap(), 33.3125); // 1/16 °C steps

    // Focal-power mode: warming within the window costs nothing.
    r.device.set_temperature_c(25.0);
    r.lens.set_power_dpt(1.0).unwrap();
    r.clock.advance(100 * MS);
    let cool = r.device.optical_power_dpt();
    r.device.set_temperature_c(35.0);
    r.clock.advance(100 * MS);
    let warm = r.device.optical_power_dpt();
    assert!((cool - 1.0).abs() < 1e-3 && (warm - 1.0).abs() < 1e-3, "{cool} {warm}");

    // Current mode: the same warming moves the focus, and the firmware's estimate shows it.
    r.device.set_temperature_c(25.0);
    let ma = r.lens.set_current_ma(100.0).unwrap();
    assert!((ma - 100.0).abs() < 0.1, "{ma}");
    assert_eq!(r.device.mode(), OperatingMode::Current);
    assert_eq!(r.lens.state().target_dpt, None);
    r.clock.advance(100 * MS);
    let cool = r.device.optical_power_dpt();
    let reported_cool = r.lens.power_dpt().unwrap();
    r.device.set_temperature_c(35.0);
    r.clock.advance(100 * MS);
    let warm = r.device.optical_power_dpt();
    let reported_warm = r.lens.power_dpt().unwrap();
    assert!((warm - cool + 0.2).abs() < 0.01, "drift {}", warm - cool);
    assert!((reported_warm - reported_cool + 0.2).abs() < 0.011, "{reported_cool} {reported_warm}");

    // Back to focal power: the driver switches the mode itself.
    r.lens.set_power_dpt(0.0).unwrap();
    assert_eq!(r.device.mode(), OperatingMode::FocalPower);
    assert_eq!(r.lens.mode().unwrap(), Some(OperatingMode::FocalPower));
}

#[test]
fn current_is_range_checked_and_read_back() {
    let mut r = rig();
    let err = r.lens.set_current_ma(300.0).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::OutOfRange);
    assert!(err.to_string().contains("software current limits"), "{err}");
    let ma = r.lens.set_current_ma(-120.0).unwrap();
    assert!((ma + 120.0).abs() < 0.1);
    assert!((r.lens.current_ma().unwrap() + 120.0).abs() < 0.1);
    assert!((r.device.current_ma() + 120.0).abs() < 0.1);
}

#[test]
fn calls_before_any_device_answer_no_device() {
    let clock = ManualClock::new();
    let device = SimDevice::new(SimLensConfig::default(), clock.clone()).unwrap();
    device.unplug();
    let mut lens = LensDriver::new(device.connector(), test_config(), clock).unwrap();
    assert_eq!(lens.range_dpt().unwrap_err().kind(), ErrorKind::NoDevice);
    assert_eq!(lens.hardware_id().unwrap_err().kind(), ErrorKind::NoDevice);
    assert_eq!(lens.power_dpt().unwrap_err().kind(), ErrorKind::NoDevice);
    assert!(!lens.state().connected);
}
