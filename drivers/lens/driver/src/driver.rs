//! The LD4 driver: start-up, range-checked focal power with read-back confirmation, settling
//! state, and reconnection with backoff, over any [`Connector`].
//!
//! Start-up (on every connect): handshake (`Start` → `Ready`; it resets the lens current to
//! zero), firmware type (hence the focal-power encoding), firmware version (both request forms
//! are tried: the right one is `[?]` in hardware.md), lens serial number, driver ID, maximum and
//! software-limit currents, the configured temperature limits (`PwTA`, which the LD4 needs
//! before focal-power mode and which returns the focal-power range it guarantees over that
//! window), and focal-power mode (`MwCA`, which returns the range again). The range the driver
//! accepts is the device's range, intersected with the configuration's limit if one is set.
//!
//! Requests never block for long: each waits at most the reply timeout, is retried a few times
//! on timeouts, garbled replies and error replies, and a link that keeps failing or drops is
//! closed and reopened later with exponential backoff. While the link is down every call
//! returns [`ErrorKind::Disconnected`] at once; the first call after the backoff has passed
//! tries to reconnect, and after a reconnect the last confirmed focal power is applied again
//! (the handshake set the current to zero). A set command is confirmed by reading it back;
//! one that does not read back is sent again and finally reported, never dropped silently.

use std::sync::Arc;
use std::time::{Duration, Instant};

use coax_lens_protocol::{
    CurrentLimit, CurrentScale, FirmwareType, FirmwareVersion, FocalPowerEncoding, OperatingMode,
    RangeReport, Reply, ReplyKind, ReplyParseError, ReplyParser, Request, Status, VersionForm, encoding,
};

use crate::error::{Error, ErrorKind, ProtocolDetail, Result};
use crate::serial::{PortTarget, SerialConnector};
use crate::transport::{Connector, Transport};
use coax_clock::{Clock, MonotonicClock};

/// Which firmware-version request to send at start-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VersionProbe {
    /// Try `V\0`, then `V`; keep whichever is answered (none: the version stays unknown).
    Auto,
    /// Only this form.
    Only(VersionForm),
    /// Do not ask.
    Skip,
}

/// How the driver behaves. [`Default`] suits the EL-16-40-TC on an LD4.
#[derive(Debug, Clone, PartialEq)]
pub struct DriverConfig {
    /// How long to wait for a reply (public drivers use 0.1–1 s; no specification exists).
    pub reply_timeout: Duration,
    /// How long to wait for `Ready` after `Start`.
    pub handshake_timeout: Duration,
    /// A reply that pauses longer than this mid-frame is taken as broken (the bytes after its
    /// first are scanned again, so a good reply behind a stray byte is not lost).
    pub frame_gap: Duration,
    /// How many times a request is sent again after a timeout or a garbled or error reply.
    pub retries: u32,
    /// After this many failed requests in a row the link is closed and reopened.
    pub failures_before_reconnect: u32,
    /// Temperature window sent with `PwTA` (min, max) °C; it sets the guaranteed range.
    pub temperature_limits_c: (f64, f64),
    /// An optional further limit on the focal power (min, max) dpt.
    pub limit_dpt: Option<(f64, f64)>,
    /// How long after a focal-power change the lens counts as settled (≈ 25 ms, hardware.md
    /// §1.7; the LD4 cannot observe the membrane, so this is a model, not a measurement).
    pub settle_time: Duration,
    /// Largest read-back difference that confirms a set focal power, dpt.
    pub confirm_tolerance_dpt: f64,
    /// First reconnect delay after a failed attempt; doubles per failure.
    pub backoff_initial: Duration,
    /// Longest reconnect delay.
    pub backoff_max: Duration,
    /// Firmware-version request form.
    pub version_request: VersionProbe,
    /// Focal-power encoding to use instead of the one the firmware type implies (needed only for
    /// a firmware type no source documents).
    pub focal_power_encoding: Option<FocalPowerEncoding>,
}

impl Default for DriverConfig {
    fn default() -> Self {
        Self {
            reply_timeout: Duration::from_millis(200),
            handshake_timeout: Duration::from_millis(500),
            frame_gap: Duration::from_millis(20),
            retries: 2,
            failures_before_reconnect: 3,
            temperature_limits_c: (20.0, 40.0),
            limit_dpt: None,
            settle_time: Duration::from_millis(25),
            confirm_tolerance_dpt: 0.0075,
            backoff_initial: Duration::from_millis(100),
            backoff_max: Duration::from_secs(5),
            version_request: VersionProbe::Auto,
            focal_power_encoding: None,
        }
    }
}

impl DriverConfig {
    /// Checks the values; the error names the field and what it must be.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: String| Err(Error::InvalidInput { what });
        for (name, d) in [
            ("reply_timeout", self.reply_timeout),
            ("handshake_timeout", self.handshake_timeout),
            ("frame_gap", self.frame_gap),
            ("backoff_initial", self.backoff_initial),
        ] {
            if d.is_zero() {
                return bad(format!("DriverConfig::{name} must be longer than zero"));
            }
        }
        if self.backoff_max < self.backoff_initial {
            return bad(format!(
                "DriverConfig::backoff_max ({:?}) must be at least backoff_initial ({:?})",
                self.backoff_max, self.backoff_initial
            ));
        }
        if self.failures_before_reconnect == 0 {
            return bad("DriverConfig::failures_before_reconnect must be at least 1".into());
        }
        let (lo, hi) = self.temperature_limits_c;
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return bad(format!(
                "DriverConfig::temperature_limits_c ({lo}, {hi}) must be finite with min < max"
            ));
        }
        encoding::raw_from_celsius(lo)?;
        encoding::raw_from_celsius(hi)?;
        if let Some((lo, hi)) = self.limit_dpt
            && !(lo.is_finite() && hi.is_finite() && lo < hi)
        {
            return bad(format!("DriverConfig::limit_dpt ({lo}, {hi}) must be finite with min < max"));
        }
        if !(self.confirm_tolerance_dpt.is_finite() && self.confirm_tolerance_dpt >= 0.0) {
            return bad(format!(
                "DriverConfig::confirm_tolerance_dpt ({}) must be a finite number ≥ 0",
                self.confirm_tolerance_dpt
            ));
        }
        Ok(())
    }
}

/// A focal-power interval, dpt.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PowerRange {
    /// lower end
    pub min_dpt: f64,
    /// upper end
    pub max_dpt: f64,
}

impl PowerRange {
    /// Whether `dpt` is inside (ends included).
    pub fn contains(&self, dpt: f64) -> bool {
        dpt >= self.min_dpt && dpt <= self.max_dpt
    }

    fn intersect(self, other: PowerRange) -> Option<PowerRange> {
        let r =
            PowerRange { min_dpt: self.min_dpt.max(other.min_dpt), max_dpt: self.max_dpt.min(other.max_dpt) };
        (r.min_dpt <= r.max_dpt).then_some(r)
    }
}

impl std::fmt::Display for PowerRange {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:+.3} … {:+.3} dpt", self.min_dpt, self.max_dpt)
    }
}

/// What identifies the device.
#[derive(Debug, Clone, PartialEq)]
pub struct HardwareId {
    /// firmware type letter (`H`)
    pub firmware_type: FirmwareType,
    /// firmware version (`V`), if the firmware answered either request form
    pub firmware_version: Option<FirmwareVersion>,
    /// the `V` request form that was answered
    pub version_form: Option<VersionForm>,
    /// lens serial number (`X`)
    pub serial_number: String,
    /// the driver's ID (`IR`), if answered
    pub device_id: Option<String>,
    /// maximum output current (`CrMA`), mA
    pub max_current_ma: f64,
    /// the port it was found on
    pub port: String,
}

impl std::fmt::Display for HardwareId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Optotune LD4 (firmware type {}", self.firmware_type)?;
        if let Some(v) = self.firmware_version {
            write!(f, ", version {v}")?;
        }
        if let Some(id) = &self.device_id {
            write!(f, ", driver {id}")?;
        }
        write!(f, ") with lens {} on {}", self.serial_number, self.port)
    }
}

/// What start-up learned about the device.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceInfo {
    /// identification
    pub hardware: HardwareId,
    /// focal-power encoding in use
    pub encoding: FocalPowerEncoding,
    /// the focal-power range the device guarantees over the temperature window
    pub device_range: PowerRange,
    /// the range [`LensDriver::set_power_dpt`] accepts (device range ∩ configured limit)
    pub range: PowerRange,
    /// temperature window sent to the device (min, max) °C
    pub temperature_limits_c: (f64, f64),
    /// software current limits (lower, upper) mA, if the device reported them
    pub current_limits_ma: Option<(f64, f64)>,
    /// status byte of the last mode / temperature-limit reply
    pub status: Status,
}

/// The lens as the driver knows it, without any I/O.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LensState {
    /// whether the link is up
    pub connected: bool,
    /// the last confirmed focal power, dpt (`None` before the first, or after the current mode
    /// was used or a set could not be confirmed)
    pub target_dpt: Option<f64>,
    /// whether the settle time has passed since the target last changed (false while
    /// disconnected: the lens's state is then unknown)
    pub settled: bool,
    /// time since the target last changed
    pub since_change: Option<Duration>,
}

/// Outcome of a confirmed focal-power set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PowerSet {
    /// asked for, dpt
    pub requested_dpt: f64,
    /// read back from the device, dpt (the request quantized to 1/200 dpt)
    pub read_back_dpt: f64,
    /// how many times it was sent
    pub attempts: u32,
    /// time until the lens counts as settled (zero if the target did not change)
    pub settles_in: Duration,
}

/// The state of the link.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkState {
    /// Up.
    Connected {
        /// the port
        port: String,
    },
    /// Down; a reconnect is due after `retry_in`.
    Down {
        /// why
        reason: String,
        /// reconnect attempts that failed since it went down
        failed_attempts: u32,
        /// time until the next attempt
        retry_in: Duration,
    },
    /// No connect has been tried yet.
    NotYetConnected,
}

/// Counters for diagnostics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriverStats {
    /// successful connects (start-up completed)
    pub connects: u64,
    /// links lost or closed for failing
    pub disconnects: u64,
    /// connect attempts that failed
    pub failed_connects: u64,
    /// requests sent again after a timeout or a garbled or error reply
    pub request_retries: u64,
    /// set commands sent again because the read-back did not show them
    pub set_resends: u64,
    /// bytes found waiting before a request was sent
    pub stray_bytes: u64,
    /// well-formed replies that answered no pending request
    pub stale_replies: u64,
    /// parse errors (each covers one discarded byte)
    pub parse_errors: u64,
    /// error replies (`E…`, `N`)
    pub device_errors: u64,
}

struct Link<T> {
    transport: T,
    parser: ReplyParser,
    mode: Option<OperatingMode>,
    failures: u32,
}

#[derive(Debug)]
struct Down {
    reason: String,
    failed_attempts: u32,
    next_attempt: Duration,
}

#[derive(Debug, Clone, Copy)]
struct Target {
    dpt: f64,
    raw: i16,
    at: Duration,
}

/// The LD4 driver over the serial port.
pub type SerialLens = LensDriver<SerialConnector>;

/// An Optotune Lens Driver 4 with its lens.
pub struct LensDriver<C: Connector> {
    connector: C,
    cfg: DriverConfig,
    clock: Arc<dyn Clock>,
    link: Option<Link<C::Transport>>,
    down: Option<Down>,
    info: Option<DeviceInfo>,
    target: Option<Target>,
    stats: DriverStats,
}

impl<C: Connector> std::fmt::Debug for LensDriver<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LensDriver")
            .field("connector", &self.connector.describe())
            .field("connected", &self.link.is_some())
            .field("info", &self.info)
            .field("target", &self.target)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl SerialLens {
    /// Opens the LD4 at `target` (a path, or found by its USB description) and runs start-up.
    pub fn open(target: PortTarget, cfg: DriverConfig) -> Result<Self> {
        let mut lens = LensDriver::new(SerialConnector::new(target), cfg, MonotonicClock::shared())?;
        lens.connect()?;
        Ok(lens)
    }
}

impl<C: Connector> LensDriver<C> {
    /// A driver that connects on first use (or on [`connect`](Self::connect)); no I/O here.
    pub fn new(connector: C, cfg: DriverConfig, clock: Arc<dyn Clock>) -> Result<Self> {
        cfg.validate()?;
        Ok(Self {
            connector,
            cfg,
            clock,
            link: None,
            down: None,
            info: None,
            target: None,
            stats: DriverStats::default(),
        })
    }

    /// Connects now (ignoring any backoff) unless connected; returns what start-up learned.
    pub fn connect(&mut self) -> Result<&DeviceInfo> {
        if self.link.is_none() {
            if let Some(d) = self.down.as_mut() {
                d.next_attempt = Duration::ZERO;
            }
            self.ensure_connected()?;
        }
        self.info.as_ref().ok_or_else(|| self.never_connected())
    }

    /// Closes the port (the next call reconnects).
    pub fn disconnect(&mut self) {
        if self.link.take().is_some() {
            self.down = Some(Down {
                reason: "closed by the caller".into(),
                failed_attempts: 0,
                next_attempt: Duration::ZERO,
            });
        }
    }

    /// Sets the focal power, dpt: refused outside [`range_dpt`](Self::range_dpt), confirmed by
    /// reading it back (sent again if the read-back differs).
    pub fn set_power_dpt(&mut self, dpt: f64) -> Result<PowerSet> {
        if !dpt.is_finite() {
            return Err(Error::InvalidInput {
                what: format!("focal power {dpt} is not a finite number of dpt"),
            });
        }
        // Refused before any I/O, even while disconnected: the range is known from start-up.
        self.check_range(dpt)?;
        self.ensure_connected()?;
        self.apply_power(dpt, false)
    }

    /// The focal power the device reports, dpt.
    pub fn power_dpt(&mut self) -> Result<f64> {
        let reply = self.request(Request::GetFocalPower)?;
        let enc = self.encoding()?;
        match reply {
            Reply::FocalPower(raw) => Ok(enc.dpt_from_raw(raw)),
            other => Err(self.unexpected(Request::GetFocalPower, other)),
        }
    }

    /// The lens temperature, °C.
    pub fn temperature_c(&mut self) -> Result<f64> {
        match self.request(Request::LensTemperature)? {
            Reply::LensTemperature(raw) => Ok(encoding::celsius_from_raw(raw)),
            other => Err(self.unexpected(Request::LensTemperature, other)),
        }
    }

    /// The current through the lens, mA.
    pub fn current_ma(&mut self) -> Result<f64> {
        let reply = self.request(Request::GetCurrent)?;
        let scale = self.scale()?;
        match reply {
            Reply::Current(raw) => Ok(scale.ma_from_raw(raw)),
            other => Err(self.unexpected(Request::GetCurrent, other)),
        }
    }

    /// Switches to current mode and sets the current, mA (refused outside the device's current
    /// limits); confirmed by reading it back. Returns the current read back. The focal-power
    /// target is dropped: the lens now drifts with temperature.
    pub fn set_current_ma(&mut self, ma: f64) -> Result<f64> {
        if !ma.is_finite() {
            return Err(Error::InvalidInput { what: format!("current {ma} is not a finite number of mA") });
        }
        // The limits are known from start-up: refuse before any I/O, even while disconnected.
        if self.info.is_none() {
            self.ensure_connected()?;
        }
        let scale = self.scale()?;
        let info = self.info.as_ref().ok_or_else(|| self.never_connected())?;
        let full = scale.ma_from_raw(encoding::CURRENT_RAW_LIMIT);
        let (lo, hi, why) = match info.current_limits_ma {
            Some((lo, hi)) => (lo, hi, "the driver's software current limits"),
            None => (-full, full, "the driver's maximum output current"),
        };
        if !(lo..=hi).contains(&ma) {
            return Err(Error::OutOfRange {
                quantity: "current",
                requested: ma,
                unit: "mA",
                min: lo,
                max: hi,
                why: why.into(),
            });
        }
        let raw = scale.raw_from_ma(ma)?;
        self.ensure_connected()?;
        if self.link_mode() != Some(OperatingMode::Current) {
            self.set_mode(OperatingMode::Current)?;
        }
        self.target = None;
        let mut read_back = 0;
        for attempt in 1..=1 + self.cfg.retries {
            self.request_silent(Request::SetCurrent(raw))?;
            read_back = match self.request(Request::GetCurrent)? {
                Reply::Current(x) => x,
                other => return Err(self.unexpected(Request::GetCurrent, other)),
            };
            if (i32::from(read_back) - i32::from(raw)).abs() <= 1 {
                return Ok(scale.ma_from_raw(read_back));
            }
            self.stats.set_resends += 1;
            tracing::warn!(attempt, raw, read_back, "current not confirmed by read-back; sending again");
        }
        Err(Error::NotConfirmed {
            port: self.port(),
            quantity: "current",
            requested: ma,
            read_back: scale.ma_from_raw(read_back),
            unit: "mA",
            attempts: 1 + self.cfg.retries,
        })
    }

    /// The operating mode the device reports (`None` for a code without an `Mw` letter).
    pub fn mode(&mut self) -> Result<Option<OperatingMode>> {
        match self.request(Request::GetMode)? {
            Reply::ActiveMode(code) => Ok(OperatingMode::from_code(code)),
            other => Err(self.unexpected(Request::GetMode, other)),
        }
    }

    /// The focal-power range `set_power_dpt` accepts (known after the first connect).
    pub fn range_dpt(&self) -> Result<PowerRange> {
        self.info.as_ref().map(|i| i.range).ok_or_else(|| self.never_connected())
    }

    /// The device's identification (known after the first connect).
    pub fn hardware_id(&self) -> Result<&HardwareId> {
        self.info.as_ref().map(|i| &i.hardware).ok_or_else(|| self.never_connected())
    }

    /// Everything start-up learned (kept while disconnected).
    pub fn info(&self) -> Option<&DeviceInfo> {
        self.info.as_ref()
    }

    /// The lens state: target and settling, from the clock, without I/O.
    pub fn state(&self) -> LensState {
        let now = self.clock.now();
        let connected = self.link.is_some();
        let since_change = self.target.map(|t| now.saturating_sub(t.at));
        LensState {
            connected,
            target_dpt: self.target.map(|t| t.dpt),
            settled: connected && since_change.is_some_and(|s| s >= self.cfg.settle_time),
            since_change,
        }
    }

    /// The link's state.
    pub fn link_state(&self) -> LinkState {
        match (&self.link, &self.down) {
            (Some(l), _) => LinkState::Connected { port: l.transport.port_name().to_string() },
            (None, Some(d)) => LinkState::Down {
                reason: d.reason.clone(),
                failed_attempts: d.failed_attempts,
                retry_in: d.next_attempt.saturating_sub(self.clock.now()),
            },
            (None, None) => LinkState::NotYetConnected,
        }
    }

    /// Counters.
    pub fn stats(&self) -> DriverStats {
        self.stats
    }

    /// The configuration.
    pub fn config(&self) -> &DriverConfig {
        &self.cfg
    }

    // ---- internals ----

    fn port(&self) -> String {
        match &self.link {
            Some(l) => l.transport.port_name().to_string(),
            None => self.connector.describe(),
        }
    }

    fn never_connected(&self) -> Error {
        Error::NoDevice { what: format!("never connected to {}", self.connector.describe()) }
    }

    fn unexpected(&self, request: Request, reply: Reply) -> Error {
        Error::Protocol {
            port: self.port(),
            request: request.mnemonic(),
            detail: ProtocolDetail::Implausible(format!("unexpected reply {reply:?}")),
        }
    }

    fn encoding(&self) -> Result<FocalPowerEncoding> {
        self.info.as_ref().map(|i| i.encoding).ok_or_else(|| self.never_connected())
    }

    fn scale(&self) -> Result<CurrentScale> {
        self.info
            .as_ref()
            .and_then(|i| CurrentScale::new(i.hardware.max_current_ma))
            .ok_or_else(|| self.never_connected())
    }

    fn link_mode(&self) -> Option<OperatingMode> {
        self.link.as_ref().and_then(|l| l.mode)
    }

    fn range_reason(&self) -> String {
        let Some(info) = &self.info else { return String::new() };
        let (lo, hi) = info.temperature_limits_c;
        let mut why = format!("guaranteed by the lens driver for {lo}…{hi} °C");
        if info.range != info.device_range {
            why.push_str(&format!(", limited by the configuration from {}", info.device_range));
        }
        why
    }

    fn check_range(&self, dpt: f64) -> Result<()> {
        let Some(info) = &self.info else { return Ok(()) };
        let range = info.range;
        if range.contains(dpt) {
            return Ok(());
        }
        Err(Error::OutOfRange {
            quantity: "focal power",
            requested: dpt,
            unit: "dpt",
            min: range.min_dpt,
            max: range.max_dpt,
            why: self.range_reason(),
        })
    }

    /// Connected, or reconnects if the backoff allows; `Disconnected` at once otherwise.
    fn ensure_connected(&mut self) -> Result<()> {
        if self.link.is_some() {
            return Ok(());
        }
        let now = self.clock.now();
        if let Some(d) = &self.down
            && now < d.next_attempt
        {
            return Err(Error::Disconnected {
                port: self.connector.describe(),
                reason: d.reason.clone(),
                retry_in: Some(d.next_attempt - now),
            });
        }
        match self.try_connect() {
            Ok(()) => Ok(()),
            Err(e) => {
                self.stats.failed_connects += 1;
                let failed = self.down.as_ref().map_or(0, |d| d.failed_attempts) + 1;
                let factor = 1u32.checked_shl(failed.saturating_sub(1)).unwrap_or(u32::MAX);
                let backoff = self.cfg.backoff_initial.saturating_mul(factor).min(self.cfg.backoff_max);
                tracing::warn!(error = %e, failed, ?backoff, "lens driver connect failed");
                self.down = Some(Down {
                    reason: e.to_string(),
                    failed_attempts: failed,
                    next_attempt: now + backoff,
                });
                Err(e)
            }
        }
    }

    fn try_connect(&mut self) -> Result<()> {
        let transport = self.connector.connect()?;
        let mut link = Link { transport, parser: ReplyParser::new(), mode: None, failures: 0 };
        let info = start_up(&mut link, &self.cfg, &mut self.stats)?;
        if let Some(old) = &self.info
            && old.hardware.serial_number != info.hardware.serial_number
        {
            tracing::warn!(old = %old.hardware, new = %info.hardware, "a different lens is connected now");
        }
        tracing::info!(hardware = %info.hardware, range = %info.range, "lens driver connected");
        self.link = Some(link);
        self.down = None;
        self.info = Some(info);
        self.stats.connects += 1;
        // The handshake reset the current: put the lens back where it was told to be.
        if let Some(t) = self.target
            && let Err(e) = self.apply_power(t.dpt, true)
        {
            tracing::warn!(error = %e, target_dpt = t.dpt, "could not restore the focal power after reconnecting");
            self.target = None;
        }
        Ok(())
    }

    fn mark_down(&mut self, reason: String) {
        if self.link.take().is_some() {
            self.stats.disconnects += 1;
            tracing::warn!(%reason, "lens driver link lost");
        }
        // The first reconnect attempt is due at once; failures then back off.
        self.down = Some(Down { reason, failed_attempts: 0, next_attempt: self.clock.now() });
    }

    /// A request that expects a reply, with retries and link handling.
    fn request(&mut self, request: Request) -> Result<Reply> {
        match self.exchange(request)? {
            Some(reply) => Ok(reply),
            None => Err(Error::Protocol {
                port: self.port(),
                request: request.mnemonic(),
                detail: ProtocolDetail::Implausible("no reply expected to a query".into()),
            }),
        }
    }

    /// A silent set command (`Aw`, `PwDA`).
    fn request_silent(&mut self, request: Request) -> Result<()> {
        self.exchange(request).map(|_| ())
    }

    fn exchange(&mut self, request: Request) -> Result<Option<Reply>> {
        self.ensure_connected()?;
        let mut attempt = 0;
        loop {
            let Some(link) = self.link.as_mut() else {
                return Err(Error::Disconnected {
                    port: self.connector.describe(),
                    reason: "link closed".into(),
                    retry_in: None,
                });
            };
            match transact(link, &self.cfg, &mut self.stats, request) {
                Ok(reply) => {
                    link.failures = 0;
                    return Ok(reply);
                }
                Err(e) if e.kind() == ErrorKind::Disconnected => {
                    let reason = e.to_string();
                    self.mark_down(reason);
                    return Err(e);
                }
                Err(e) if e.is_transient() => {
                    link.failures += 1;
                    if link.failures >= self.cfg.failures_before_reconnect {
                        self.mark_down(format!(
                            "{} failed requests in a row, last: {e}",
                            self.cfg.failures_before_reconnect
                        ));
                        return Err(e);
                    }
                    if attempt >= self.cfg.retries {
                        return Err(e);
                    }
                    attempt += 1;
                    self.stats.request_retries += 1;
                    tracing::warn!(error = %e, attempt, "lens request failed; sending again");
                }
                Err(e) => return Err(e),
            }
        }
    }

    fn set_mode(&mut self, mode: OperatingMode) -> Result<()> {
        let request = Request::SetMode(mode);
        let reply = self.request(request)?;
        match (mode, reply) {
            (OperatingMode::FocalPower, Reply::FocalPowerMode(report)) => {
                let enc = self.encoding()?;
                let device_range = range_from_report(&self.port(), request, enc, report)?;
                let limit = self.cfg.limit_dpt;
                if let Some(info) = self.info.as_mut() {
                    info.device_range = device_range;
                    info.range = configured_range(device_range, limit).unwrap_or(info.range);
                    info.status = report.status;
                }
            }
            (_, Reply::ModeSet(m)) if m == mode => {}
            (_, other) => return Err(self.unexpected(request, other)),
        }
        if let Some(l) = self.link.as_mut() {
            l.mode = Some(mode);
        }
        Ok(())
    }

    fn apply_power(&mut self, dpt: f64, after_reconnect: bool) -> Result<PowerSet> {
        if self.link_mode() != Some(OperatingMode::FocalPower) {
            self.set_mode(OperatingMode::FocalPower)?;
        }
        // Again after the mode switch: its reply may have changed the range.
        self.check_range(dpt)?;
        let enc = self.encoding()?;
        let raw = enc.raw_from_dpt(dpt)?;
        let wanted = enc.dpt_from_raw(raw);
        let mut read_back = f64::NAN;
        let attempts = 1 + self.cfg.retries;
        for attempt in 1..=attempts {
            self.request_silent(Request::SetFocalPower(raw))?;
            read_back = match self.request(Request::GetFocalPower)? {
                Reply::FocalPower(rb) => enc.dpt_from_raw(rb),
                other => return Err(self.unexpected(Request::GetFocalPower, other)),
            };
            if (read_back - wanted).abs() <= self.cfg.confirm_tolerance_dpt + 1e-9 {
                let now = self.clock.now();
                let moved = after_reconnect || self.target.is_none_or(|t| t.raw != raw);
                let target = match self.target {
                    Some(t) if !moved => t,
                    _ => Target { dpt: wanted, raw, at: now },
                };
                self.target = Some(target);
                let settles_in = self.cfg.settle_time.saturating_sub(now.saturating_sub(target.at));
                return Ok(PowerSet {
                    requested_dpt: dpt,
                    read_back_dpt: read_back,
                    attempts: attempt,
                    settles_in,
                });
            }
            self.stats.set_resends += 1;
            tracing::warn!(
                attempt,
                wanted,
                read_back,
                "focal power not confirmed by read-back; sending again"
            );
        }
        // The device holds something, but not what was asked: the target is unknown.
        self.target = None;
        Err(Error::NotConfirmed {
            port: self.port(),
            quantity: "focal power",
            requested: dpt,
            read_back,
            unit: "dpt",
            attempts,
        })
    }
}

fn configured_range(device: PowerRange, limit: Option<(f64, f64)>) -> Option<PowerRange> {
    match limit {
        None => Some(device),
        Some((min_dpt, max_dpt)) => device.intersect(PowerRange { min_dpt, max_dpt }),
    }
}

fn range_from_report(
    port: &str,
    request: Request,
    enc: FocalPowerEncoding,
    r: RangeReport,
) -> Result<PowerRange> {
    let range = PowerRange { min_dpt: enc.dpt_from_raw(r.min), max_dpt: enc.dpt_from_raw(r.max) };
    if range.min_dpt > range.max_dpt {
        return Err(Error::Protocol {
            port: port.to_string(),
            request: request.mnemonic(),
            detail: ProtocolDetail::Implausible(format!(
                "focal-power range reported with its minimum above its maximum ({range})"
            )),
        });
    }
    Ok(range)
}

/// Text from an ASCII field (`X`, `IR`): padding (NUL, spaces) trimmed, other bytes escaped.
fn ascii_field(bytes: &[u8]) -> String {
    let text: String = bytes.escape_ascii().to_string();
    text.trim_end_matches("\\x00").trim().to_string()
}

/// The start-up sequence on a fresh link.
fn start_up<T: Transport>(
    link: &mut Link<T>,
    cfg: &DriverConfig,
    stats: &mut DriverStats,
) -> Result<DeviceInfo> {
    let port = link.transport.port_name().to_string();
    let mut ask = |link: &mut Link<T>, request: Request, retries: u32| -> Result<Reply> {
        let mut attempt = 0;
        loop {
            match transact(link, cfg, stats, request) {
                Ok(Some(reply)) => return Ok(reply),
                Ok(None) => {
                    return Err(Error::Protocol {
                        port: port.clone(),
                        request: request.mnemonic(),
                        detail: ProtocolDetail::Implausible("no reply expected".into()),
                    });
                }
                Err(e) if e.is_transient() && attempt < retries => attempt += 1,
                Err(e) => return Err(e),
            }
        }
    };
    let unexpected = |request: Request, reply: Reply| Error::Protocol {
        port: port.clone(),
        request: request.mnemonic(),
        detail: ProtocolDetail::Implausible(format!("unexpected reply {reply:?}")),
    };

    ask(link, Request::Handshake, cfg.retries)?;
    link.mode = Some(OperatingMode::Current);

    let firmware_type = match ask(link, Request::FirmwareType, cfg.retries)? {
        Reply::FirmwareType(t) => FirmwareType(t),
        other => return Err(unexpected(Request::FirmwareType, other)),
    };
    let encoding =
        cfg.focal_power_encoding.or_else(|| firmware_type.focal_power_encoding()).ok_or_else(|| {
            Error::Unsupported {
                what: format!(
                    "firmware type {firmware_type} on {port} has no documented focal-power encoding \
                 (A: (dpt + 5) × 200, B/C/E/F: dpt × 200); set DriverConfig::focal_power_encoding"
                ),
            }
        })?;

    let forms: &[VersionForm] = match cfg.version_request {
        VersionProbe::Auto => &[VersionForm::WithZero, VersionForm::Short],
        VersionProbe::Only(VersionForm::WithZero) => &[VersionForm::WithZero],
        VersionProbe::Only(VersionForm::Short) => &[VersionForm::Short],
        VersionProbe::Skip => &[],
    };
    let mut version = None;
    for &form in forms {
        match ask(link, Request::FirmwareVersion(form), 0) {
            Ok(Reply::FirmwareVersion(v)) => {
                version = Some((v, form));
                break;
            }
            Ok(other) => return Err(unexpected(Request::FirmwareVersion(form), other)),
            Err(e) if e.is_transient() => {
                tracing::debug!(error = %e, ?form, "firmware version form not answered")
            }
            Err(e) => return Err(e),
        }
    }

    let serial_number = match ask(link, Request::SerialNumber, cfg.retries)? {
        Reply::SerialNumber(s) => ascii_field(&s),
        other => return Err(unexpected(Request::SerialNumber, other)),
    };
    let device_id = match ask(link, Request::DeviceId, cfg.retries) {
        Ok(Reply::DeviceId(id)) => Some(ascii_field(&id)),
        Ok(other) => return Err(unexpected(Request::DeviceId, other)),
        Err(e) if e.is_transient() => None,
        Err(e) => return Err(e),
    };
    let max_current_ma = match ask(link, Request::MaxCurrent, cfg.retries)? {
        Reply::MaxCurrent(raw) => encoding::max_current_ma_from_raw(raw),
        other => return Err(unexpected(Request::MaxCurrent, other)),
    };
    let scale = CurrentScale::new(max_current_ma).ok_or_else(|| Error::Protocol {
        port: port.clone(),
        request: Request::MaxCurrent.mnemonic(),
        detail: ProtocolDetail::Implausible(format!("maximum output current {max_current_ma} mA")),
    })?;
    let mut limit = |link: &mut Link<T>, which: CurrentLimit| -> Result<Option<f64>> {
        match ask(link, Request::GetCurrentLimit(which), cfg.retries) {
            Ok(Reply::CurrentLimit { raw, .. }) => Ok(Some(scale.ma_from_raw(raw))),
            Ok(other) => Err(unexpected(Request::GetCurrentLimit(which), other)),
            Err(e) if e.is_transient() => Ok(None),
            Err(e) => Err(e),
        }
    };
    let current_limits_ma = match (limit(link, CurrentLimit::Lower)?, limit(link, CurrentLimit::Upper)?) {
        (Some(lo), Some(hi)) if lo < hi => Some((lo, hi)),
        _ => None,
    };

    let (t_lo, t_hi) = cfg.temperature_limits_c;
    let limits = Request::SetTemperatureLimits {
        max: encoding::raw_from_celsius(t_hi)?,
        min: encoding::raw_from_celsius(t_lo)?,
    };
    match ask(link, limits, cfg.retries)? {
        Reply::TemperatureLimits(report) => range_from_report(&port, limits, encoding, report)?,
        other => return Err(unexpected(limits, other)),
    };
    let mode_c = Request::SetMode(OperatingMode::FocalPower);
    let (device_range, status) = match ask(link, mode_c, cfg.retries)? {
        Reply::FocalPowerMode(report) => (range_from_report(&port, mode_c, encoding, report)?, report.status),
        other => return Err(unexpected(mode_c, other)),
    };
    link.mode = Some(OperatingMode::FocalPower);
    let range = configured_range(device_range, cfg.limit_dpt).ok_or_else(|| Error::Unsupported {
        what: format!(
            "the configured focal-power limit {:?} dpt does not overlap the lens's range {device_range}",
            cfg.limit_dpt
        ),
    })?;
    if !status.is_ok() {
        tracing::warn!(%status, "lens driver status after start-up");
    }

    Ok(DeviceInfo {
        hardware: HardwareId {
            firmware_type,
            firmware_version: version.map(|(v, _)| v),
            version_form: version.map(|(_, f)| f),
            serial_number,
            device_id,
            max_current_ma,
            port,
        },
        encoding,
        device_range,
        range,
        temperature_limits_c: cfg.temperature_limits_c,
        current_limits_ma,
        status,
    })
}

/// Outcome of looking at the parser's events for one transaction.
enum Verdict {
    Reply(Reply),
    Fail(Error),
}

fn take_events<T: Transport>(
    link: &mut Link<T>,
    request: Request,
    expected: ReplyKind,
    stats: &mut DriverStats,
    last_error: &mut Option<ReplyParseError>,
) -> Option<Verdict> {
    while let Some(event) = link.parser.poll() {
        match event {
            Ok(reply) if reply.kind() == expected => return Some(Verdict::Reply(reply)),
            Ok(Reply::LegacyCrcError) => {
                stats.device_errors += 1;
                return Some(Verdict::Fail(Error::Device {
                    port: link.transport.port_name().to_string(),
                    request: request.mnemonic(),
                    code: None,
                }));
            }
            Ok(Reply::DeviceError(code)) => {
                stats.device_errors += 1;
                return Some(Verdict::Fail(Error::Device {
                    port: link.transport.port_name().to_string(),
                    request: request.mnemonic(),
                    code: Some(code),
                }));
            }
            Ok(other) => {
                stats.stale_replies += 1;
                tracing::debug!(?other, "reply to no pending request ignored");
            }
            Err(e) => {
                stats.parse_errors += 1;
                // A broken frame of the very kind we wait for will not be followed by a good one.
                if e.kind() == Some(&expected) {
                    return Some(Verdict::Fail(Error::Protocol {
                        port: link.transport.port_name().to_string(),
                        request: request.mnemonic(),
                        detail: ProtocolDetail::Parse(e),
                    }));
                }
                *last_error = Some(e);
            }
        }
    }
    None
}

/// One request on the wire: drain stray input, send, and wait for the reply it expects.
fn transact<T: Transport>(
    link: &mut Link<T>,
    cfg: &DriverConfig,
    stats: &mut DriverStats,
    request: Request,
) -> Result<Option<Reply>> {
    // Whatever is waiting (an error reply to an earlier silent set command, noise) belongs to no
    // request of ours; read it and count it so it cannot be taken for this request's reply.
    let stray = link.transport.take_pending()?;
    if !stray.is_empty() {
        stats.stray_bytes += stray.len() as u64;
        link.parser.feed(&stray);
    }
    link.parser.end_of_input();
    while let Some(event) = link.parser.poll() {
        match event {
            Ok(reply) if reply.is_error() => {
                stats.device_errors += 1;
                tracing::warn!(?reply, "stray error reply (an earlier set command may have been refused)");
            }
            Ok(reply) => {
                stats.stale_replies += 1;
                tracing::debug!(?reply, "stale reply discarded");
            }
            Err(_) => stats.parse_errors += 1,
        }
    }
    link.parser.clear();

    link.transport.send(&request.encode())?;
    let Some(expected) = request.expected_reply() else { return Ok(None) };

    let timeout = if request == Request::Handshake { cfg.handshake_timeout } else { cfg.reply_timeout };
    let deadline = Instant::now() + timeout;
    let mut received = Vec::new();
    let mut last_error = None;
    let mut buf = [0u8; 64];
    loop {
        match take_events(link, request, expected, stats, &mut last_error) {
            Some(Verdict::Reply(reply)) => return Ok(Some(reply)),
            Some(Verdict::Fail(e)) => return Err(e),
            None => {}
        }
        let now = Instant::now();
        if now >= deadline {
            break;
        }
        let mid_frame = !link.parser.pending().is_empty();
        let wait = if mid_frame { (deadline - now).min(cfg.frame_gap) } else { deadline - now };
        let n = link.transport.recv(&mut buf, wait)?;
        if n > 0 {
            if received.len() < 64 {
                received.extend_from_slice(&buf[..n.min(64 - received.len())]);
            }
            link.parser.feed(&buf[..n]);
        } else if mid_frame {
            // Quiet mid-frame: the frame is broken; rescan behind its first byte.
            link.parser.end_of_input();
        } else {
            // Nothing came in the whole remaining time.
            break;
        }
    }
    link.parser.end_of_input();
    match take_events(link, request, expected, stats, &mut last_error) {
        Some(Verdict::Reply(reply)) => return Ok(Some(reply)),
        Some(Verdict::Fail(e)) => return Err(e),
        None => {}
    }
    let port = link.transport.port_name().to_string();
    if request == Request::Handshake && !received.is_empty() {
        return Err(Error::Protocol {
            port,
            request: request.mnemonic(),
            detail: ProtocolDetail::Handshake { got: received },
        });
    }
    match last_error {
        Some(e) => {
            Err(Error::Protocol { port, request: request.mnemonic(), detail: ProtocolDetail::Parse(e) })
        }
        None => Err(Error::Timeout { port, request: request.mnemonic(), waited: timeout }),
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn default_config_is_valid_and_bad_ones_are_named() {
        DriverConfig::default().validate().unwrap();
        let cfg = DriverConfig { temperature_limits_c: (40.0, 20.0), ..DriverConfig::default() };
        let err = cfg.validate().unwrap_err();
        assert!(err.to_string().contains("temperature_limits_c"), "{err}");
        let cfg = DriverConfig { limit_dpt: Some((1.0, f64::NAN)), ..DriverConfig::default() };
        assert!(cfg.validate().unwrap_err().to_string().contains("limit_dpt"));
        let cfg = DriverConfig { reply_timeout: Duration::ZERO, ..DriverConfig::default() };
        assert_eq!(cfg.validate().unwrap_err().kind(), ErrorKind::InvalidInput);
    }

    #[test]
    fn ascii_fields_are_trimmed_and_escaped() {
        assert_eq!(ascii_field(b"AB12\0\0\0\0"), "AB12");
        assert_eq!(ascii_field(b"LD4  \0\0\0"), "LD4");
        assert_eq!(ascii_field(b"A\xffB\0\0\0\0\0"), "A\\xffB");
    }

    #[test]
    fn ranges_intersect() {
        let device = PowerRange { min_dpt: -2.0, max_dpt: 3.0 };
        assert_eq!(configured_range(device, None), Some(device));
        assert_eq!(
            configured_range(device, Some((-1.0, 5.0))),
            Some(PowerRange { min_dpt: -1.0, max_dpt: 3.0 })
        );
        assert_eq!(configured_range(device, Some((4.0, 5.0))), None);
        assert_eq!(device.to_string(), "-2.000 … +3.000 dpt");
    }
}
