//! The driver against the simulated DLPC350: bring-up, what the controller ends up holding,
//! and the rules it enforces (validation bits, the 230 µs rule, a stopped sequence for changes).

use std::time::Duration;

use coax_projector::protocol::{
    Command, DisplayMode, ExposurePeriod, LedCurrent, LedEnable, LedSelect, LutEntry, PatternConfig,
    PowerMode, Request, SequenceCommand, TriggerType, ValidationStatus, Value,
};
use coax_projector::sim::SimConfig;
use coax_projector::{Error, ErrorKind};

use super::common::{five_shifts, rig};

#[test]
fn bring_up_programs_the_lut_and_the_sequence_runs() {
    let (device, mut p, clock) = rig(SimConfig::default());
    let program = five_shifts(2000, 2500);
    let status = p.program(&program).unwrap();
    assert!(!status.failed() && !status.busy());
    device.with_controller(|c| {
        assert_eq!(c.pattern_lut(), &program.lut[..]);
        assert_eq!(c.exposure(), ExposurePeriod { exposure_us: 2000, period_us: 2500 });
        assert_eq!(c.led_enable(), LedEnable { sequencer: true, ..LedEnable::default() });
        // The EVM register is 255 − level.
        assert_eq!(c.led_current(), LedCurrent { red: 255, green: 255, blue: 155 });
        assert_eq!(c.runs, 1, "the second start (out of video mode) does not restart the run");
    });
    // Frame by frame on the controller's clock: dark frame on image 3, shifts 0-2 on image 3,
    // shifts 3-4 on image 4, then it repeats.
    let expected = [(3, 0, 0), (3, 0, 4), (3, 1, 4), (3, 2, 4), (4, 0, 4), (4, 1, 4), (3, 0, 0)];
    for (i, &(image, plane, leds)) in expected.iter().enumerate() {
        let s = device.showing().unwrap();
        assert_eq!((s.image, s.lut.pattern, s.lut.leds.0), (image, plane, leds), "frame {i}");
        clock.advance(Duration::from_micros(2500));
    }
    let st = p.status().unwrap();
    assert!(st.main.sequencer_running());
    assert_eq!(st.display, DisplayMode::Pattern);
    assert_eq!(st.sequence, SequenceCommand::Start);
    assert!(!st.hw.has_error(), "{:?}", st.hw.errors());
    // Stopping reads back stopped; the DMD shows nothing.
    p.stop().unwrap();
    assert_eq!(device.showing(), None);
}

#[test]
fn a_run_once_sequence_ends_and_reads_stopped() {
    let (device, mut p, clock) = rig(SimConfig::default());
    let program = coax_projector::SequenceProgram { repeat: false, ..five_shifts(2000, 2000) };
    p.program(&program).unwrap();
    clock.advance(Duration::from_micros(6 * 2000));
    assert_eq!(device.showing(), None);
    assert_eq!(p.read(Command::Sequence).unwrap(), Value::Sequence(SequenceCommand::Stop));
}

#[test]
fn the_230_us_rule_is_refused_before_any_io() {
    let (device, mut p, _) = rig(SimConfig::default());
    p.connect().unwrap();
    let before = device.requests();
    let err = p.program(&five_shifts(2300, 2500)).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::InvalidInput);
    assert!(err.to_string().contains("period − 230 µs"), "{err}");
    assert_eq!(device.requests(), before, "nothing sent");
    // Exposure = period and a 230 µs gap are both fine.
    p.program(&five_shifts(2270, 2500)).unwrap();
    p.program(&five_shifts(2500, 2500)).unwrap();
}

#[test]
fn an_image_beyond_the_flash_is_refused_naming_the_count() {
    let (_, mut p, _) = rig(SimConfig { flash_images: 4, ..SimConfig::default() });
    p.connect().unwrap();
    let mut program = five_shifts(2000, 2000);
    program.images = vec![3, 4];
    let err = p.program(&program).unwrap_err();
    assert!(err.to_string().contains("flash image 4: the controller holds 4 images"), "{err}");
}

/// LUTs the host-side checks let through fail the controller's validation with the bit the
/// controller sets: an 8-bit pattern number beyond the B plane (bit 1), an exposure below the
/// configured minimum for the bit depth (bit 0).
#[test]
fn invalid_luts_fail_validation_the_way_the_controller_reports_it() {
    let (_, mut p, _) = rig(SimConfig::default());
    let mut program = five_shifts(2000, 2000);
    program.lut[2] = LutEntry::eight_bit(TriggerType::Internal, 5, LedSelect::BLUE, false);
    match p.program(&program) {
        Err(Error::Validation { status }) => {
            assert_eq!(status.0 & ValidationStatus::PATTERN_INVALID, ValidationStatus::PATTERN_INVALID);
            assert!(!status.busy());
        }
        other => panic!("expected a validation failure, got {other:?}"),
    }
    let mut min = [0; 8];
    min[7] = 5000;
    let (_, mut p, _) = rig(SimConfig { min_exposure_us: min, ..SimConfig::default() });
    match p.program(&five_shifts(2000, 2000)) {
        Err(Error::Validation { status }) => assert_eq!(status.0 & 1, 1, "{status:?}"),
        other => panic!("expected a validation failure, got {other:?}"),
    }
    // And the same controller accepts a long enough exposure.
    p.program(&five_shifts(5000, 5000)).unwrap();
}

/// Writes below the driver's checks: a raw exposure 100 µs short of the period warns (bit 4)
/// without failing; exposure above period fails (bit 0); a start without a passed validation
/// sets STATUS_HW's sequence-error bit and runs nothing.
#[test]
fn raw_protocol_rules_of_the_simulated_controller() {
    let (device, mut p, _) = rig(SimConfig::default());
    p.program(&five_shifts(2000, 2000)).unwrap();
    p.stop().unwrap();
    p.write(Value::ExposurePeriod(ExposurePeriod { exposure_us: 1900, period_us: 2000 })).unwrap();
    let s = p.validate().unwrap();
    assert_eq!(s.0 & ValidationStatus::SHORT_DARK_GAP, ValidationStatus::SHORT_DARK_GAP);
    p.write(Value::ExposurePeriod(ExposurePeriod { exposure_us: 2100, period_us: 2000 })).unwrap();
    assert!(matches!(p.validate(), Err(Error::Validation { .. })));
    p.start().unwrap();
    assert_eq!(device.showing(), None);
    let Value::HwStatus(hw) = p.read(Command::StatusHw).unwrap() else { panic!() };
    assert!(hw.sequence_error());
    // LUT control may change only while stopped: a NACK otherwise.
    p.write(Value::ExposurePeriod(ExposurePeriod { exposure_us: 2000, period_us: 2000 })).unwrap();
    p.validate().unwrap();
    p.start().unwrap();
    assert!(device.showing().is_some());
    let err = p
        .write(Value::PatternConfig(PatternConfig {
            lut_entries: 2,
            repeat: true,
            trig_out2_every: 1,
            image_entries: 1,
        }))
        .unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Refused);
    assert!(err.to_string().contains("PAT_CONFIG") && err.to_string().contains("NACK"), "{err}");
    // A read of a write-only command is refused by the encoder.
    assert!(p.send(&Request::Get(Command::MailboxData)).is_err());
}

#[test]
fn a_controller_in_standby_is_woken_first() {
    let (device, mut p, _) = rig(SimConfig { starts_in_standby: true, ..SimConfig::default() });
    p.program(&five_shifts(2000, 2000)).unwrap();
    assert_eq!(device.with_controller(|c| c.power()), PowerMode::Normal);
    assert!(device.showing().is_some());
}

#[test]
fn start_up_reads_version_and_flash_count() {
    let cfg = SimConfig { flash_images: 9, ..SimConfig::default() };
    let version = cfg.version;
    let (_, mut p, _) = rig(cfg);
    let info = p.connect().unwrap().clone();
    assert_eq!(info.flash_images, 9);
    assert_eq!(info.version, version);
    assert!(info.to_string().contains("app 3.0.0"), "{info}");
}
