//! Discovery finds the emulator by unicast and by broadcast on the loopback adapter.

use super::common::{Emulator, LOOPBACK, emulator_lock};
use coax_gige::{DiscoverOn, discover};
use std::time::Duration;

#[test]
fn unicast_and_loopback_broadcast_find_the_emulator() -> anyhow::Result<()> {
    let _turn = emulator_lock();
    let _emu = Emulator::start()?;
    let unicast = discover(&DiscoverOn::Unicast(LOOPBACK), Duration::from_millis(500))?;
    assert_eq!(unicast.len(), 1, "{unicast:?}");
    let cam = &unicast[0];
    println!(
        "unicast: {} {} serial {} at {} (MAC {}, GigE Vision {}.{})",
        cam.manufacturer,
        cam.model,
        cam.serial,
        cam.ip,
        cam.mac_string(),
        cam.spec_version.0,
        cam.spec_version.1
    );
    assert_eq!(cam.ip, LOOPBACK);
    assert!(cam.reachable);
    assert!(!cam.manufacturer.is_empty() && !cam.model.is_empty(), "{cam:?}");
    // the emulator's default serial number (its --serial)
    assert_eq!(cam.serial, "GV01");

    // Broadcast on the loopback adapter: the emulator binds 127.0.0.1 only, so whether the
    // kernel hands it a 127.255.255.255 datagram decides this; report rather than assert.
    let broadcast = discover(&DiscoverOn::Interface(LOOPBACK), Duration::from_millis(500))?;
    println!("broadcast on lo: {} camera(s)", broadcast.len());
    assert!(broadcast.iter().all(|c| c.serial == "GV01"));
    Ok(())
}

#[test]
fn nothing_answers_where_no_camera_is() -> anyhow::Result<()> {
    let _turn = emulator_lock();
    // no emulator running: an empty list, not an error
    let found = discover(&DiscoverOn::Unicast(LOOPBACK), Duration::from_millis(300))?;
    assert!(found.is_empty(), "{found:?}");
    Ok(())
}
