//! Tests against a real LD4 + lens. Opt-in: build with `--features hardware-tests` and name the
//! port in `COAX_LENS_PORT` (a path, or `find` to search by USB description). Without the
//! feature they are ignored. They move the lens within its range and leave it at the power it
//! had before.

use std::time::Duration;

use coax_lens::{DriverConfig, ErrorKind, PortMatch, PortTarget, SerialLens};

fn port() -> PortTarget {
    match std::env::var("COAX_LENS_PORT") {
        Ok(p) if p == "find" => PortTarget::Find(PortMatch::default()),
        Ok(p) if !p.is_empty() => PortTarget::Path(p),
        _ => panic!("set COAX_LENS_PORT to the LD4's port (e.g. /dev/ttyACM0, or `find`) for hardware tests"),
    }
}

/// The port is opened exclusively, and the tests run in parallel threads: one at a time.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn open() -> (std::sync::MutexGuard<'static, ()>, SerialLens) {
    let guard = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    (guard, SerialLens::open(port(), DriverConfig::default()).expect("open the LD4"))
}

#[test]
#[cfg_attr(
    not(feature = "hardware-tests"),
    ignore = "needs a real LD4: --features hardware-tests, COAX_LENS_PORT"
)]
fn hardware_start_up_reports_identity_and_range() {
    let (_one, lens) = open();
    let info = lens.info().unwrap();
    eprintln!("{}", info.hardware);
    eprintln!("range {} (device {}), status {}", info.range, info.device_range, info.status);
    assert!(info.hardware.max_current_ma > 100.0 && info.hardware.max_current_ma < 400.0);
    assert!(info.range.min_dpt < info.range.max_dpt);
    assert!(!info.hardware.serial_number.is_empty());
}

#[test]
#[cfg_attr(
    not(feature = "hardware-tests"),
    ignore = "needs a real LD4: --features hardware-tests, COAX_LENS_PORT"
)]
fn hardware_focal_power_is_read_back() {
    let (_one, mut lens) = open();
    let range = lens.range_dpt().unwrap();
    let before = lens.power_dpt().unwrap().clamp(range.min_dpt, range.max_dpt);
    for fraction in [0.25, 0.5, 0.75] {
        let dpt = range.min_dpt + fraction * (range.max_dpt - range.min_dpt);
        let set = lens.set_power_dpt(dpt).unwrap();
        assert!((set.read_back_dpt - dpt).abs() <= 0.0051, "{set:?}");
        std::thread::sleep(Duration::from_millis(30));
        assert!(lens.state().settled);
        assert!((lens.power_dpt().unwrap() - dpt).abs() <= 0.0051);
    }
    lens.set_power_dpt(before).unwrap();
}

#[test]
#[cfg_attr(
    not(feature = "hardware-tests"),
    ignore = "needs a real LD4: --features hardware-tests, COAX_LENS_PORT"
)]
fn hardware_out_of_range_is_refused() {
    let (_one, mut lens) = open();
    let range = lens.range_dpt().unwrap();
    let err = lens.set_power_dpt(range.max_dpt + 0.5).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::OutOfRange);
}

#[test]
#[cfg_attr(
    not(feature = "hardware-tests"),
    ignore = "needs a real LD4: --features hardware-tests, COAX_LENS_PORT"
)]
fn hardware_temperature_is_plausible() {
    let (_one, mut lens) = open();
    let t = lens.temperature_c().unwrap();
    assert!((0.0..70.0).contains(&t), "{t} °C");
}
