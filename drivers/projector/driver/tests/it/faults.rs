//! Fault injection with the expected recovery: lost replies and noise are retried, a validation
//! that never finishes and a controller that stops answering are reported, and a disconnect in
//! the middle of programming is reported and followed by a reconnect that programs again.

use coax_projector::ErrorKind;
use coax_projector::protocol::Command;
use coax_projector::sim::{Fault, SimConfig};

use super::common::{five_shifts, rig};

#[test]
fn a_lost_reply_is_sent_again() {
    let (device, mut p, _) = rig(SimConfig::default());
    p.connect().unwrap();
    device.inject(Fault::NoReply(1));
    p.program(&five_shifts(2000, 2000)).unwrap();
    assert_eq!(p.stats().retries, 1);
}

#[test]
fn noise_instead_of_a_reply_is_discarded_and_the_request_sent_again() {
    let (device, mut p, _) = rig(SimConfig::default());
    p.connect().unwrap();
    device.inject(Fault::Garbage(2));
    p.program(&five_shifts(2000, 2000)).unwrap();
    let st = p.stats();
    assert!(st.parse_errors > 0, "{st:?}");
    assert_eq!(st.retries, 2, "{st:?}");
}

#[test]
fn a_controller_that_stops_answering_times_out_naming_the_command() {
    let (device, mut p, _) = rig(SimConfig::default());
    p.connect().unwrap();
    device.inject(Fault::NoReply(100));
    let err = p.read(Command::StatusHw).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Timeout);
    assert!(err.to_string().contains("STATUS_HW") && err.to_string().contains("no reply"), "{err}");
    assert_eq!(p.stats().retries, 2);
}

#[test]
fn a_validation_that_never_finishes_is_reported_busy() {
    let (device, mut p, _) = rig(SimConfig::default());
    device.inject(Fault::StuckBusy);
    let err = p.program(&five_shifts(2000, 2000)).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Validation);
    assert!(err.to_string().contains("did not finish") && err.to_string().contains("busy"), "{err}");
    assert_eq!(device.showing(), None, "not started");
}

/// Unplugged after 9 requests of the bring-up (inside the mailbox writes): the error says
/// disconnected, calls fail with no device while it is away, and after a replug the next
/// program reconnects (a second connect) and the controller, fresh from power-on, runs again.
#[test]
fn a_disconnect_mid_sequence_is_reported_and_the_driver_reconnects() {
    let (device, mut p, _) = rig(SimConfig::default());
    p.connect().unwrap();
    device.inject(Fault::UnplugAfter(9));
    let err = p.program(&five_shifts(2000, 2000)).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Disconnected, "{err}");
    assert!(!p.is_connected());
    assert_eq!(p.stats().disconnects, 1);
    let err = p.program(&five_shifts(2000, 2000)).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::NoDevice, "{err}");
    device.replug();
    p.program(&five_shifts(2000, 2000)).unwrap();
    assert_eq!(device.connects(), 2);
    assert!(device.showing().is_some());
    assert_eq!(p.stats().connects, 2);
}
