//! End to end over a pseudo-terminal: the driver's real serial transport (`serialport`,
//! 115200 8N1, timeouts) against the simulated LD4 on the PTY master. The clock is manual, so
//! the lens dynamics and the reconnect backoff are deterministic; I/O timeouts are real but no
//! test asserts a duration.

use std::io::{Read, Write};
use std::sync::Arc;
use std::time::{Duration, Instant};

use coax_lens::protocol::{Reply, ReplyParser, Request};
use coax_lens::sim::{Fault, PtySimDevice, SimDevice, SimLensConfig};
use coax_lens::{
    DriverConfig, ErrorKind, LensDriver, LinkState, ManualClock, PortTarget, SerialConnector,
    SerialTransport, Transport,
};

use super::common::{MS, test_config};

struct PtyRig {
    clock: Arc<ManualClock>,
    sim: PtySimDevice,
    lens: LensDriver<SerialConnector>,
}

fn pty_rig_with(cfg: DriverConfig) -> PtyRig {
    let clock = ManualClock::new();
    let device = SimDevice::new(SimLensConfig::default(), clock.clone()).unwrap();
    let sim = PtySimDevice::spawn(device).unwrap();
    let connector = SerialConnector::new(PortTarget::Path(sim.path_string()));
    let mut lens = LensDriver::new(connector, cfg, clock.clone()).unwrap();
    lens.connect().unwrap();
    PtyRig { clock, sim, lens }
}

/// Replies cross two threads and the kernel here; a generous timeout keeps a busy machine from
/// turning into spurious retries (only the tests that lose replies on purpose wait it out).
fn pty_rig() -> PtyRig {
    pty_rig_with(DriverConfig { reply_timeout: Duration::from_millis(400), ..test_config() })
}

#[test]
fn start_up_and_focal_power_over_the_serial_stack() {
    let mut r = pty_rig();
    let hw = r.lens.hardware_id().unwrap();
    assert_eq!(hw.serial_number, "SIM00001");
    assert_eq!(hw.port, r.sim.path_string());
    assert_eq!(r.lens.range_dpt().unwrap().max_dpt, 3.0);

    for dpt in [2.5, -1.25, 0.0, 3.0, -2.0] {
        let set = r.lens.set_power_dpt(dpt).unwrap();
        assert_eq!(set.read_back_dpt, dpt);
        assert_eq!(r.lens.power_dpt().unwrap(), dpt);
        assert!(!r.lens.state().settled);
        r.clock.advance(25 * MS);
        assert!(r.lens.state().settled);
        assert!((r.sim.device().optical_power_dpt() - dpt).abs() < 0.05, "{dpt}");
    }
    assert_eq!(r.lens.temperature_c().unwrap(), 25.0);
    assert_eq!(r.lens.stats().request_retries, 0);
}

#[test]
fn out_of_range_is_refused_over_the_serial_stack() {
    let mut r = pty_rig();
    let err = r.lens.set_power_dpt(-2.5).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::OutOfRange);
    assert!(err.to_string().contains("-2.000 … +3.000 dpt"), "{err}");
}

#[test]
fn faults_on_the_serial_line_are_recovered() {
    let mut r = pty_rig();
    r.lens.set_power_dpt(1.75).unwrap();
    let dev = r.sim.device().clone();

    dev.inject(Fault::Garbage { replies: 5, len: 11 });
    for _ in 0..5 {
        assert_eq!(r.lens.power_dpt().unwrap(), 1.75);
    }
    dev.inject(Fault::CorruptCrc(1));
    assert_eq!(r.lens.power_dpt().unwrap(), 1.75);
    dev.inject(Fault::Truncate(1));
    assert_eq!(r.lens.power_dpt().unwrap(), 1.75);
    dev.inject(Fault::Deaf(1));
    assert_eq!(r.lens.power_dpt().unwrap(), 1.75);
    dev.inject(Fault::CorruptRequest(1));
    assert_eq!(r.lens.temperature_c().unwrap(), 25.0);
    dev.inject(Fault::DropSets(1));
    assert_eq!(r.lens.set_power_dpt(-0.5).unwrap().attempts, 2);

    let s = r.lens.stats();
    assert!(s.request_retries >= 4, "{s:?}");
    assert_eq!(s.set_resends, 1);
    assert_eq!(s.connects, 1, "no fault here needed a reconnect");
    assert!(dev.stats().replies_mangled >= 7);
}

#[test]
fn a_hung_device_is_reopened_on_the_same_port() {
    let mut r = pty_rig();
    r.lens.set_power_dpt(0.5).unwrap();
    r.sim.device().inject(Fault::Deaf(3));
    assert_eq!(r.lens.power_dpt().unwrap_err().kind(), ErrorKind::Timeout);
    assert!(matches!(r.lens.link_state(), LinkState::Down { .. }));
    assert_eq!(r.lens.power_dpt().unwrap(), 0.5);
    assert_eq!(r.lens.stats().connects, 2);
}

#[test]
fn unplug_and_replug_over_the_serial_stack() {
    let mut r = pty_rig();
    r.lens.set_power_dpt(2.0).unwrap();
    r.sim.unplug().unwrap();

    // The open port hangs up: the call fails with Disconnected instead of hanging or panicking.
    let err = r.lens.power_dpt().unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Disconnected, "{err}");
    // The port is gone: the reconnect attempt fails to open it, and then the backoff holds.
    let err = r.lens.power_dpt().unwrap_err();
    assert_eq!(err.kind(), ErrorKind::NoDevice, "{err}");
    assert!(err.to_string().contains(&r.sim.path_string()), "{err}");
    assert_eq!(r.lens.temperature_c().unwrap_err().kind(), ErrorKind::Disconnected);

    r.sim.replug().unwrap();
    r.clock.advance(Duration::from_millis(100));
    assert_eq!(r.lens.power_dpt().unwrap(), 2.0, "reconnected and the power restored");
    assert_eq!(r.lens.stats().connects, 2);
    r.clock.advance(25 * MS);
    assert!(r.lens.state().settled);
    assert!((r.sim.device().optical_power_dpt() - 2.0).abs() < 0.05);
}

#[test]
fn the_device_answers_raw_requests_and_refuses_a_bad_crc() {
    // The simulated device on its own, through a plain serialport handle: a good request gets
    // its reply, one with a broken CRC gets the firmware's error reply.
    let clock = ManualClock::new();
    let device = SimDevice::new(SimLensConfig::default(), clock).unwrap();
    let sim = PtySimDevice::spawn(device).unwrap();
    let mut port =
        serialport::new(sim.path_string(), 115_200).timeout(Duration::from_millis(200)).open().unwrap();

    let read_reply = |port: &mut Box<dyn serialport::SerialPort>| -> Reply {
        let mut parser = ReplyParser::new();
        let deadline = Instant::now() + Duration::from_secs(2);
        let mut buf = [0u8; 32];
        while Instant::now() < deadline {
            if let Ok(n) = port.read(&mut buf) {
                parser.feed(&buf[..n]);
                if let Some(Ok(reply)) = parser.poll() {
                    return reply;
                }
            }
        }
        panic!("no reply; pending {:02X?}", parser.pending());
    };

    port.write_all(&Request::Handshake.encode()).unwrap();
    assert_eq!(read_reply(&mut port), Reply::Ready);
    port.write_all(&Request::FirmwareType.encode()).unwrap();
    assert_eq!(read_reply(&mut port), Reply::FirmwareType(b'F'));

    let mut bad = Request::LensTemperature.encode().to_vec();
    let last = bad.len() - 1;
    bad[last] ^= 0xFF;
    port.write_all(&bad).unwrap();
    assert!(matches!(read_reply(&mut port), Reply::DeviceError(_)));
    assert_eq!(sim.device().stats().bad_crc_requests, 1);

    // Half a request, then silence: the device gives it up and answers the next one.
    port.write_all(&Request::DeviceId.encode()[..5]).unwrap();
    let partial = |want: bool| {
        let deadline = Instant::now() + Duration::from_secs(5);
        while sim.device().with_wire(|w, _| w.has_partial_request()) != want {
            assert!(
                Instant::now() < deadline,
                "the device never {} the half request",
                if want { "saw" } else { "dropped" }
            );
            std::thread::sleep(Duration::from_millis(1));
        }
    };
    partial(true);
    partial(false);
    port.write_all(&Request::GetMode.encode()).unwrap();
    assert_eq!(read_reply(&mut port), Reply::ActiveMode(1));
}

#[test]
fn the_serial_transport_reports_a_hang_up_as_disconnected() {
    let clock = ManualClock::new();
    let device = SimDevice::new(SimLensConfig::default(), clock).unwrap();
    let sim = PtySimDevice::spawn(device).unwrap();
    let mut t = SerialTransport::open(&sim.path_string()).unwrap();
    t.send(&Request::Handshake.encode()).unwrap();
    let mut buf = [0u8; 16];
    let mut got = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(2);
    while got.len() < 7 && Instant::now() < deadline {
        let n = t.recv(&mut buf, Duration::from_millis(50)).unwrap();
        got.extend_from_slice(&buf[..n]);
    }
    assert_eq!(got, b"Ready\r\n");
    // Nothing more comes: a timeout is Ok(0), not an error.
    assert_eq!(t.recv(&mut buf, Duration::from_millis(20)).unwrap(), 0);

    sim.unplug().unwrap();
    let err = t
        .recv(&mut buf, Duration::from_millis(50))
        .and_then(|_| t.send(&Request::GetMode.encode()))
        .and_then(|_| t.recv(&mut buf, Duration::from_millis(50)))
        .unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Disconnected, "{err}");
    assert_eq!(SerialTransport::open(&sim.path_string()).unwrap_err().kind(), ErrorKind::NoDevice);
}
