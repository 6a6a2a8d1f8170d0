//! The simulated DLPC350: the controller model of [`controller`] behind a shared handle that
//! tests and tools steer (faults, unplug, replug) and read (what the DMD shows), reached in
//! memory through [`SimConnector`], report by report as over USB.
//!
//! ```
//! use coax_projector::sim::{SimConfig, SimDlpc350};
//! use coax_projector::{Dlpc350, DriverConfig, MonotonicClock};
//!
//! let device = SimDlpc350::new(SimConfig::default(), MonotonicClock::shared());
//! let mut projector = Dlpc350::new(device.connector(), DriverConfig::default())?;
//! let info = projector.connect()?;
//! assert_eq!(info.flash_images, 16);
//! # Ok::<(), coax_projector::Error>(())
//! ```

pub mod controller;

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use coax_projector_protocol::{REPORT_LEN, Report};

pub use controller::{Showing, SimConfig, SimController};

use crate::error::{Error, Result};
use crate::transport::{Connector, Transport};
use coax_clock::Clock;

/// A fault to inject.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// The next `n` requests get no reply (they are still carried out).
    NoReply(u32),
    /// The next `n` replies are replaced by a report of noise.
    Garbage(u32),
    /// Validation stays busy for ever.
    StuckBusy,
    /// The device unplugs itself after `n` more requests (mid-sequence disconnect).
    UnplugAfter(u32),
}

#[derive(Debug)]
struct Shared {
    controller: SimController,
    plugged: bool,
    generation: u64,
    to_host: VecDeque<u8>,
    faults: Vec<Fault>,
    noise_state: u32,
    requests: u64,
    connects: u64,
}

/// A simulated DLPC350 (cheap to clone; clones share the device).
#[derive(Debug, Clone)]
pub struct SimDlpc350 {
    shared: Arc<Mutex<Shared>>,
    clock: Arc<dyn Clock>,
    cfg: SimConfig,
}

impl SimDlpc350 {
    /// A controller powered on now, plugged in.
    pub fn new(cfg: SimConfig, clock: Arc<dyn Clock>) -> Self {
        let shared = Shared {
            controller: SimController::new(cfg.clone()),
            plugged: true,
            generation: 0,
            to_host: VecDeque::new(),
            faults: Vec::new(),
            noise_state: 0x1234_5678,
            requests: 0,
            connects: 0,
        };
        Self { shared: Arc::new(Mutex::new(shared)), clock, cfg }
    }

    fn lock(&self) -> MutexGuard<'_, Shared> {
        self.shared.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A connector for drivers that talk to this device in memory.
    pub fn connector(&self) -> SimConnector {
        SimConnector { device: self.clone() }
    }

    /// Arms a fault.
    pub fn inject(&self, fault: Fault) {
        self.lock().faults.push(fault);
    }

    /// Disarms every fault.
    pub fn clear_faults(&self) {
        self.lock().faults.clear();
    }

    /// Unplugs it: open links die, connects fail until [`replug`](Self::replug).
    pub fn unplug(&self) {
        let mut s = self.lock();
        s.plugged = false;
        s.generation += 1;
        s.to_host.clear();
    }

    /// Plugs it back in: the controller starts from power-on.
    pub fn replug(&self) {
        let mut s = self.lock();
        if !s.plugged {
            s.plugged = true;
            s.controller = SimController::new(self.cfg.clone());
        }
    }

    /// What the DMD shows now.
    pub fn showing(&self) -> Option<Showing> {
        let now = self.clock.now();
        self.lock().controller.showing(now)
    }

    /// Runs `f` on the controller state.
    pub fn with_controller<R>(&self, f: impl FnOnce(&mut SimController) -> R) -> R {
        f(&mut self.lock().controller)
    }

    /// Requests answered so far.
    pub fn requests(&self) -> u64 {
        self.lock().requests
    }

    /// Successful connects so far.
    pub fn connects(&self) -> u64 {
        self.lock().connects
    }

    fn receive(&self, generation: u64, report: &Report) -> Result<()> {
        let now = self.clock.now();
        let mut s = self.lock();
        if !s.plugged || s.generation != generation {
            return Err(Error::Disconnected { device: "sim:dlpc350".into(), reason: "unplugged".into() });
        }
        let out = s.controller.receive(now, report);
        if !out.is_empty() {
            s.requests += 1;
        }
        let mut reply = out;
        let mut unplug = false;
        let mut i = 0;
        while i < s.faults.len() {
            match s.faults[i] {
                Fault::NoReply(n) if !reply.is_empty() => {
                    reply.clear();
                    s.faults[i] = Fault::NoReply(n - 1);
                }
                Fault::Garbage(n) if !reply.is_empty() => {
                    let mut noise = vec![0u8; REPORT_LEN];
                    for b in &mut noise {
                        s.noise_state = s.noise_state.wrapping_mul(1_103_515_245).wrapping_add(12_345);
                        *b = (s.noise_state >> 16) as u8 | 0x18;
                    }
                    reply = noise;
                    s.faults[i] = Fault::Garbage(n - 1);
                }
                Fault::UnplugAfter(n) if !reply.is_empty() => {
                    if n == 0 {
                        unplug = true;
                        reply.clear();
                    }
                    s.faults[i] = Fault::UnplugAfter(n.saturating_sub(1));
                }
                _ => {}
            }
            if matches!(s.faults[i], Fault::NoReply(0) | Fault::Garbage(0)) {
                s.faults.remove(i);
            } else {
                i += 1;
            }
        }
        if s.faults.contains(&Fault::StuckBusy) {
            s.controller.force_busy();
        }
        if unplug {
            s.faults.retain(|f| !matches!(f, Fault::UnplugAfter(_)));
            s.plugged = false;
            s.generation += 1;
            s.to_host.clear();
            return Err(Error::Disconnected {
                device: "sim:dlpc350".into(),
                reason: "unplugged mid-request".into(),
            });
        }
        s.to_host.extend(reply);
        Ok(())
    }

    fn take(&self, generation: u64, max: usize) -> Result<Vec<u8>> {
        let mut s = self.lock();
        if !s.plugged || s.generation != generation {
            return Err(Error::Disconnected { device: "sim:dlpc350".into(), reason: "unplugged".into() });
        }
        let n = s.to_host.len().min(max).min(REPORT_LEN);
        Ok(s.to_host.drain(..n).collect())
    }
}

/// Opens in-memory links to a [`SimDlpc350`].
#[derive(Debug, Clone)]
pub struct SimConnector {
    device: SimDlpc350,
}

/// An in-memory link to a [`SimDlpc350`].
#[derive(Debug)]
pub struct SimTransport {
    device: SimDlpc350,
    generation: u64,
}

impl Connector for SimConnector {
    type Transport = SimTransport;

    fn connect(&mut self) -> Result<SimTransport> {
        let mut s = self.device.lock();
        if !s.plugged {
            return Err(Error::NoDevice { what: "the simulated DLPC350 is unplugged".into() });
        }
        s.connects += 1;
        let generation = s.generation;
        drop(s);
        Ok(SimTransport { device: self.device.clone(), generation })
    }

    fn describe(&self) -> String {
        "sim:dlpc350".into()
    }
}

impl Transport for SimTransport {
    fn send_report(&mut self, report: &Report, _timeout: Duration) -> Result<()> {
        self.device.receive(self.generation, report)
    }

    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize> {
        let bytes = self.device.take(self.generation, buf.len())?;
        if bytes.is_empty() {
            // As a USB read would: wait, but not longer than needed for a test to stay quick.
            std::thread::sleep(timeout.min(Duration::from_millis(1)));
            return Ok(0);
        }
        buf[..bytes.len()].copy_from_slice(&bytes);
        Ok(bytes.len())
    }

    fn name(&self) -> String {
        "sim:dlpc350".into()
    }
}
