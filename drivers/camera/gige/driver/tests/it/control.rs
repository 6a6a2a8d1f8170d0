//! Features by SFNC name: read, set, read back, refusals; clean release of the privilege.

use super::common::{Emulator, LOOPBACK, connect, emulator_lock};
use coax_gige::{ErrorKind, GainFeature, GigeCamera, GigeConfig, Trigger};
use std::time::Duration;

#[test]
fn features_resolve_and_sets_read_back() -> anyhow::Result<()> {
    let _turn = emulator_lock();
    let _emu = Emulator::start()?;
    let mut cam = connect()?;
    let id = cam.identity();
    println!("identity: {id:?}; features: {:?}", cam.features());
    assert!(!id.vendor.is_empty() && !id.model.is_empty());
    // the emulator speaks GigE Vision 1.x SFNC names: the driver must find them
    assert_eq!(cam.features().exposure.as_deref(), Some("ExposureTimeAbs"));
    assert_eq!(cam.features().gain, Some(GainFeature::Raw("GainRaw".into())));
    assert!(cam.features().trigger && cam.features().trigger_selector && cam.features().trigger_software);

    // exposure, µs
    let (min_us, max_us) = cam.exposure_range_us()?;
    println!("exposure {} µs, range {min_us}..={max_us} µs", cam.exposure_us()?);
    assert_eq!(cam.set_exposure_us(5000.0)?, 5000.0);
    assert_eq!(cam.exposure_us()?, 5000.0);
    let refused = cam.set_exposure_us(max_us * 2.0).unwrap_err();
    assert_eq!(refused.kind(), ErrorKind::Request, "{refused}");
    assert!(refused.to_string().contains("outside"), "{refused}");
    assert_eq!(cam.exposure_us()?, 5000.0, "a refused set leaves the exposure alone");

    // image size, pixel format, payload
    assert_eq!(cam.set_size_px(640, 480)?, (640, 480));
    assert_eq!((cam.width_px()?, cam.height_px()?), (640, 480));
    assert_eq!(cam.payload_size_bytes()?, 640 * 480);
    let formats = cam.pixel_formats()?;
    assert!(formats.iter().any(|f| f == "Mono16"), "{formats:?}");
    assert_eq!(cam.set_pixel_format("Mono16")?, "Mono16");
    assert_eq!(cam.payload_size_bytes()?, 640 * 480 * 2);
    let bad = cam.set_pixel_format("NoSuchFormat").unwrap_err();
    assert_eq!(bad.kind(), ErrorKind::Request, "{bad}");
    let too_wide = cam.set_size_px(100_000, 480).unwrap_err();
    assert_eq!(too_wide.kind(), ErrorKind::Request, "{too_wide}");

    // gain (device units) and trigger
    assert_eq!(cam.set_gain(3.0)?, 3.0);
    cam.set_trigger(&Trigger::Software)?;
    assert_eq!(cam.genicam().get_enum("TriggerMode")?, "On");
    assert_eq!(cam.genicam().get_enum("TriggerSource")?, "Software");
    // the hardware trigger of hardware.md §4 (the emulator's only line is Line0; it never
    // sees an edge, so this checks the settings, not the timing)
    cam.set_trigger(&Trigger::Line("Line0".into()))?;
    assert_eq!(cam.genicam().get_enum("TriggerSelector")?, "FrameStart");
    assert_eq!(cam.genicam().get_enum("TriggerSource")?, "Line0");
    assert_eq!(cam.genicam().get_enum("TriggerMode")?, "On");
    let no_line = cam.set_trigger(&Trigger::Line("Line7".into())).unwrap_err();
    assert_eq!(no_line.kind(), ErrorKind::Request, "{no_line}");
    cam.set_trigger(&Trigger::FreeRun)?;
    assert_eq!(cam.genicam().get_enum("TriggerMode")?, "Off");

    // stop cleanly: the privilege is given back, so a second client gets it at once
    cam.close(Duration::from_millis(500))?;
    let again = GigeCamera::connect(GigeConfig::new(LOOPBACK))?;
    assert!(again.is_connected());
    Ok(())
}

#[test]
fn a_second_client_is_refused_control() -> anyhow::Result<()> {
    let _turn = emulator_lock();
    let _emu = Emulator::start()?;
    let first = connect()?;
    // A real camera answers ACCESS_DENIED; aravis's emulator ignores every command from an
    // address other than its controller's, so the second client times out instead.
    let e = GigeCamera::connect(GigeConfig::new(LOOPBACK)).expect_err("a second controller got in");
    println!("second controller: {e}");
    assert!(matches!(e.kind(), ErrorKind::ControlDenied | ErrorKind::NoDevice), "{e}");
    assert!(first.is_connected());
    Ok(())
}
