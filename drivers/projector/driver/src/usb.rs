//! The real transport: the DLPC350's HID interface 0 over libusb (rusb, built from its vendored
//! source so no system library is needed), interrupt transfers of 64-byte reports without
//! hidapi's report-ID byte (as pyCrafter4500 does through pyusb).
//!
//! The endpoints are taken from the interface descriptor (the first interrupt IN and OUT), not
//! assumed; a kernel HID driver bound to the interface is detached while Coax holds it.

use std::time::Duration;

use coax_projector_protocol::{REPORT_LEN, Report, USB_INTERFACE, USB_PID, USB_VID};
use rusb::{Context, Direction, TransferType, UsbContext};

use crate::error::{Error, Result};
use crate::transport::{Connector, Transport};

/// A USB device seen on the bus.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UsbDeviceInfo {
    /// vendor ID
    pub vid: u16,
    /// product ID
    pub pid: u16,
    /// bus number
    pub bus: u8,
    /// device address
    pub address: u8,
    /// manufacturer string, if readable
    pub manufacturer: Option<String>,
    /// product string, if readable (opening the device may need permissions)
    pub product: Option<String>,
}

/// Every USB device on the bus (strings only where the device can be opened).
pub fn list_usb_devices() -> Result<Vec<UsbDeviceInfo>> {
    let devices =
        context()?.devices().map_err(|source| Error::Usb { what: "listing devices".into(), source })?;
    let mut out = Vec::new();
    for d in devices.iter() {
        let Ok(desc) = d.device_descriptor() else { continue };
        let (manufacturer, product) = match d.open() {
            Ok(h) => (h.read_manufacturer_string_ascii(&desc).ok(), h.read_product_string_ascii(&desc).ok()),
            Err(_) => (None, None),
        };
        out.push(UsbDeviceInfo {
            vid: desc.vendor_id(),
            pid: desc.product_id(),
            bus: d.bus_number(),
            address: d.address(),
            manufacturer,
            product,
        });
    }
    Ok(out)
}

/// A libusb context: rusb's global one panics when libusb cannot start (no USB in a container),
/// an owned one reports it.
fn context() -> Result<Context> {
    Context::new()
        .map_err(|source| Error::NoDevice { what: format!("libusb cannot start ({source}): no USB access") })
}

/// Opens the first DLPC350 (VID:PID 0451:6401) on the bus.
#[derive(Debug, Clone, Default)]
pub struct UsbConnector {
    _private: (),
}

impl UsbConnector {
    /// A connector for the DLPC350.
    pub fn new() -> Self {
        Self::default()
    }
}

/// An open DLPC350 HID interface.
pub struct UsbTransport {
    handle: rusb::DeviceHandle<Context>,
    ep_in: u8,
    ep_out: u8,
    name: String,
}

impl std::fmt::Debug for UsbTransport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("UsbTransport").field("name", &self.name).finish_non_exhaustive()
    }
}

fn usb(what: &str) -> impl FnOnce(rusb::Error) -> Error + '_ {
    move |source| Error::Usb { what: what.to_owned(), source }
}

impl Connector for UsbConnector {
    type Transport = UsbTransport;

    fn connect(&mut self) -> Result<UsbTransport> {
        let devices = context()?.devices().map_err(usb("listing devices"))?;
        let device = devices
            .iter()
            .find(|d| {
                d.device_descriptor().is_ok_and(|x| x.vendor_id() == USB_VID && x.product_id() == USB_PID)
            })
            .ok_or_else(|| Error::NoDevice {
                what: format!("no USB device {USB_VID:04x}:{USB_PID:04x} on the bus"),
            })?;
        let name = format!("usb {:03}:{:03}", device.bus_number(), device.address());
        let config = device.active_config_descriptor().map_err(usb("reading the configuration"))?;
        let mut eps = (None, None);
        for iface in config.interfaces().filter(|i| i.number() == USB_INTERFACE) {
            for alt in iface.descriptors() {
                for ep in alt.endpoint_descriptors() {
                    if ep.transfer_type() == TransferType::Interrupt {
                        match ep.direction() {
                            Direction::In => eps.0 = eps.0.or(Some(ep.address())),
                            Direction::Out => eps.1 = eps.1.or(Some(ep.address())),
                        }
                    }
                }
            }
        }
        let (Some(ep_in), Some(ep_out)) = eps else {
            return Err(Error::NoDevice {
                what: format!("{name}: interface {USB_INTERFACE} has no interrupt IN and OUT endpoints"),
            });
        };
        let handle = device.open().map_err(|source| match source {
            rusb::Error::Access => Error::Usb {
                what: format!("opening {name} (permission denied: add a udev rule for 0451:6401)"),
                source,
            },
            source => Error::Usb { what: format!("opening {name}"), source },
        })?;
        // Not supported on every platform; where it is not, claiming fails with a clear error.
        let _ = handle.set_auto_detach_kernel_driver(true);
        handle.claim_interface(USB_INTERFACE).map_err(usb("claiming interface 0"))?;
        Ok(UsbTransport { handle, ep_in, ep_out, name })
    }

    fn describe(&self) -> String {
        format!("DLPC350 USB {USB_VID:04x}:{USB_PID:04x} interface {USB_INTERFACE}")
    }
}

impl UsbTransport {
    fn map(&self, what: &str, e: rusb::Error) -> Error {
        match e {
            rusb::Error::NoDevice | rusb::Error::Io | rusb::Error::Pipe => {
                Error::Disconnected { device: self.name.clone(), reason: format!("{what}: {e}") }
            }
            source => Error::Usb { what: format!("{what} on {}", self.name), source },
        }
    }
}

impl Transport for UsbTransport {
    fn send_report(&mut self, report: &Report, timeout: Duration) -> Result<()> {
        let n =
            self.handle.write_interrupt(self.ep_out, report, timeout).map_err(|e| self.map("writing", e))?;
        if n != REPORT_LEN {
            return Err(Error::Disconnected {
                device: self.name.clone(),
                reason: format!("wrote {n} of {REPORT_LEN} bytes"),
            });
        }
        Ok(())
    }

    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize> {
        // libusb takes a zero timeout as "wait forever".
        let timeout = timeout.max(Duration::from_millis(1));
        match self.handle.read_interrupt(self.ep_in, buf, timeout) {
            Ok(n) => Ok(n),
            Err(rusb::Error::Timeout) => Ok(0),
            Err(e) => Err(self.map("reading", e)),
        }
    }

    fn name(&self) -> String {
        self.name.clone()
    }
}

impl Drop for UsbTransport {
    fn drop(&mut self) {
        let _ = self.handle.release_interface(USB_INTERFACE);
    }
}
