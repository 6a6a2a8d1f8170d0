//! The real transport: the LD4's USB CDC serial port through `serialport` (built without
//! libudev; ports are enumerated from sysfs), 115200 8N1, no flow control, with timeouts.
//!
//! A port is named by path or found by its USB description ([`PortMatch`]): public drivers find
//! the LD4 by "Optotune" in the port description, and one source gives VID:PID 03EB:2018 (an
//! Atmel CDC ID; both are `[1]` in hardware.md §1.1, hence configurable).

use std::io::{self, Read, Write};
use std::time::Duration;

use coax_lens_protocol::BAUD_RATE;
use serialport::SerialPort;

use crate::error::{Error, Result};
use crate::transport::{Connector, Transport};

/// How long one `write` may block before the port counts as stuck.
const WRITE_TIMEOUT: Duration = Duration::from_millis(500);

/// Which port to open.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PortTarget {
    /// A device path (`/dev/ttyACM0`, a `/dev/serial/by-id/…` link, `COM3`).
    Path(String),
    /// The one USB serial port matching a description.
    Find(PortMatch),
}

impl std::fmt::Display for PortTarget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PortTarget::Path(p) => write!(f, "{p}"),
            PortTarget::Find(m) => write!(f, "{m}"),
        }
    }
}

/// How to recognise the LD4 among the USB serial ports.
///
/// A port matches when its USB manufacturer or product string contains `description`
/// (case-insensitive) **or** its VID:PID equals `vid_pid`, and, if `serial_number` is set, its
/// USB serial number equals it. If several ports match, those matching the description win;
/// if that still leaves more than one, the choice is refused (name a serial number or a path).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PortMatch {
    /// Text in the USB manufacturer/product string.
    pub description: Option<String>,
    /// USB vendor and product ID.
    pub vid_pid: Option<(u16, u16)>,
    /// USB serial number (exact).
    pub serial_number: Option<String>,
}

impl Default for PortMatch {
    fn default() -> Self {
        Self { description: Some("Optotune".into()), vid_pid: Some((0x03EB, 0x2018)), serial_number: None }
    }
}

impl std::fmt::Display for PortMatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut parts = Vec::new();
        if let Some(d) = &self.description {
            parts.push(format!("description containing {d:?}"));
        }
        if let Some((v, p)) = self.vid_pid {
            parts.push(format!("USB ID {v:04X}:{p:04X}"));
        }
        write!(
            f,
            "the USB serial port with {}",
            if parts.is_empty() { "any ID".into() } else { parts.join(" or ") }
        )?;
        if let Some(s) = &self.serial_number {
            write!(f, " and serial number {s:?}")?;
        }
        Ok(())
    }
}

/// USB details of a serial port.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct UsbDetails {
    /// vendor ID
    pub vid: u16,
    /// product ID
    pub pid: u16,
    /// manufacturer string
    pub manufacturer: Option<String>,
    /// product string
    pub product: Option<String>,
    /// serial number string
    pub serial_number: Option<String>,
}

/// A serial port present on the machine.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PortCandidate {
    /// device path
    pub path: String,
    /// USB details, for USB serial ports
    pub usb: Option<UsbDetails>,
}

impl std::fmt::Display for PortCandidate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.path)?;
        if let Some(u) = &self.usb {
            write!(f, " (USB {:04X}:{:04X}", u.vid, u.pid)?;
            for s in [&u.manufacturer, &u.product].into_iter().flatten() {
                write!(f, " {s}")?;
            }
            if let Some(sn) = &u.serial_number {
                write!(f, ", serial {sn}")?;
            }
            write!(f, ")")?;
        }
        Ok(())
    }
}

impl PortMatch {
    fn by_description(&self, c: &PortCandidate) -> bool {
        let (Some(needle), Some(usb)) = (&self.description, &c.usb) else { return false };
        let needle = needle.to_lowercase();
        [&usb.manufacturer, &usb.product].into_iter().flatten().any(|s| s.to_lowercase().contains(&needle))
    }

    fn by_id(&self, c: &PortCandidate) -> bool {
        matches!((&c.usb, self.vid_pid), (Some(u), Some((v, p))) if u.vid == v && u.pid == p)
    }

    fn serial_ok(&self, c: &PortCandidate) -> bool {
        match &self.serial_number {
            None => true,
            Some(want) => c.usb.as_ref().and_then(|u| u.serial_number.as_ref()) == Some(want),
        }
    }

    /// The one candidate this matches (see the type's rules).
    pub fn choose<'a>(&self, candidates: &'a [PortCandidate]) -> Result<&'a PortCandidate> {
        let matching: Vec<&PortCandidate> = candidates
            .iter()
            .filter(|c| self.serial_ok(c) && (self.by_description(c) || self.by_id(c)))
            .collect();
        let by_description: Vec<&PortCandidate> =
            matching.iter().copied().filter(|c| self.by_description(c)).collect();
        let pick = if by_description.is_empty() { matching } else { by_description };
        match pick.as_slice() {
            [one] => Ok(one),
            [] => Err(Error::NoDevice {
                what: format!(
                    "no serial port matches {self}; ports present: {}",
                    if candidates.is_empty() {
                        "none".to_string()
                    } else {
                        candidates.iter().map(ToString::to_string).collect::<Vec<_>>().join(", ")
                    }
                ),
            }),
            several => Err(Error::InvalidInput {
                what: format!(
                    "{} serial ports match {self}: {}; name the port by path or by USB serial number",
                    several.len(),
                    several.iter().map(ToString::to_string).collect::<Vec<_>>().join(", ")
                ),
            }),
        }
    }
}

/// The serial ports on this machine, with their USB details.
pub fn list_ports() -> Result<Vec<PortCandidate>> {
    // serialport's libudev-free enumeration on Linux panics if sysfs has no tty class (some
    // containers); answer "none" instead.
    #[cfg(target_os = "linux")]
    if !std::path::Path::new("/sys/class/tty").is_dir() {
        return Ok(Vec::new());
    }
    let ports = serialport::available_ports()
        .map_err(|e| Error::NoDevice { what: format!("cannot enumerate serial ports: {e}") })?;
    Ok(ports
        .into_iter()
        .map(|p| PortCandidate {
            path: p.port_name,
            usb: match p.port_type {
                serialport::SerialPortType::UsbPort(u) => Some(UsbDetails {
                    vid: u.vid,
                    pid: u.pid,
                    manufacturer: u.manufacturer,
                    product: u.product,
                    serial_number: u.serial_number,
                }),
                _ => None,
            },
        })
        .collect())
}

/// The path of the one port matching `m` on this machine.
pub fn find_port(m: &PortMatch) -> Result<String> {
    let ports = list_ports()?;
    m.choose(&ports).map(|c| c.path.clone())
}

/// An open serial port to an LD4.
pub struct SerialTransport {
    port: Box<dyn SerialPort>,
    name: String,
    timeout: Duration,
}

impl std::fmt::Debug for SerialTransport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialTransport").field("name", &self.name).finish_non_exhaustive()
    }
}

impl SerialTransport {
    /// Opens `path` at 115200 8N1, no flow control, exclusive.
    pub fn open(path: &str) -> Result<Self> {
        let port = serialport::new(path, BAUD_RATE)
            .data_bits(serialport::DataBits::Eight)
            .parity(serialport::Parity::None)
            .stop_bits(serialport::StopBits::One)
            .flow_control(serialport::FlowControl::None)
            .timeout(WRITE_TIMEOUT)
            .open()
            .map_err(|e| open_error(path, e))?;
        Ok(Self { port, name: path.to_string(), timeout: WRITE_TIMEOUT })
    }

    fn set_timeout(&mut self, timeout: Duration) -> Result<()> {
        if self.timeout != timeout {
            self.port.set_timeout(timeout).map_err(|e| self.lost(e.to_string()))?;
            self.timeout = timeout;
        }
        Ok(())
    }

    fn lost(&self, reason: String) -> Error {
        Error::Disconnected { port: self.name.clone(), reason, retry_in: None }
    }
}

fn open_error(path: &str, e: serialport::Error) -> Error {
    match e.kind() {
        serialport::ErrorKind::Io(io::ErrorKind::PermissionDenied) => Error::Io {
            port: path.to_string(),
            source: io::Error::new(io::ErrorKind::PermissionDenied, e.description),
        },
        serialport::ErrorKind::InvalidInput => {
            Error::InvalidInput { what: format!("{path}: {}", e.description) }
        }
        _ => Error::NoDevice { what: format!("cannot open {path}: {}", e.description) },
    }
}

impl Transport for SerialTransport {
    fn send(&mut self, bytes: &[u8]) -> Result<()> {
        self.set_timeout(WRITE_TIMEOUT)?;
        self.port.write_all(bytes).map_err(|e| self.lost(format!("write: {e}")))?;
        Ok(())
    }

    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize> {
        // A zero timeout would make poll() return at once even with data waiting on some
        // platforms; a millisecond is the floor.
        self.set_timeout(timeout.max(Duration::from_millis(1)))?;
        match self.port.read(buf) {
            // The port polled readable but gave nothing: end of file, the device hung up.
            Ok(0) if !buf.is_empty() => Err(self.lost("end of file".into())),
            Ok(n) => Ok(n),
            Err(e) if matches!(e.kind(), io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock) => Ok(0),
            Err(e) if e.kind() == io::ErrorKind::Interrupted => Ok(0),
            Err(e) => Err(self.lost(format!("read: {e}"))),
        }
    }

    fn take_pending(&mut self) -> Result<Vec<u8>> {
        let mut out = Vec::new();
        loop {
            let waiting = self.port.bytes_to_read().map_err(|e| self.lost(format!("bytes_to_read: {e}")))?;
            if waiting == 0 || out.len() > 4096 {
                return Ok(out);
            }
            let mut buf = vec![0u8; waiting as usize];
            let n = self.recv(&mut buf, Duration::from_millis(1))?;
            if n == 0 {
                return Ok(out);
            }
            out.extend_from_slice(&buf[..n]);
        }
    }

    fn port_name(&self) -> &str {
        &self.name
    }
}

/// Opens [`SerialTransport`]s to the port a [`PortTarget`] names (searched again on every
/// connect, so a device that comes back under another name is found).
#[derive(Debug, Clone)]
pub struct SerialConnector {
    target: PortTarget,
}

impl SerialConnector {
    /// A connector for `target`.
    pub fn new(target: PortTarget) -> Self {
        Self { target }
    }

    /// What it opens.
    pub fn target(&self) -> &PortTarget {
        &self.target
    }
}

impl Connector for SerialConnector {
    type Transport = SerialTransport;

    fn connect(&mut self) -> Result<SerialTransport> {
        let path = match &self.target {
            PortTarget::Path(p) => p.clone(),
            PortTarget::Find(m) => find_port(m)?,
        };
        SerialTransport::open(&path)
    }

    fn describe(&self) -> String {
        self.target.to_string()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::ErrorKind;

    fn usb(path: &str, vid: u16, pid: u16, manufacturer: &str, product: &str, serial: &str) -> PortCandidate {
        PortCandidate {
            path: path.into(),
            usb: Some(UsbDetails {
                vid,
                pid,
                manufacturer: Some(manufacturer.into()),
                product: Some(product.into()),
                serial_number: Some(serial.into()),
            }),
        }
    }

    fn machine() -> Vec<PortCandidate> {
        vec![
            PortCandidate { path: "/dev/ttyS0".into(), usb: None },
            usb("/dev/ttyUSB0", 0x0403, 0x6001, "FTDI", "FT232R USB UART", "A50285BI"),
            usb("/dev/ttyACM0", 0x03EB, 0x2018, "Optotune", "Lens Driver 4", "LD4-0042"),
        ]
    }

    #[test]
    fn finds_the_ld4_by_description() {
        let ports = machine();
        assert_eq!(PortMatch::default().choose(&ports).unwrap().path, "/dev/ttyACM0");
        let m = PortMatch { description: Some("optotune".into()), vid_pid: None, serial_number: None };
        assert_eq!(m.choose(&ports).unwrap().path, "/dev/ttyACM0");
    }

    #[test]
    fn finds_it_by_usb_id_when_the_description_is_generic() {
        let ports = vec![usb("/dev/ttyACM3", 0x03EB, 0x2018, "Atmel", "LUFA CDC", "x")];
        assert_eq!(PortMatch::default().choose(&ports).unwrap().path, "/dev/ttyACM3");
    }

    #[test]
    fn a_description_match_beats_a_bare_usb_id_match() {
        let mut ports = machine();
        ports.push(usb("/dev/ttyACM1", 0x03EB, 0x2018, "Atmel", "Some other CDC gadget", "y"));
        assert_eq!(PortMatch::default().choose(&ports).unwrap().path, "/dev/ttyACM0");
    }

    #[test]
    fn two_lenses_are_refused_unless_a_serial_number_picks_one() {
        let mut ports = machine();
        ports.push(usb("/dev/ttyACM1", 0x03EB, 0x2018, "Optotune", "Lens Driver 4", "LD4-0043"));
        let err = PortMatch::default().choose(&ports).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::InvalidInput);
        let text = err.to_string();
        assert!(text.contains("/dev/ttyACM0") && text.contains("/dev/ttyACM1"), "{text}");
        let m = PortMatch { serial_number: Some("LD4-0043".into()), ..PortMatch::default() };
        assert_eq!(m.choose(&ports).unwrap().path, "/dev/ttyACM1");
    }

    #[test]
    fn no_match_names_what_is_there() {
        let ports = machine()[..2].to_vec();
        let err = PortMatch::default().choose(&ports).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::NoDevice);
        let text = err.to_string();
        assert!(text.contains("/dev/ttyUSB0") && text.contains("Optotune"), "{text}");
    }

    #[test]
    fn opening_a_missing_path_is_no_device() {
        let err = SerialTransport::open("/dev/coax-no-such-port").unwrap_err();
        assert_eq!(err.kind(), ErrorKind::NoDevice, "{err}");
    }

    #[test]
    fn enumeration_on_this_machine_does_not_fail() {
        // Whatever is attached here, listing works and finding an LD4 answers cleanly.
        let ports = list_ports().unwrap();
        let m = PortMatch {
            description: Some("coax-test-no-such-device".into()),
            vid_pid: None,
            serial_number: None,
        };
        let err = m.choose(&ports).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::NoDevice);
    }
}
