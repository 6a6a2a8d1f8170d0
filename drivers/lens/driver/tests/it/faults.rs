//! Fault injection against the simulated LD4 in memory: lost replies, lost set commands,
//! corrupt CRCs, garbage, truncated replies, corrupted requests, stray bytes, a device that
//! hangs, and unplugging — each with the recovery the driver promises.

use std::time::Duration;

use coax_lens::protocol::{Reply, Request};
use coax_lens::sim::{Fault, SimLensConfig};
use coax_lens::{ErrorKind, LinkState};
use proptest::prelude::*;

use super::common::{MS, rig, rig_with, test_config};

#[test]
fn a_lost_reply_times_out_and_the_request_is_sent_again() {
    let mut r = rig();
    r.lens.set_power_dpt(1.0).unwrap();
    r.device.inject(Fault::Deaf(1));
    assert_eq!(r.lens.power_dpt().unwrap(), 1.0);
    assert_eq!(r.lens.stats().request_retries, 1);
    assert_eq!(r.device.stats().requests_lost, 1);
    assert!(matches!(r.lens.link_state(), LinkState::Connected { .. }));
}

#[test]
fn a_lost_set_command_is_caught_by_the_read_back_and_sent_again() {
    let mut r = rig();
    r.device.inject(Fault::DropSets(1));
    let set = r.lens.set_power_dpt(1.5).unwrap();
    assert_eq!(set.attempts, 2);
    assert_eq!(r.lens.stats().set_resends, 1);
    let sets = r.device.history().iter().filter(|q| **q == Request::SetFocalPower(300)).count();
    assert_eq!(sets, 1, "one PwDA lost on the way, one handled");
    r.clock.advance(50 * MS);
    assert!((r.device.optical_power_dpt() - 1.5).abs() < 1e-3);
}

#[test]
fn a_set_that_never_sticks_is_reported_not_dropped() {
    let mut r = rig();
    r.lens.set_power_dpt(0.5).unwrap();
    r.device.inject(Fault::DropSets(10));
    let err = r.lens.set_power_dpt(2.0).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::NotConfirmed);
    let text = err.to_string();
    assert!(text.contains("+2.000") && text.contains("+0.500") && text.contains("3 attempts"), "{text}");
    // The driver no longer claims a target it could not confirm.
    assert_eq!(r.lens.state().target_dpt, None);
    assert!(!r.lens.state().settled);
    r.device.clear_faults();
    r.lens.set_power_dpt(2.0).unwrap();
    assert_eq!(r.lens.state().target_dpt, Some(2.0));
}

#[test]
fn a_corrupt_crc_is_rejected_and_the_request_retried() {
    let mut r = rig();
    r.lens.set_power_dpt(-1.0).unwrap();
    r.device.inject(Fault::CorruptCrc(2));
    assert_eq!(r.lens.power_dpt().unwrap(), -1.0);
    assert_eq!(r.lens.temperature_c().unwrap(), 25.0);
    let s = r.lens.stats();
    assert_eq!(s.request_retries, 2);
    assert!(s.parse_errors >= 2, "{s:?}");
}

#[test]
fn garbage_before_replies_is_skipped() {
    let mut r = rig();
    r.lens.set_power_dpt(2.25).unwrap();
    // Random bytes, lead letters included: some look like the start of a longer reply and hold
    // the real one back until the line goes quiet.
    r.device.inject(Fault::Garbage { replies: 20, len: 9 });
    for _ in 0..20 {
        assert_eq!(r.lens.power_dpt().unwrap(), 2.25);
    }
    assert_eq!(r.device.stats().replies_mangled, 20);
    assert!(r.lens.stats().parse_errors > 0);
}

#[test]
fn a_truncated_reply_is_retried() {
    let mut r = rig();
    r.device.inject(Fault::Truncate(1));
    assert_eq!(r.lens.temperature_c().unwrap(), 25.0);
    assert_eq!(r.lens.stats().request_retries, 1);
}

#[test]
fn stray_bytes_and_stale_replies_are_drained_before_a_request() {
    let mut r = rig();
    r.lens.set_power_dpt(0.25).unwrap();
    // Noise and a well-formed but stale focal-power reply, waiting before the next request.
    r.device.noise(b"\xff\x00junk");
    r.device.noise(&Reply::FocalPower(-999).encode());
    assert_eq!(r.lens.power_dpt().unwrap(), 0.25);
    let s = r.lens.stats();
    assert!(s.stray_bytes > 0 && s.stale_replies >= 1, "{s:?}");
    assert_eq!(s.request_retries, 0);
}

#[test]
fn an_error_reply_to_a_corrupted_query_is_retried() {
    let mut r = rig();
    r.device.inject(Fault::CorruptRequest(1));
    assert_eq!(r.lens.temperature_c().unwrap(), 25.0);
    assert_eq!(r.device.stats().bad_crc_requests, 1);
    assert_eq!(r.lens.stats().device_errors, 1);
    assert_eq!(r.lens.stats().request_retries, 1);
}

#[test]
fn a_corrupted_set_command_is_refused_by_the_device_and_sent_again() {
    let mut r = rig();
    r.device.inject(Fault::CorruptRequest(1));
    let set = r.lens.set_power_dpt(-0.75).unwrap();
    assert_eq!(set.attempts, 2, "the refused PwDA is caught by the read-back");
    assert_eq!(r.device.stats().bad_crc_requests, 1);
    assert!(r.lens.stats().device_errors >= 1, "the device's error reply was seen");
}

#[test]
fn old_firmware_crc_error_replies_are_understood() {
    let sim = SimLensConfig { crc_error_code: None, ..SimLensConfig::default() };
    let mut r = rig_with(sim, test_config());
    r.device.inject(Fault::CorruptRequest(1));
    assert_eq!(r.lens.temperature_c().unwrap(), 25.0);
    assert_eq!(r.lens.stats().device_errors, 1);
}

#[test]
fn a_device_that_stops_answering_is_closed_and_reopened() {
    let mut r = rig();
    r.lens.set_power_dpt(1.0).unwrap();
    // Three lost requests in a row: the request fails after its retries and the link is reset.
    r.device.inject(Fault::Deaf(3));
    let err = r.lens.temperature_c().unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Timeout, "{err}");
    assert!(matches!(r.lens.link_state(), LinkState::Down { .. }), "{:?}", r.lens.link_state());
    // The next call reconnects at once (handshake, start-up) and restores the focal power.
    assert_eq!(r.lens.temperature_c().unwrap(), 25.0);
    let s = r.lens.stats();
    assert_eq!((s.connects, s.disconnects), (2, 1));
    assert_eq!(r.lens.power_dpt().unwrap(), 1.0);
    let handshakes = r.device.history().iter().filter(|q| **q == Request::Handshake).count();
    assert_eq!(handshakes, 2);
}

#[test]
fn unplug_and_replug_reconnects_with_backoff_and_restores_the_power() {
    let mut r = rig();
    r.lens.set_power_dpt(1.0).unwrap();
    r.clock.advance(100 * MS);
    assert!(r.lens.state().settled);

    r.device.unplug();
    let err = r.lens.power_dpt().unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Disconnected, "{err}");
    assert!(!r.lens.state().connected && !r.lens.state().settled);

    // First reconnect attempt at once: the device is gone.
    assert_eq!(r.lens.power_dpt().unwrap_err().kind(), ErrorKind::NoDevice);
    assert_eq!(r.lens.stats().failed_connects, 1);
    // Within the backoff no attempt is made; the caller gets an answer at once.
    for _ in 0..5 {
        let err = r.lens.set_power_dpt(0.0).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::Disconnected);
        assert!(err.to_string().contains("next reconnect attempt in"), "{err}");
    }
    assert_eq!(r.lens.stats().failed_connects, 1);
    // Each failed attempt doubles the delay: 100, 200, 400 ms.
    let mut expected = Duration::from_millis(100);
    for attempt in 2..=4 {
        match r.lens.link_state() {
            LinkState::Down { retry_in, failed_attempts, .. } => {
                assert_eq!(retry_in, expected);
                assert_eq!(failed_attempts, attempt - 1);
            }
            other => panic!("{other:?}"),
        }
        r.clock.advance(expected);
        assert_eq!(r.lens.power_dpt().unwrap_err().kind(), ErrorKind::NoDevice);
        assert_eq!(r.lens.stats().failed_connects, u64::from(attempt));
        expected *= 2;
    }

    r.device.replug();
    r.clock.advance(expected);
    // Reconnected: start-up ran again and the last confirmed power was sent again (the
    // handshake had zeroed the current).
    assert_eq!(r.lens.power_dpt().unwrap(), 1.0);
    assert_eq!(r.lens.stats().connects, 2);
    let state = r.lens.state();
    assert!(state.connected && !state.settled, "the lens moves back: {state:?}");
    r.clock.advance(25 * MS);
    assert!(r.lens.state().settled);
    assert!((r.device.optical_power_dpt() - 1.0).abs() < 0.02);
}

#[test]
fn the_backoff_is_capped() {
    let cfg = coax_lens::DriverConfig {
        backoff_initial: Duration::from_millis(100),
        backoff_max: Duration::from_millis(700),
        ..test_config()
    };
    let mut r = rig_with(SimLensConfig::default(), cfg);
    r.device.unplug();
    let _ = r.lens.power_dpt();
    for _ in 0..8 {
        let _ = r.lens.power_dpt();
        let LinkState::Down { retry_in, .. } = r.lens.link_state() else { panic!() };
        assert!(retry_in <= Duration::from_millis(700), "{retry_in:?}");
        r.clock.advance(retry_in);
    }
    let LinkState::Down { retry_in, .. } = r.lens.link_state() else { panic!() };
    assert_eq!(retry_in, Duration::ZERO, "an attempt is due");
    let _ = r.lens.power_dpt();
    let LinkState::Down { retry_in, .. } = r.lens.link_state() else { panic!() };
    assert_eq!(retry_in, Duration::from_millis(700));
}

/// Operations a caller may make.
#[derive(Debug, Clone, Copy)]
enum Op {
    Set(f64),
    Get,
    Temperature,
    Current(f64),
    Advance(u64),
}

fn ops() -> impl Strategy<Value = Op> {
    prop_oneof![
        (-3.0f64..4.0).prop_map(Op::Set),
        Just(Op::Get),
        Just(Op::Temperature),
        (-300.0f64..300.0).prop_map(Op::Current),
        (0u64..300).prop_map(Op::Advance),
    ]
}

fn faults() -> impl Strategy<Value = Option<Fault>> {
    prop_oneof![
        3 => Just(None),
        1 => (1u32..4).prop_map(|n| Some(Fault::Deaf(n))),
        1 => (1u32..4).prop_map(|n| Some(Fault::DropSets(n))),
        1 => (1u32..4, 1usize..12).prop_map(|(replies, len)| Some(Fault::Garbage { replies, len })),
        1 => (1u32..4).prop_map(|n| Some(Fault::CorruptCrc(n))),
        1 => (1u32..4).prop_map(|n| Some(Fault::Truncate(n))),
        1 => (1u32..4).prop_map(|n| Some(Fault::CorruptRequest(n))),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// Any mix of faults and calls: every call answers Ok or a typed error (never a panic),
    /// and once the faults stop the driver works again without being rebuilt.
    #[test]
    fn the_driver_survives_any_fault_sequence(
        steps in proptest::collection::vec((faults(), ops(), any::<bool>()), 1..40)
    ) {
        let mut r = rig();
        for (fault, op, unplug) in steps {
            if let Some(f) = fault {
                r.device.inject(f);
            }
            if unplug {
                if r.device.is_plugged() { r.device.unplug() } else { r.device.replug() }
            }
            let result = match op {
                Op::Set(dpt) => r.lens.set_power_dpt(dpt).map(|_| ()),
                Op::Get => r.lens.power_dpt().map(|_| ()),
                Op::Temperature => r.lens.temperature_c().map(|_| ()),
                Op::Current(ma) => r.lens.set_current_ma(ma).map(|_| ()),
                Op::Advance(ms) => { r.clock.advance(Duration::from_millis(ms)); Ok(()) }
            };
            // Outside the lens's range is refused as such, whatever state the link is in.
            let out_of_range = match op {
                Op::Set(dpt) => !(-2.0..=3.0).contains(&dpt),
                Op::Current(ma) => ma.abs() > 292.8,
                _ => false,
            };
            if out_of_range {
                let kind = result.as_ref().err().map(coax_lens::Error::kind);
                prop_assert_eq!(kind, Some(ErrorKind::OutOfRange), "{:?} {:?}", op, result);
            }
            if let Err(e) = &result {
                prop_assert!(!e.to_string().is_empty());
            }
        }
        // Recovery: faults off, device plugged in, backoff elapsed.
        r.device.clear_faults();
        r.device.replug();
        r.clock.advance(Duration::from_secs(10));
        let mut ok = false;
        for _ in 0..3 {
            if r.lens.set_power_dpt(0.5).is_ok() {
                ok = true;
                break;
            }
            r.clock.advance(Duration::from_secs(10));
        }
        prop_assert!(ok, "driver did not recover: {:?} {:?}", r.lens.link_state(), r.lens.stats());
        prop_assert_eq!(r.lens.power_dpt().unwrap(), 0.5);
        r.clock.advance(30 * MS);
        prop_assert!(r.lens.state().settled);
        prop_assert!((r.device.optical_power_dpt() - 0.5).abs() < 0.02);
    }
}
