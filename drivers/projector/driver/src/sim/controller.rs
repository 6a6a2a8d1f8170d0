//! The simulated DLPC350's firmware: it reads requests with the protocol crate's
//! `RequestParser`, keeps the controller's registers, mailbox tables and sequencer, and answers
//! with the protocol crate's `Reply` encoding.
//!
//! What it enforces, as the controller does (hardware.md §2.3–2.5): sequence-related registers
//! (source, trigger mode, exposure, LUT control, mailbox) can only be changed while the sequence
//! is stopped (a NACK otherwise, as TI's docstrings require a stopped sequence); validation runs
//! for a few status reads (the busy bit) and then reports the exposure/period rule (bit 0, bit 4),
//! pattern numbers, bit depths, image indices and LUT lengths (bit 1); a start without a passed
//! validation since the last change sets the sequence-error bit of STATUS_HW and does not run.
//! What is a model, not a fact: how many reads validation stays busy, the minimum exposure per
//! bit depth (`[?]` in hardware.md §2.9, so a parameter), the number of flash images.

use std::time::Duration;

use coax_projector_protocol::{
    DisplayMode, ExposurePeriod, HwStatus, LedCurrent, LedEnable, LutEntry, MIN_DARK_GAP_US, Mailbox,
    MainStatus, PatternConfig, PatternSource, PowerMode, Reply, Request, RequestParser, SequenceCommand,
    TriggerMode, TriggerType, ValidationStatus, Value, Version, VersionNumber,
};

/// How the simulated controller behaves.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// 24-bit images in flash
    pub flash_images: u8,
    /// status reads for which validation stays busy
    pub validation_busy_reads: u32,
    /// POWER_CONTROL reads before a wake from standby completes
    pub wake_reads: u32,
    /// start in standby
    pub starts_in_standby: bool,
    /// start in video mode (as the EVM powers up)
    pub starts_in_video_mode: bool,
    /// least exposure per bit depth 1–8, µs (unknown for the real part: a parameter)
    pub min_exposure_us: [u32; 8],
    /// the version it reports
    pub version: Version,
}

impl Default for SimConfig {
    fn default() -> Self {
        let v = |major, minor, patch| VersionNumber { major, minor, patch };
        Self {
            flash_images: 16,
            validation_busy_reads: 2,
            wake_reads: 2,
            starts_in_standby: false,
            starts_in_video_mode: true,
            min_exposure_us: [0; 8],
            version: Version {
                app: v(3, 0, 0),
                api: v(2, 1, 0),
                sw_config: v(1, 0, 0),
                seq_config: v(1, 0, 0),
            },
        }
    }
}

/// What the simulated DMD shows at an instant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Showing {
    /// LUT entry index
    pub entry: usize,
    /// the LUT entry
    pub lut: LutEntry,
    /// the flash image it comes from
    pub image: u8,
}

/// The controller state.
#[derive(Debug, Clone)]
pub struct SimController {
    cfg: SimConfig,
    parser: RequestParser,
    power: PowerMode,
    wake_reads_left: Option<u32>,
    display: DisplayMode,
    source: PatternSource,
    trigger: TriggerMode,
    exposure: ExposurePeriod,
    config: PatternConfig,
    mailbox: Mailbox,
    address: usize,
    pattern_lut: Vec<LutEntry>,
    image_lut: Vec<u8>,
    validation: ValidationStatus,
    busy_reads_left: u32,
    validated: bool,
    sequence: SequenceCommand,
    started_at: Option<Duration>,
    hw: HwStatus,
    led_enable: LedEnable,
    led_current: LedCurrent,
    input_source: Value,
    /// starts that ran a sequence
    pub runs: u64,
}

impl SimController {
    /// A controller just powered on.
    pub fn new(cfg: SimConfig) -> Self {
        let power = if cfg.starts_in_standby { PowerMode::Standby } else { PowerMode::Normal };
        let display = if cfg.starts_in_video_mode { DisplayMode::Video } else { DisplayMode::Pattern };
        Self {
            parser: RequestParser::new(),
            power,
            wake_reads_left: None,
            display,
            source: PatternSource::VideoPort,
            trigger: TriggerMode::Vsync,
            exposure: ExposurePeriod { exposure_us: 8333, period_us: 8333 },
            config: PatternConfig { lut_entries: 1, repeat: true, trig_out2_every: 1, image_entries: 1 },
            mailbox: Mailbox::Closed,
            address: 0,
            pattern_lut: Vec::new(),
            image_lut: Vec::new(),
            validation: ValidationStatus(0),
            busy_reads_left: 0,
            validated: false,
            sequence: SequenceCommand::Stop,
            started_at: None,
            hw: HwStatus(1),
            led_enable: LedEnable::default(),
            led_current: LedCurrent { red: 0x97, green: 0x78, blue: 0x7D },
            input_source: Value::InputSource {
                source: coax_projector_protocol::InputSource::ParallelRgb,
                port_width: 0,
            },
            cfg,
            runs: 0,
        }
    }

    /// Host bytes in, reply bytes out, at time `now`.
    pub fn receive(&mut self, now: Duration, bytes: &[u8]) -> Vec<u8> {
        self.parser.feed(bytes);
        let mut out = Vec::new();
        while let Some(frame) = self.parser.poll() {
            let Ok(frame) = frame else { continue };
            let read = frame.flags.read;
            let reply = match Request::decode(&frame) {
                Ok(req) => self.handle(now, &req, frame.sequence),
                Err(_) => Some(Reply::nack(frame.sequence, read)),
            };
            if frame.flags.reply
                && let Some(r) = reply
            {
                out.extend(r.encode_bytes());
            }
        }
        out
    }

    fn running(&self) -> bool {
        self.sequence == SequenceCommand::Start && self.started_at.is_some()
    }

    fn handle(&mut self, now: Duration, req: &Request, seq: u8) -> Option<Reply> {
        let command = req.command();
        let ok = Some(Reply::ack(seq, command));
        let nack = Some(Reply::nack(seq, req.is_read()));
        let needs_stop = matches!(
            req,
            Request::Set(
                Value::PatternSource(_)
                    | Value::TriggerMode(_)
                    | Value::ExposurePeriod(_)
                    | Value::PatternConfig(_)
                    | Value::Mailbox(_)
                    | Value::MailboxAddress(_)
                    | Value::DisplayMode(_)
            ) | Request::MailboxData(_)
                | Request::StartValidation
        );
        if needs_stop && self.sequence != SequenceCommand::Stop {
            return nack;
        }
        if self.power == PowerMode::Standby
            && !matches!(req, Request::Set(Value::PowerMode(_)) | Request::Get(_))
        {
            return nack;
        }
        match req {
            Request::Get(c) => {
                let v = self.read(now, *c)?;
                let data = v.to_bytes().ok()?;
                Some(Reply::data(0, &data))
            }
            Request::SoftwareReset => {
                *self = SimController::new(self.cfg.clone());
                None
            }
            Request::StartValidation => {
                self.validation = ValidationStatus(ValidationStatus::BUSY);
                self.busy_reads_left = self.cfg.validation_busy_reads;
                ok
            }
            Request::MailboxData(data) => {
                match self.mailbox {
                    Mailbox::PatternLut => {
                        for (i, c) in data.chunks(3).enumerate() {
                            let [a, b, c] = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
                            let at = self.address + i;
                            if at >= coax_projector_protocol::MAX_PATTERN_LUT_ENTRIES {
                                return nack;
                            }
                            if self.pattern_lut.len() <= at {
                                self.pattern_lut.resize(at + 1, LutEntry::from_bytes([0, 0, 0]));
                            }
                            self.pattern_lut[at] = LutEntry::from_bytes([a, b, c]);
                        }
                    }
                    Mailbox::ImageLut => {
                        for (i, &b) in data.iter().enumerate() {
                            let at = self.address + i;
                            if at >= coax_projector_protocol::MAX_IMAGE_LUT_ENTRIES {
                                return nack;
                            }
                            if self.image_lut.len() <= at {
                                self.image_lut.resize(at + 1, 0);
                            }
                            self.image_lut[at] = b;
                        }
                    }
                    Mailbox::Closed | Mailbox::VariableExposureLut => return nack,
                }
                self.validated = false;
                ok
            }
            Request::Set(v) => {
                match *v {
                    Value::PowerMode(m) => {
                        if m == PowerMode::Normal && self.power == PowerMode::Standby {
                            self.wake_reads_left = Some(self.cfg.wake_reads);
                        } else {
                            self.power = m;
                        }
                    }
                    Value::LedCurrent(c) => self.led_current = c,
                    Value::InputSource { .. } => self.input_source = *v,
                    Value::LedEnable(e) => self.led_enable = e,
                    Value::DisplayMode(m) => self.display = m,
                    Value::PatternSource(s) => self.source = s,
                    Value::TriggerMode(t) => self.trigger = t,
                    Value::ExposurePeriod(x) => self.exposure = x,
                    Value::PatternConfig(c) => self.config = c,
                    Value::MailboxAddress(a) => self.address = usize::from(a),
                    Value::Mailbox(m) => {
                        self.mailbox = m;
                        self.address = 0;
                    }
                    Value::Sequence(s) => return self.sequence_command(now, s, seq),
                    _ => return nack,
                }
                if !matches!(v, Value::LedCurrent(_) | Value::LedEnable(_) | Value::PowerMode(_)) {
                    self.validated = false;
                }
                ok
            }
        }
    }

    fn sequence_command(&mut self, now: Duration, s: SequenceCommand, seq: u8) -> Option<Reply> {
        match s {
            SequenceCommand::Start => {
                if self.display != DisplayMode::Pattern || !self.validated {
                    // The firmware flags a start of an unvalidated or failed LUT as a sequence error.
                    self.hw.0 |= 0x80;
                    self.sequence = SequenceCommand::Stop;
                    self.started_at = None;
                } else {
                    if self.sequence != SequenceCommand::Start {
                        self.started_at = Some(now);
                        self.runs += 1;
                    }
                    self.sequence = SequenceCommand::Start;
                }
            }
            SequenceCommand::Stop => {
                self.sequence = SequenceCommand::Stop;
                self.started_at = None;
            }
            SequenceCommand::Pause => {
                if self.sequence == SequenceCommand::Start {
                    self.sequence = SequenceCommand::Pause;
                }
            }
        }
        Some(Reply::ack(seq, coax_projector_protocol::Command::Sequence))
    }

    fn read(&mut self, now: Duration, c: coax_projector_protocol::Command) -> Option<Value> {
        use coax_projector_protocol::Command as C;
        Some(match c {
            C::PowerControl => {
                if let Some(n) = self.wake_reads_left {
                    if n == 0 {
                        self.power = PowerMode::Normal;
                        self.wake_reads_left = None;
                    } else {
                        self.wake_reads_left = Some(n - 1);
                    }
                }
                Value::PowerMode(self.power)
            }
            C::Version => Value::Version(self.cfg.version),
            C::LedCurrent => Value::LedCurrent(self.led_current),
            C::InputSource => self.input_source,
            C::LedEnable => Value::LedEnable(self.led_enable),
            C::StatusHw => {
                let v = self.hw;
                // Error bits clear on read, as sticky status registers do.
                self.hw = HwStatus(1);
                Value::HwStatus(v)
            }
            C::StatusSys => Value::SysStatus(coax_projector_protocol::SysStatus(1)),
            C::StatusMain => {
                let running = self.showing(now).is_some() && self.sequence == SequenceCommand::Start;
                Value::MainStatus(MainStatus(u8::from(running) << 1))
            }
            C::LutValid => {
                if self.validation.busy() {
                    if self.busy_reads_left == 0 {
                        self.validation = self.validate();
                        self.validated = !self.validation.failed();
                    } else {
                        self.busy_reads_left -= 1;
                    }
                }
                Value::Validation(self.validation)
            }
            C::DisplayMode => Value::DisplayMode(self.display),
            C::PatternSource => Value::PatternSource(self.source),
            C::TriggerMode => Value::TriggerMode(self.trigger),
            C::Sequence => Value::Sequence(if self.running() && self.showing(now).is_none() {
                SequenceCommand::Stop
            } else {
                self.sequence
            }),
            C::ExposurePeriod => Value::ExposurePeriod(self.exposure),
            C::PatternConfig => Value::PatternConfig(self.config),
            C::MailboxAddress => Value::MailboxAddress(self.address as u8),
            C::MailboxControl => Value::Mailbox(self.mailbox),
            C::FlashImageCount => Value::FlashImageCount(self.cfg.flash_images),
            C::SoftwareReset | C::MailboxData => return None,
        })
    }

    /// The LUT_VALID result for the present registers and tables.
    fn validate(&self) -> ValidationStatus {
        let mut bits = 0;
        let (e, p) = (self.exposure.exposure_us, self.exposure.period_us);
        if e == 0 || e > p || (self.source == PatternSource::VideoPort && e != p) {
            bits |= ValidationStatus::EXPOSURE_INVALID;
        } else if e != p && p - e < MIN_DARK_GAP_US {
            bits |= ValidationStatus::SHORT_DARK_GAP;
        }
        let n = self.config.lut_entries;
        let lut = self.pattern_lut.get(..n);
        match lut {
            None => bits |= ValidationStatus::PATTERN_INVALID,
            Some(lut) => {
                let mut swaps = 0;
                for (i, entry) in lut.iter().enumerate() {
                    let depth_ok = (1..=8).contains(&entry.bit_depth);
                    let max_pattern = if entry.bit_depth == 8 { 2 } else { 25 };
                    if !depth_ok || (entry.pattern > max_pattern && entry.pattern != LutEntry::NO_PATTERN) {
                        bits |= ValidationStatus::PATTERN_INVALID;
                    }
                    if depth_ok && e < self.cfg.min_exposure_us[usize::from(entry.bit_depth - 1)] {
                        bits |= ValidationStatus::EXPOSURE_INVALID;
                    }
                    if entry.buffer_swap || i == 0 {
                        swaps += 1;
                    }
                    if entry.black_fill && e != p && p - e < MIN_DARK_GAP_US {
                        bits |= ValidationStatus::SHORT_DARK_GAP;
                    }
                    if entry.black_fill && entry.trig_out_prev {
                        bits |= ValidationStatus::TRIG_OUT1_OR_BLACK_OVERLAP;
                    }
                    if matches!(entry.trigger, TriggerType::ExternalPositive | TriggerType::ExternalNegative)
                        && i > 0
                        && !lut[i - 1].black_fill
                    {
                        bits |= ValidationStatus::NO_POST_VECTOR;
                    }
                }
                if self.source == PatternSource::Flash {
                    let images = self.image_lut.get(..self.config.image_entries);
                    let images_ok = images
                        .is_some_and(|im| im.iter().all(|&i| i < self.cfg.flash_images) && swaps <= im.len());
                    if !images_ok {
                        bits |= ValidationStatus::PATTERN_INVALID;
                    }
                }
            }
        }
        ValidationStatus(bits)
    }

    /// What the DMD shows at `now` (`None`: stopped, or a sequence run once has ended). Entries
    /// advance on the internal timer; externally triggered entries are taken as triggered on time
    /// (the simulated rig has no TRIG_IN line).
    pub fn showing(&self, now: Duration) -> Option<Showing> {
        let started = self.started_at?;
        let n = self.config.lut_entries.min(self.pattern_lut.len());
        if n == 0 || self.exposure.period_us == 0 {
            return None;
        }
        let elapsed_us = (now.saturating_sub(started)).as_micros();
        let mut index = (elapsed_us / u128::from(self.exposure.period_us)) as usize;
        if index >= n {
            if !self.config.repeat {
                return None;
            }
            index %= n;
        }
        let swaps =
            self.pattern_lut[..=index].iter().enumerate().filter(|(i, e)| e.buffer_swap || *i == 0).count();
        let image = self.image_lut.get(swaps.saturating_sub(1)).copied().unwrap_or(0);
        Some(Showing { entry: index, lut: self.pattern_lut[index], image })
    }

    /// LED enable register.
    pub fn led_enable(&self) -> LedEnable {
        self.led_enable
    }

    /// LED current registers.
    pub fn led_current(&self) -> LedCurrent {
        self.led_current
    }

    /// The pattern LUT as written.
    pub fn pattern_lut(&self) -> &[LutEntry] {
        &self.pattern_lut
    }

    /// The exposure and period registers.
    pub fn exposure(&self) -> ExposurePeriod {
        self.exposure
    }

    /// Power state.
    pub fn power(&self) -> PowerMode {
        self.power
    }
}

impl SimController {
    /// Validation busy for ever (the `StuckBusy` fault).
    pub(crate) fn force_busy(&mut self) {
        if self.validation.busy() {
            self.busy_reads_left = u32::MAX;
        }
    }
}
