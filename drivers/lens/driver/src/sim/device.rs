//! A simulated LD4 as a shared handle: tests and tools steer it (faults, unplug, temperature)
//! and read its truth (the optical power a camera would see) while a driver talks to it, in
//! memory through [`SimConnector`] or over a pseudo-terminal through [`super::PtySimDevice`].

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use coax_lens_protocol::{OperatingMode, Request};

use super::model::SimLensConfig;
use super::wire::{Fault, SimWire, WireStats};
use crate::error::{Error, Result};
use crate::transport::{Connector, Transport};
use coax_clock::Clock;

#[derive(Debug)]
struct Shared {
    wire: SimWire,
    plugged: bool,
    /// Bumped on every unplug: transports of an older generation are dead.
    generation: u64,
    /// Bytes on their way to the host.
    to_host: VecDeque<u8>,
}

/// A simulated LD4 (cheap to clone: clones share the device).
#[derive(Debug, Clone)]
pub struct SimDevice {
    shared: Arc<Mutex<Shared>>,
    clock: Arc<dyn Clock>,
    name: String,
}

impl SimDevice {
    /// A device powered on now, plugged in.
    pub fn new(cfg: SimLensConfig, clock: Arc<dyn Clock>) -> Result<Self> {
        let wire = SimWire::new(cfg, clock.now())?;
        let shared = Shared { wire, plugged: true, generation: 0, to_host: VecDeque::new() };
        Ok(Self { shared: Arc::new(Mutex::new(shared)), clock, name: "sim:ld4".into() })
    }

    fn lock(&self) -> MutexGuard<'_, Shared> {
        // A test that panicked while holding the lock leaves consistent data behind.
        self.shared.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// The clock the device runs on.
    pub fn clock(&self) -> &Arc<dyn Clock> {
        &self.clock
    }

    /// A connector for drivers that talk to this device in memory.
    pub fn connector(&self) -> SimConnector {
        SimConnector { device: self.clone() }
    }

    /// Runs `f` on the wire side at the device's present time.
    pub fn with_wire<R>(&self, f: impl FnOnce(&mut SimWire, Duration) -> R) -> R {
        let now = self.clock.now();
        f(&mut self.lock().wire, now)
    }

    /// Feeds host bytes to the device; its answer is queued for the host.
    pub(crate) fn receive_from_host(&self, bytes: &[u8]) {
        let now = self.clock.now();
        let mut s = self.lock();
        let out = s.wire.receive(now, bytes);
        s.to_host.extend(out);
    }

    /// Takes up to `max` bytes queued for the host.
    pub(crate) fn take_for_host(&self, max: usize) -> Vec<u8> {
        let mut s = self.lock();
        let n = s.to_host.len().min(max);
        s.to_host.drain(..n).collect()
    }

    /// Arms a fault.
    pub fn inject(&self, fault: Fault) {
        self.lock().wire.inject(fault);
    }

    /// Disarms every fault.
    pub fn clear_faults(&self) {
        self.lock().wire.clear_faults();
    }

    /// Sends unsolicited bytes to the host (line noise, a stray reply).
    pub fn noise(&self, bytes: &[u8]) {
        self.lock().to_host.extend(bytes.iter().copied());
    }

    /// Unplugs the device: open links die, new connects fail until [`replug`](Self::replug).
    pub fn unplug(&self) {
        let mut s = self.lock();
        s.plugged = false;
        s.generation += 1;
        s.to_host.clear();
    }

    /// Plugs it back in: the firmware starts from power-on (current mode, zero current, no
    /// temperature limits); the lens keeps its temperature.
    pub fn replug(&self) {
        let now = self.clock.now();
        let mut s = self.lock();
        if !s.plugged {
            s.plugged = true;
            s.wire.power_cycle(now);
        }
    }

    /// Whether the device is plugged in.
    pub fn is_plugged(&self) -> bool {
        self.lock().plugged
    }

    /// The focal power the lens has now (the truth a camera would see), dpt.
    pub fn optical_power_dpt(&self) -> f64 {
        let now = self.clock.now();
        self.lock().wire.lens().optical_power_dpt(now)
    }

    /// The focal power the lens settles at with its present current and temperature, dpt.
    pub fn steady_power_dpt(&self) -> f64 {
        let now = self.clock.now();
        self.lock().wire.lens().steady_power_dpt(now)
    }

    /// The lens temperature now, °C.
    pub fn temperature_c(&self) -> f64 {
        let now = self.clock.now();
        self.lock().wire.lens().temperature_c(now)
    }

    /// Changes the surrounding temperature from now on.
    pub fn set_ambient_c(&self, ambient_c: f64) {
        let now = self.clock.now();
        self.lock().wire.lens().set_ambient_c(now, ambient_c);
    }

    /// Sets the lens temperature now (skipping the thermal lag).
    pub fn set_temperature_c(&self, celsius: f64) {
        let now = self.clock.now();
        self.lock().wire.lens().set_temperature_c(now, celsius);
    }

    /// The firmware's operating mode.
    pub fn mode(&self) -> OperatingMode {
        self.lock().wire.lens().mode()
    }

    /// The current through the lens now, mA.
    pub fn current_ma(&self) -> f64 {
        let now = self.clock.now();
        self.lock().wire.lens().current_ma(now)
    }

    /// The focal-power range the firmware guarantees now, (min, max) dpt.
    pub fn guaranteed_range_dpt(&self) -> (f64, f64) {
        self.lock().wire.lens().guaranteed_range_dpt()
    }

    /// Every well-formed request the device handled, in order.
    pub fn history(&self) -> Vec<Request> {
        self.lock().wire.history().to_vec()
    }

    /// The device's counters.
    pub fn stats(&self) -> WireStats {
        self.lock().wire.stats()
    }
}

/// Opens in-memory links to a [`SimDevice`].
#[derive(Debug, Clone)]
pub struct SimConnector {
    device: SimDevice,
}

impl Connector for SimConnector {
    type Transport = SimTransport;

    fn connect(&mut self) -> Result<SimTransport> {
        let mut s = self.device.lock();
        if !s.plugged {
            return Err(Error::NoDevice { what: format!("{} is unplugged", self.device.name) });
        }
        s.to_host.clear();
        Ok(SimTransport { device: self.device.clone(), generation: s.generation })
    }

    fn describe(&self) -> String {
        self.device.name.clone()
    }
}

/// An in-memory link to a [`SimDevice`]: a request is answered as soon as it is sent, so a
/// `recv` that finds nothing returns at once (nothing more can arrive).
#[derive(Debug)]
pub struct SimTransport {
    device: SimDevice,
    generation: u64,
}

impl SimTransport {
    fn check(&self) -> Result<()> {
        let (plugged, generation) = {
            let s = self.device.lock();
            (s.plugged, s.generation)
        };
        if plugged && generation == self.generation {
            Ok(())
        } else {
            Err(Error::Disconnected {
                port: self.device.name.clone(),
                reason: "device unplugged".into(),
                retry_in: None,
            })
        }
    }
}

impl Transport for SimTransport {
    fn send(&mut self, bytes: &[u8]) -> Result<()> {
        self.check()?;
        self.device.receive_from_host(bytes);
        Ok(())
    }

    fn recv(&mut self, buf: &mut [u8], _timeout: Duration) -> Result<usize> {
        self.check()?;
        let bytes = self.device.take_for_host(buf.len());
        buf[..bytes.len()].copy_from_slice(&bytes);
        Ok(bytes.len())
    }

    fn take_pending(&mut self) -> Result<Vec<u8>> {
        self.check()?;
        Ok(self.device.take_for_host(usize::MAX))
    }

    fn port_name(&self) -> &str {
        &self.device.name
    }
}
