//! The emulator is killed mid-stream and started again: the driver sees the link go, and
//! reconnects and streams once the camera is back.

use super::common::{Emulator, connect, emulator_lock};
use coax_gige::ErrorKind;
use std::time::{Duration, Instant};

#[test]
fn survives_the_camera_being_killed_and_restarted() -> anyhow::Result<()> {
    let _turn = emulator_lock();
    let mut emu = Emulator::start()?;
    let mut cam = connect()?;
    cam.set_size_px(320, 240)?;
    cam.start_stream()?;
    for _ in 0..3 {
        cam.next_frame(Duration::from_secs(3))?;
    }

    emu.kill();
    // frames stop; the next wait times out rather than hanging or panicking
    let mut timed_out = false;
    for _ in 0..20 {
        match cam.next_frame(Duration::from_millis(500)) {
            Ok(_) => continue, // frames already buffered before the kill
            Err(e) => {
                assert_eq!(e.kind(), ErrorKind::FrameTimeout, "{e}");
                timed_out = true;
                break;
            }
        }
    }
    assert!(timed_out, "frames kept coming from a killed camera");
    // the heartbeat notices: control is lost within a few heartbeat periods
    let killed_at = Instant::now();
    let lost_by = killed_at + Duration::from_secs(15);
    while cam.is_connected() && Instant::now() < lost_by {
        std::thread::sleep(Duration::from_millis(100));
    }
    println!(
        "connected after the kill: {} ({} ms after it)",
        cam.is_connected(),
        killed_at.elapsed().as_millis()
    );
    assert!(!cam.is_connected(), "the link still looks up 15 s after the camera died");

    emu.restart()?;
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut attempts = 0;
    loop {
        attempts += 1;
        match cam.reconnect() {
            Ok(()) => break,
            Err(e) if Instant::now() < deadline => {
                println!("reconnect attempt {attempts}: {e}");
                std::thread::sleep(Duration::from_millis(300));
            }
            Err(e) => return Err(e.into()),
        }
    }
    println!("reconnected after {attempts} attempt(s)");
    // the restarted emulator is a fresh camera: its settings are its defaults again
    assert_eq!((cam.width_px()?, cam.height_px()?), (512, 512));
    cam.start_stream()?;
    let mut ids = Vec::new();
    for _ in 0..5 {
        ids.push(cam.next_frame(Duration::from_secs(3))?.frame_id);
    }
    println!("frame ids after reconnect: {ids:?}");
    let stats = cam.stop_stream()?;
    println!("stats after reconnect: {stats:?}");
    cam.close(Duration::from_millis(500))?;
    Ok(())
}
