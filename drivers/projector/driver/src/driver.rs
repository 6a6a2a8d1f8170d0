//! The DLPC350 driver: requests with ACK/NACK handling, timeouts and retries; start-up reads;
//! and the pattern-mode bring-up of hardware.md §2.5 as one call, [`Dlpc350::program`].
//!
//! Every request drops what the parser holds first (a late reply to an earlier request cannot
//! answer this one), waits at most the reply timeout, and is sent again up to `retries` times
//! after a timeout or a reply that does not parse. A link that fails is dropped; the next call
//! reconnects through the connector and the controller is programmed again by whoever calls
//! [`Dlpc350::program`] next (the node does so on its next frame).

use std::time::{Duration, Instant};

use coax_projector_protocol::{
    Command, DisplayMode, ExposurePeriod, HwStatus, InputSource, LedCurrent, LedEnable, LutEntry, Mailbox,
    MainStatus, PatternConfig, PatternSource, PowerMode, REPORT_LEN, Reply, ReplyParser, Request,
    SequenceCommand, SysStatus, TriggerMode, ValidationStatus, Value, Version,
};

use crate::error::{Error, Result};
use crate::transport::{Connector, Transport};
use crate::usb::UsbConnector;

/// How the driver behaves.
#[derive(Debug, Clone, PartialEq)]
pub struct DriverConfig {
    /// How long to wait for a reply (TI's API waits 2 s).
    pub reply_timeout: Duration,
    /// Sends after a timeout or a garbled reply.
    pub retries: u32,
    /// How long validation may stay busy.
    pub validation_timeout: Duration,
    /// How long a wake from standby, a stop or the switch to pattern mode may take.
    pub state_timeout: Duration,
    /// Pause between status polls.
    pub poll_interval: Duration,
    /// Pause between the two starts sent when coming out of video mode (two sources need a
    /// second start then, hardware.md §2.5 step 12).
    pub second_start_delay: Duration,
    /// LED_CURRENT is inverted (register = 255 − level), as on the LCR4500 EVM.
    pub led_current_inverted: bool,
}

impl Default for DriverConfig {
    fn default() -> Self {
        Self {
            reply_timeout: Duration::from_millis(500),
            retries: 2,
            validation_timeout: Duration::from_secs(2),
            state_timeout: Duration::from_secs(5),
            poll_interval: Duration::from_millis(2),
            second_start_delay: Duration::from_millis(100),
            led_current_inverted: true,
        }
    }
}

/// What start-up read from the controller.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceInfo {
    /// where it is
    pub device: String,
    /// firmware versions
    pub version: Version,
    /// 24-bit images in flash
    pub flash_images: u8,
}

impl std::fmt::Display for DeviceInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "DLPC350 on {} ({}; {} flash images)", self.device, self.version, self.flash_images)
    }
}

/// The controller's status registers and modes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Status {
    /// POWER_CONTROL
    pub power: PowerMode,
    /// STATUS_HW
    pub hw: HwStatus,
    /// STATUS_SYS
    pub sys: SysStatus,
    /// STATUS_MAIN
    pub main: MainStatus,
    /// DISP_MODE
    pub display: DisplayMode,
    /// PAT_START_STOP
    pub sequence: SequenceCommand,
    /// PAT_EXPO_PRD
    pub exposure: ExposurePeriod,
}

/// One pattern sequence to program: the LUT, the flash images it uses, and its timing.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceProgram {
    /// pattern-LUT entries (1–128)
    pub lut: Vec<LutEntry>,
    /// flash-image indices, in the order the LUT's buffer swaps load them (1–64)
    pub images: Vec<u8>,
    /// exposure and frame period
    pub exposure: ExposurePeriod,
    /// repeat the sequence (else run once)
    pub repeat: bool,
    /// TRIG_OUT_2 once every this many patterns (the sequence-start marker: the LUT length)
    pub trig_out2_every: usize,
    /// LED current level 0–255 of each channel (R, G, B), before any EVM inversion
    pub led_level: [u8; 3],
}

/// Counters for diagnostics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriverStats {
    /// connects that completed start-up
    pub connects: u64,
    /// links dropped after a disconnect
    pub disconnects: u64,
    /// requests sent again
    pub retries: u64,
    /// replies that answered no request (a late reply, a write ACK to a read)
    pub stale_replies: u64,
    /// bytes the parser discarded
    pub parse_errors: u64,
    /// sequences programmed
    pub programs: u64,
}

struct Link<T> {
    transport: T,
    parser: ReplyParser,
}

/// The DLPC350 over USB.
pub type UsbDlpc350 = Dlpc350<UsbConnector>;

/// A DLPC350 controller.
pub struct Dlpc350<C: Connector> {
    connector: C,
    cfg: DriverConfig,
    link: Option<Link<C::Transport>>,
    info: Option<DeviceInfo>,
    sequence_number: u8,
    stats: DriverStats,
}

impl<C: Connector> std::fmt::Debug for Dlpc350<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Dlpc350")
            .field("connector", &self.connector.describe())
            .field("connected", &self.link.is_some())
            .field("info", &self.info)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl UsbDlpc350 {
    /// Opens the DLPC350 on USB and reads its version.
    pub fn open(cfg: DriverConfig) -> Result<Self> {
        let mut p = Dlpc350::new(UsbConnector::new(), cfg)?;
        p.connect()?;
        Ok(p)
    }
}

impl<C: Connector> Dlpc350<C> {
    /// A driver that connects on first use; no I/O here.
    pub fn new(connector: C, cfg: DriverConfig) -> Result<Self> {
        if cfg.reply_timeout.is_zero() || cfg.validation_timeout.is_zero() || cfg.state_timeout.is_zero() {
            return Err(Error::InvalidInput {
                what: "DriverConfig reply_timeout, validation_timeout and state_timeout must be above zero"
                    .into(),
            });
        }
        Ok(Self { connector, cfg, link: None, info: None, sequence_number: 0, stats: DriverStats::default() })
    }

    /// Connects unless connected, reading the version and flash-image count.
    pub fn connect(&mut self) -> Result<&DeviceInfo> {
        if self.link.is_none() {
            let transport = self.connector.connect()?;
            let device = transport.name();
            self.link = Some(Link { transport, parser: ReplyParser::new() });
            let version = match self.read(Command::Version)? {
                Value::Version(v) => v,
                other => return Err(self.unexpected(Command::Version, other)),
            };
            let flash_images = match self.read(Command::FlashImageCount)? {
                Value::FlashImageCount(n) => n,
                other => return Err(self.unexpected(Command::FlashImageCount, other)),
            };
            self.info = Some(DeviceInfo { device, version, flash_images });
            self.stats.connects += 1;
        }
        self.info.as_ref().ok_or_else(|| Error::NoDevice { what: self.connector.describe() })
    }

    /// Whether a link is open.
    pub fn is_connected(&self) -> bool {
        self.link.is_some()
    }

    /// What start-up read (after the first connect).
    pub fn info(&self) -> Option<&DeviceInfo> {
        self.info.as_ref()
    }

    /// Counters.
    pub fn stats(&self) -> DriverStats {
        self.stats
    }

    fn device(&self) -> String {
        self.link.as_ref().map_or_else(|| self.connector.describe(), |l| l.transport.name())
    }

    fn unexpected(&self, command: Command, got: Value) -> Error {
        Error::Protocol { device: self.device(), command, detail: format!("answered with {got:?}") }
    }

    /// Sends one request and waits for its reply (none for a software reset).
    fn exchange(&mut self, req: &Request) -> Result<Option<Reply>> {
        if self.link.is_none() {
            self.connect()?;
        }
        let sequence = if req.is_read() {
            0
        } else {
            self.sequence_number = self.sequence_number.wrapping_add(1);
            self.sequence_number
        };
        let reports = req.encode(sequence)?;
        let timeout = self.cfg.reply_timeout;
        let command = req.command();
        let Some(link) = self.link.as_mut() else {
            return Err(Error::NoDevice { what: self.connector.describe() });
        };
        link.parser.clear();
        let sent = reports.iter().try_for_each(|r| link.transport.send_report(r, timeout));
        if let Err(e) = sent {
            return Err(self.drop_link(e));
        }
        if !req.expects_reply() {
            return Ok(None);
        }
        let deadline = Instant::now() + timeout;
        let mut buf = [0u8; REPORT_LEN];
        loop {
            let Some(link) = self.link.as_mut() else {
                return Err(Error::NoDevice { what: self.connector.describe() });
            };
            while let Some(r) = link.parser.poll() {
                match r {
                    Ok(reply) if reply.flags.read == req.is_read() => return Ok(Some(reply)),
                    Ok(_) => self.stats.stale_replies += 1,
                    Err(_) => self.stats.parse_errors += 1,
                }
            }
            let now = Instant::now();
            if now >= deadline {
                let device = self.device();
                return Err(Error::Timeout { device, command, waited: timeout });
            }
            let Some(link) = self.link.as_mut() else {
                return Err(Error::NoDevice { what: self.connector.describe() });
            };
            match link.transport.recv(&mut buf, deadline - now) {
                Ok(n) => link.parser.feed(&buf[..n]),
                Err(e) => return Err(self.drop_link(e)),
            }
        }
    }

    fn drop_link(&mut self, e: Error) -> Error {
        if matches!(e, Error::Disconnected { .. }) && self.link.take().is_some() {
            self.stats.disconnects += 1;
            tracing::warn!("DLPC350: {e}");
        }
        e
    }

    fn request(&mut self, req: &Request) -> Result<Option<Reply>> {
        let mut attempt = 0;
        loop {
            match self.exchange(req) {
                Err(e) if e.is_transient() && attempt < self.cfg.retries => {
                    attempt += 1;
                    self.stats.retries += 1;
                    tracing::debug!(attempt, "DLPC350 {}: {e}; sending again", req.command());
                }
                other => return other,
            }
        }
    }

    fn refused(&self, command: Command, why: impl std::fmt::Display) -> Error {
        Error::Refused { device: self.device(), command, why: why.to_string() }
    }

    /// Sends a write and checks its ACK.
    pub fn send(&mut self, req: &Request) -> Result<()> {
        let command = req.command();
        match self.request(req)? {
            Some(reply) => reply.check_ack().map_err(|e| self.refused(command, e)),
            None => Ok(()),
        }
    }

    /// Writes a register.
    pub fn write(&mut self, value: Value) -> Result<()> {
        self.send(&Request::Set(value))
    }

    /// Reads a register.
    pub fn read(&mut self, command: Command) -> Result<Value> {
        let reply = self.request(&Request::Get(command))?.ok_or_else(|| Error::Protocol {
            device: self.device(),
            command,
            detail: "no reply to a read".into(),
        })?;
        let data = reply.read_data().map_err(|e| self.refused(command, e))?;
        Value::decode(command, data).map_err(|e| Error::Protocol {
            device: self.device(),
            command,
            detail: e.to_string(),
        })
    }

    fn poll_until(
        &mut self,
        command: Command,
        what: &'static str,
        done: impl Fn(&Value) -> bool,
    ) -> Result<Value> {
        let start = Instant::now();
        loop {
            let v = self.read(command)?;
            if done(&v) {
                return Ok(v);
            }
            if start.elapsed() >= self.cfg.state_timeout {
                return Err(Error::NotReached {
                    device: self.device(),
                    what,
                    waited: self.cfg.state_timeout,
                });
            }
            std::thread::sleep(self.cfg.poll_interval);
        }
    }

    /// Every status register and mode.
    pub fn status(&mut self) -> Result<Status> {
        let mut get = |c: Command| self.read(c);
        let (power, hw, sys, main, display, sequence, exposure) = (
            get(Command::PowerControl)?,
            get(Command::StatusHw)?,
            get(Command::StatusSys)?,
            get(Command::StatusMain)?,
            get(Command::DisplayMode)?,
            get(Command::Sequence)?,
            get(Command::ExposurePeriod)?,
        );
        match (power, hw, sys, main, display, sequence, exposure) {
            (
                Value::PowerMode(power),
                Value::HwStatus(hw),
                Value::SysStatus(sys),
                Value::MainStatus(main),
                Value::DisplayMode(display),
                Value::Sequence(sequence),
                Value::ExposurePeriod(exposure),
            ) => Ok(Status { power, hw, sys, main, display, sequence, exposure }),
            other => Err(Error::Protocol {
                device: self.device(),
                command: Command::StatusHw,
                detail: format!("status reads gave {other:?}"),
            }),
        }
    }

    /// Stops the sequence and waits until it reads stopped.
    pub fn stop(&mut self) -> Result<()> {
        self.write(Value::Sequence(SequenceCommand::Stop))?;
        self.poll_until(Command::Sequence, "sequence stop", |v| {
            *v == Value::Sequence(SequenceCommand::Stop)
        })?;
        Ok(())
    }

    /// Starts (or resumes) the programmed sequence.
    pub fn start(&mut self) -> Result<()> {
        self.write(Value::Sequence(SequenceCommand::Start))
    }

    /// Pauses the sequence.
    pub fn pause(&mut self) -> Result<()> {
        self.write(Value::Sequence(SequenceCommand::Pause))
    }

    /// Validates the programmed LUT: starts validation, polls until not busy, fails on bit 0
    /// or bit 1 (bit 3 alone is normal without black fills).
    pub fn validate(&mut self) -> Result<ValidationStatus> {
        self.send(&Request::StartValidation)?;
        let start = Instant::now();
        loop {
            let status = match self.read(Command::LutValid)? {
                Value::Validation(s) => s,
                other => return Err(self.unexpected(Command::LutValid, other)),
            };
            if !status.busy() {
                if status.failed() {
                    return Err(Error::Validation { status });
                }
                return Ok(status);
            }
            if start.elapsed() >= self.cfg.validation_timeout {
                return Err(Error::Validation { status });
            }
            std::thread::sleep(self.cfg.poll_interval);
        }
    }

    /// Checks a program before any I/O; the error names what is wrong.
    pub fn check_program(&self, p: &SequenceProgram) -> Result<()> {
        let bad = |what: String| Err(Error::InvalidInput { what });
        p.exposure.check().map_err(|what| Error::InvalidInput { what })?;
        if p.lut.is_empty() || p.lut.len() > coax_projector_protocol::MAX_PATTERN_LUT_ENTRIES {
            return bad(format!("a pattern LUT of {} entries (1–128 allowed)", p.lut.len()));
        }
        if p.images.is_empty() || p.images.len() > coax_projector_protocol::MAX_IMAGE_LUT_ENTRIES {
            return bad(format!("an image LUT of {} entries (1–64 allowed)", p.images.len()));
        }
        if let Some(info) = &self.info
            && let Some(&i) = p.images.iter().find(|&&i| i >= info.flash_images)
        {
            return bad(format!(
                "flash image {i}: the controller holds {} images (0–{})",
                info.flash_images,
                info.flash_images.saturating_sub(1)
            ));
        }
        LutEntry::lut_bytes(&p.lut)?;
        Ok(())
    }

    /// Programs and starts a flash-image pattern sequence in the bring-up order of hardware.md
    /// §2.5: power up, stop, pattern mode, source, LUT control, exposure, trigger mode, the
    /// pattern LUT and the image LUT through the mailbox, validation, start (twice when coming
    /// out of video mode). Refused before any I/O when the program breaks a rule.
    pub fn program(&mut self, p: &SequenceProgram) -> Result<ValidationStatus> {
        self.connect()?;
        self.check_program(p)?;
        // 1. power
        if self.read(Command::PowerControl)? != Value::PowerMode(PowerMode::Normal) {
            self.write(Value::PowerMode(PowerMode::Normal))?;
            self.poll_until(Command::PowerControl, "wake from standby", |v| {
                *v == Value::PowerMode(PowerMode::Normal)
            })?;
        }
        // 2. stop, 3. pattern mode (SOURCE_SEL = 0 first, as slstudio does)
        self.stop()?;
        let from_video = self.read(Command::DisplayMode)? != Value::DisplayMode(DisplayMode::Pattern);
        if from_video {
            self.write(Value::InputSource { source: InputSource::ParallelRgb, port_width: 0 })?;
            self.write(Value::DisplayMode(DisplayMode::Pattern))?;
            self.poll_until(Command::DisplayMode, "pattern mode", |v| {
                *v == Value::DisplayMode(DisplayMode::Pattern)
            })?;
        }
        // 5.–8.
        self.write(Value::PatternSource(PatternSource::Flash))?;
        self.write(Value::PatternConfig(PatternConfig {
            lut_entries: p.lut.len(),
            repeat: p.repeat,
            trig_out2_every: p.trig_out2_every,
            image_entries: p.images.len(),
        }))?;
        self.write(Value::ExposurePeriod(p.exposure))?;
        self.write(Value::TriggerMode(TriggerMode::Trigger))?;
        // 9. pattern LUT, 10. image LUT
        self.write(Value::Mailbox(Mailbox::PatternLut))?;
        self.write(Value::MailboxAddress(0))?;
        self.send(&Request::MailboxData(LutEntry::lut_bytes(&p.lut)?))?;
        self.write(Value::Mailbox(Mailbox::Closed))?;
        self.write(Value::Mailbox(Mailbox::ImageLut))?;
        self.write(Value::MailboxAddress(0))?;
        // One byte per image index (TI's API swaps exactly two entries, a [1] quirk that no
        // second source shows; not applied).
        self.send(&Request::MailboxData(p.images.clone()))?;
        self.write(Value::Mailbox(Mailbox::Closed))?;
        // LEDs: the sequencer switches them per LUT entry.
        self.write(Value::LedEnable(LedEnable { sequencer: true, ..LedEnable::default() }))?;
        let reg = |l: u8| if self.cfg.led_current_inverted { 255 - l } else { l };
        let [r, g, b] = p.led_level;
        self.write(Value::LedCurrent(LedCurrent { red: reg(r), green: reg(g), blue: reg(b) }))?;
        // 11. validate, 12. start
        let status = self.validate()?;
        self.start()?;
        if from_video {
            std::thread::sleep(self.cfg.second_start_delay);
            self.start()?;
        }
        let hw = match self.read(Command::StatusHw)? {
            Value::HwStatus(h) => h,
            other => return Err(self.unexpected(Command::StatusHw, other)),
        };
        if hw.sequence_error() || hw.sequence_abort() {
            return Err(
                self.refused(Command::Sequence, format!("STATUS_HW after start: {}", hw.errors().join(", ")))
            );
        }
        self.stats.programs += 1;
        Ok(status)
    }
}
