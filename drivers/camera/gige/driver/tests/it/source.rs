//! The emulator behind the camera_grabber's `Camera` trait: software-triggered exposures become
//! contract-v1 RawFrames with the grabber's labels; a killed camera fails captures (reported,
//! not panicked) and the next capture after its restart reconnects on its own.

use super::common::{Emulator, LOOPBACK, emulator_lock};
use coax_camera::{Camera, Exposure};
use coax_gige::{GigeConfig, GigeSource, SourceConfig, Trigger};
use coax_msgs::mosaic::RawMosaic;
use std::time::{Duration, Instant};

fn exposure(sequence: u64) -> Exposure {
    Exposure {
        sequence,
        stamp_ns: 1_000_000 + sequence,
        time_s: 0.0,
        subrange: (sequence % 3) as u8,
        lens_power_dpt: Some(1.5),
        lens_settled: true,
        pattern_id: sequence as u16,
        pattern_shift: 0,
    }
}

#[test]
fn software_triggered_raw_frames_and_recovery() -> anyhow::Result<()> {
    let _turn = emulator_lock();
    let mut emu = Emulator::start()?;
    let mut src = GigeSource::open(SourceConfig {
        camera: GigeConfig::new(LOOPBACK),
        trigger: Trigger::Software,
        exposure_us: Some(2000.0),
        pixel_format: Some("Mono8".into()),
        mosaic: "RGBN".into(),
        frame_timeout_ms: 2000,
    })?;
    println!("hardware id: {}", src.hardware_id());
    assert!(src.hardware_id().contains("GV01"));
    for seq in 0..10 {
        let raw = src.capture(&exposure(seq))?.expect("a camera does not end");
        assert_eq!((raw.sequence, raw.pattern_id, raw.subrange), (seq, seq as u16, (seq % 3) as u8));
        assert_eq!((raw.image.width, raw.image.height, raw.bit_depth), (512, 512, 8));
        assert_eq!(raw.exposure_us, 2000.0);
        assert_eq!(raw.mosaic, "RGBN");
        let m = RawMosaic::from_raw_frame(&raw)?;
        assert_eq!((m.nir_width(), m.nir_height()), (256, 256));
    }
    println!("counters: {:?}", src.camera().frame_counters());

    emu.kill();
    let e = src.capture(&exposure(10)).expect_err("a frame from a killed camera");
    println!("capture with the camera gone: {e}");
    emu.restart()?;
    // the heartbeat has to notice the loss before the driver reconnects; captures fail until then
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut failures = 0;
    let raw = loop {
        match src.capture(&exposure(11)) {
            Ok(raw) => break raw.expect("a camera does not end"),
            Err(e) if Instant::now() < deadline => {
                failures += 1;
                println!("capture while recovering: {e}");
            }
            Err(e) => return Err(e.into()),
        }
    };
    println!("recovered after {failures} failed capture(s)");
    assert_eq!((raw.sequence, raw.image.width), (11, 512));
    assert_eq!(raw.exposure_us, 2000.0, "settings re-applied after the reconnect");
    Ok(())
}
