//! Register values: what a write carries and a read returns, one type per register, and
//! [`Value`], the register-independent view the request and reply code works with.
//!
//! Multi-byte fields are little-endian (hardware.md §2.2). Decoding is strict about lengths and
//! undefined codes, so a reply that is not what was asked for is an error, not a wrong value.

use crate::Command;
use crate::error::{DecodeError, EncodeError};

macro_rules! code_enum {
    ($(#[$m:meta])* $name:ident { $($(#[$vm:meta])* $v:ident = $c:expr),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum $name { $($(#[$vm])* $v),+ }
        impl $name {
            /// Every value.
            pub const ALL: &'static [$name] = &[$($name::$v),+];
            /// The byte on the wire.
            pub fn code(self) -> u8 { match self { $($name::$v => $c),+ } }
            /// From the byte on the wire.
            pub fn from_code(code: u8) -> Option<Self> {
                match code { $(c if c == $c => Some($name::$v),)+ _ => None }
            }
        }
    };
}

code_enum!(
    /// POWER_CONTROL.
    PowerMode { /// 0
    Normal = 0, /// 1
    Standby = 1 }
);
code_enum!(
    /// DISP_MODE.
    DisplayMode { /// 0: video mode
    Video = 0, /// 1: pattern mode (912×1140, 1–8 bit, no image processing)
    Pattern = 1 }
);
code_enum!(
    /// PAT_DISP_MODE: where pattern data comes from.
    PatternSource { /// 0: the video port (RGB / FPD-link), streamed
    VideoPort = 0, /// 3: images in flash
    Flash = 3 }
);
code_enum!(
    /// PAT_TRIG_MODE.
    TriggerMode {
    /// 0: VSYNC
    Vsync = 0,
    /// 1: internal timer or TRIG_IN_1 / TRIG_IN_2, per LUT entry
    Trigger = 1,
    /// 2: TRIG_IN_1 toggles between two patterns, TRIG_IN_2 advances
    Toggle = 2,
    /// 3: like 1 with variable exposure
    VariableExposure = 3,
    /// 4: VSYNC with variable exposure
    VsyncVariableExposure = 4,
    }
);
code_enum!(
    /// PAT_START_STOP.
    SequenceCommand {
    /// 0: stop (the next start restarts from the beginning)
    Stop = 0,
    /// 1: pause (the next start shows the current pattern again)
    Pause = 1,
    /// 2: start
    Start = 2,
    }
);
code_enum!(
    /// MBOX_CONTROL: which table the mailbox is open on.
    Mailbox {
    /// 0: closed
    Closed = 0,
    /// 1: image-index LUT
    ImageLut = 1,
    /// 2: pattern LUT
    PatternLut = 2,
    /// 3: variable-exposure LUT
    VariableExposureLut = 3,
    }
);
code_enum!(
    /// SOURCE_SEL bits 2:0.
    InputSource {
    /// 0: parallel RGB
    ParallelRgb = 0,
    /// 1: internal test pattern
    TestPattern = 1,
    /// 2: flash
    Flash = 2,
    /// 3: FPD-link
    FpdLink = 3,
    }
);

/// LED_ENABLE: bit 0 red, 1 green, 2 blue, 3 sequencer control (the sequencer switches LEDs
/// per pattern; the R/G/B bits are then ignored).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct LedEnable {
    /// red
    pub red: bool,
    /// green
    pub green: bool,
    /// blue
    pub blue: bool,
    /// the sequencer switches LEDs per pattern
    pub sequencer: bool,
}

impl LedEnable {
    fn to_byte(self) -> u8 {
        u8::from(self.red)
            | u8::from(self.green) << 1
            | u8::from(self.blue) << 2
            | u8::from(self.sequencer) << 3
    }

    fn from_byte(b: u8) -> Self {
        Self { red: b & 1 != 0, green: b & 2 != 0, blue: b & 4 != 0, sequencer: b & 8 != 0 }
    }
}

/// LED_CURRENT: the R, G, B PWM registers as written (on the LCR4500 EVM the register is the
/// inverse of the current, 255 − level; the driver applies that, not this type).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct LedCurrent {
    /// red register
    pub red: u8,
    /// green register
    pub green: u8,
    /// blue register
    pub blue: u8,
}

/// PAT_EXPO_PRD: exposure and frame period, µs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ExposurePeriod {
    /// exposure, µs
    pub exposure_us: u32,
    /// frame period, µs
    pub period_us: u32,
}

impl ExposurePeriod {
    /// The controller's rule: exposure = period, or exposure ≤ period − 230 µs. The error
    /// names the rule and the values.
    pub fn check(&self) -> Result<(), String> {
        let (e, p) = (self.exposure_us, self.period_us);
        if e == 0 || p == 0 {
            return Err(format!("exposure {e} µs and frame period {p} µs must both be above zero"));
        }
        if e == p || p.checked_sub(e).is_some_and(|gap| gap >= crate::MIN_DARK_GAP_US) {
            Ok(())
        } else {
            Err(format!(
                "exposure {e} µs with frame period {p} µs breaks the DLPC350 rule: exposure = period, \
                 or exposure ≤ period − {} µs",
                crate::MIN_DARK_GAP_US
            ))
        }
    }
}

/// PAT_CONFIG: LUT control. Counts are natural numbers here; the wire carries them minus one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct PatternConfig {
    /// pattern-LUT entries, 1–128
    pub lut_entries: usize,
    /// repeat the sequence (else run it once)
    pub repeat: bool,
    /// TRIG_OUT_2 pulses once every this many patterns, 1–256
    pub trig_out2_every: usize,
    /// image-LUT entries, 1–64
    pub image_entries: usize,
}

impl PatternConfig {
    fn to_bytes(self) -> Result<[u8; 4], EncodeError> {
        let count = |field, value: usize, max: usize| {
            if (1..=max).contains(&value) {
                Ok((value - 1) as u8)
            } else {
                Err(EncodeError::Count { field, value, min: 1, max })
            }
        };
        Ok([
            count("PAT_CONFIG LUT entries", self.lut_entries, crate::MAX_PATTERN_LUT_ENTRIES)?,
            u8::from(self.repeat),
            count("PAT_CONFIG TRIG_OUT_2 pattern count", self.trig_out2_every, 256)?,
            count("PAT_CONFIG image entries", self.image_entries, crate::MAX_IMAGE_LUT_ENTRIES)?,
        ])
    }

    fn from_bytes(b: [u8; 4]) -> Self {
        Self {
            lut_entries: usize::from(b[0]) + 1,
            repeat: b[1] & 1 != 0,
            trig_out2_every: usize::from(b[2]) + 1,
            image_entries: usize::from(b[3]) + 1,
        }
    }
}

/// A version word: major [31:24], minor [23:16], patch [15:0].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct VersionNumber {
    /// major
    pub major: u8,
    /// minor
    pub minor: u8,
    /// patch
    pub patch: u16,
}

impl VersionNumber {
    fn from_word(w: u32) -> Self {
        Self { major: (w >> 24) as u8, minor: (w >> 16) as u8, patch: w as u16 }
    }

    fn word(self) -> u32 {
        u32::from(self.major) << 24 | u32::from(self.minor) << 16 | u32::from(self.patch)
    }
}

impl std::fmt::Display for VersionNumber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{}.{}", self.major, self.minor, self.patch)
    }
}

/// GET_VERSION: four version words.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Version {
    /// application firmware
    pub app: VersionNumber,
    /// API
    pub api: VersionNumber,
    /// software configuration
    pub sw_config: VersionNumber,
    /// sequence configuration
    pub seq_config: VersionNumber,
}

impl std::fmt::Display for Version {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "app {}, API {}, sw config {}, seq config {}",
            self.app, self.api, self.sw_config, self.seq_config
        )
    }
}

/// STATUS_HW.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct HwStatus(pub u8);

impl HwStatus {
    /// bit 0: initialisation done (0 = error)
    pub fn init_done(self) -> bool {
        self.0 & 1 != 0
    }
    /// bit 2: DRC error
    pub fn drc_error(self) -> bool {
        self.0 & 4 != 0
    }
    /// bit 3: forced swap error
    pub fn forced_swap_error(self) -> bool {
        self.0 & 8 != 0
    }
    /// bit 6: sequence abort
    pub fn sequence_abort(self) -> bool {
        self.0 & 0x40 != 0
    }
    /// bit 7: sequence error
    pub fn sequence_error(self) -> bool {
        self.0 & 0x80 != 0
    }
    /// Whether any error bit is set (or initialisation is not done).
    pub fn has_error(self) -> bool {
        !self.init_done() || self.0 & 0xCC != 0
    }
    /// The set error bits, named.
    pub fn errors(self) -> Vec<&'static str> {
        let mut v = Vec::new();
        if !self.init_done() {
            v.push("initialisation not done");
        }
        for (bit, name) in
            [(4, "DRC error"), (8, "forced swap error"), (0x40, "sequence abort"), (0x80, "sequence error")]
        {
            if self.0 & bit != 0 {
                v.push(name);
            }
        }
        v
    }
}

/// STATUS_SYS.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct SysStatus(pub u8);

impl SysStatus {
    /// bit 0: internal memory test passed
    pub fn memory_ok(self) -> bool {
        self.0 & 1 != 0
    }
}

/// STATUS_MAIN.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct MainStatus(pub u8);

impl MainStatus {
    /// bit 0: DMD parked
    pub fn dmd_parked(self) -> bool {
        self.0 & 1 != 0
    }
    /// bit 1: sequencer running
    pub fn sequencer_running(self) -> bool {
        self.0 & 2 != 0
    }
    /// bit 2: frame buffer frozen
    pub fn buffer_frozen(self) -> bool {
        self.0 & 4 != 0
    }
    /// bit 3: gamma correction on
    pub fn gamma_enabled(self) -> bool {
        self.0 & 8 != 0
    }
}

/// LUT_VALID read: bit 7 busy; bit 0 exposure/period invalid, bit 1 pattern numbers invalid
/// (both failures); bits 2–4 warnings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct ValidationStatus(pub u8);

impl ValidationStatus {
    /// bit 0
    pub const EXPOSURE_INVALID: u8 = 1;
    /// bit 1
    pub const PATTERN_INVALID: u8 = 2;
    /// bit 2
    pub const TRIG_OUT1_OR_BLACK_OVERLAP: u8 = 4;
    /// bit 3
    pub const NO_POST_VECTOR: u8 = 8;
    /// bit 4
    pub const SHORT_DARK_GAP: u8 = 0x10;
    /// bit 7
    pub const BUSY: u8 = 0x80;

    /// Validation still running.
    pub fn busy(self) -> bool {
        self.0 & Self::BUSY != 0
    }
    /// Failed: bit 0 or bit 1 (bit 3 alone is expected without black periods).
    pub fn failed(self) -> bool {
        self.0 & (Self::EXPOSURE_INVALID | Self::PATTERN_INVALID) != 0
    }
    /// What the set bits say.
    pub fn describe(self) -> Vec<&'static str> {
        [
            (Self::EXPOSURE_INVALID, "exposure or frame period invalid"),
            (Self::PATTERN_INVALID, "pattern numbers in the LUT invalid"),
            (
                Self::TRIG_OUT1_OR_BLACK_OVERLAP,
                "warning: continuous TRIG_OUT_1 request or overlapping black sectors",
            ),
            (Self::NO_POST_VECTOR, "warning: no post-vector before an externally triggered vector"),
            (Self::SHORT_DARK_GAP, "warning: frame period − exposure < 230 µs"),
            (Self::BUSY, "busy"),
        ]
        .into_iter()
        .filter(|(bit, _)| self.0 & bit != 0)
        .map(|(_, s)| s)
        .collect()
    }
}

/// The contents of one register, as written or read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Value {
    /// POWER_CONTROL
    PowerMode(PowerMode),
    /// GET_VERSION (read only)
    Version(Version),
    /// LED_CURRENT
    LedCurrent(LedCurrent),
    /// SOURCE_SEL
    InputSource {
        /// the source
        source: InputSource,
        /// port width code 0 (30-bit) … 5 (8-bit)
        port_width: u8,
    },
    /// LED_ENABLE
    LedEnable(LedEnable),
    /// STATUS_HW (read only)
    HwStatus(HwStatus),
    /// STATUS_SYS (read only)
    SysStatus(SysStatus),
    /// STATUS_MAIN (read only)
    MainStatus(MainStatus),
    /// LUT_VALID read (writing starts validation: [`crate::Request::StartValidation`])
    Validation(ValidationStatus),
    /// DISP_MODE
    DisplayMode(DisplayMode),
    /// PAT_DISP_MODE
    PatternSource(PatternSource),
    /// PAT_TRIG_MODE
    TriggerMode(TriggerMode),
    /// PAT_START_STOP
    Sequence(SequenceCommand),
    /// PAT_EXPO_PRD
    ExposurePeriod(ExposurePeriod),
    /// PAT_CONFIG
    PatternConfig(PatternConfig),
    /// MBOX_ADDRESS, 0–127
    MailboxAddress(u8),
    /// MBOX_CONTROL
    Mailbox(Mailbox),
    /// NUM_IMAGE_IN_FLASH (read only)
    FlashImageCount(u8),
}

impl Value {
    /// The register it belongs to.
    pub fn command(&self) -> Command {
        match self {
            Value::PowerMode(_) => Command::PowerControl,
            Value::Version(_) => Command::Version,
            Value::LedCurrent(_) => Command::LedCurrent,
            Value::InputSource { .. } => Command::InputSource,
            Value::LedEnable(_) => Command::LedEnable,
            Value::HwStatus(_) => Command::StatusHw,
            Value::SysStatus(_) => Command::StatusSys,
            Value::MainStatus(_) => Command::StatusMain,
            Value::Validation(_) => Command::LutValid,
            Value::DisplayMode(_) => Command::DisplayMode,
            Value::PatternSource(_) => Command::PatternSource,
            Value::TriggerMode(_) => Command::TriggerMode,
            Value::Sequence(_) => Command::Sequence,
            Value::ExposurePeriod(_) => Command::ExposurePeriod,
            Value::PatternConfig(_) => Command::PatternConfig,
            Value::MailboxAddress(_) => Command::MailboxAddress,
            Value::Mailbox(_) => Command::MailboxControl,
            Value::FlashImageCount(_) => Command::FlashImageCount,
        }
    }

    /// Whether the host can write it (status, version and the validation result are read only).
    pub fn settable(&self) -> bool {
        self.command().writable() && !matches!(self, Value::Validation(_))
    }

    /// Its data bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, EncodeError> {
        Ok(match *self {
            Value::PowerMode(m) => vec![m.code()],
            Value::Version(v) => [v.app, v.api, v.sw_config, v.seq_config]
                .iter()
                .flat_map(|n| n.word().to_le_bytes())
                .collect(),
            Value::LedCurrent(c) => vec![c.red, c.green, c.blue],
            Value::InputSource { source, port_width } => {
                if port_width > 5 {
                    return Err(EncodeError::OutOfField {
                        field: "SOURCE_SEL port width",
                        value: port_width.into(),
                        max: 5,
                    });
                }
                vec![source.code() | port_width << 3]
            }
            Value::LedEnable(e) => vec![e.to_byte()],
            Value::HwStatus(s) => vec![s.0],
            Value::SysStatus(s) => vec![s.0],
            Value::MainStatus(s) => vec![s.0],
            Value::Validation(s) => vec![s.0],
            Value::DisplayMode(m) => vec![m.code()],
            Value::PatternSource(s) => vec![s.code()],
            Value::TriggerMode(m) => vec![m.code()],
            Value::Sequence(s) => vec![s.code()],
            Value::ExposurePeriod(x) => {
                let mut v = x.exposure_us.to_le_bytes().to_vec();
                v.extend_from_slice(&x.period_us.to_le_bytes());
                v
            }
            Value::PatternConfig(c) => c.to_bytes()?.to_vec(),
            Value::MailboxAddress(a) => {
                if a > 127 {
                    return Err(EncodeError::OutOfField { field: "MBOX_ADDRESS", value: a.into(), max: 127 });
                }
                vec![a]
            }
            Value::Mailbox(m) => vec![m.code()],
            Value::FlashImageCount(n) => vec![n],
        })
    }

    /// The value of `command` carried by `data` (a read reply, or a write's payload).
    pub fn decode(command: Command, data: &[u8]) -> Result<Value, DecodeError> {
        let expected = command.read_len().ok_or(DecodeError::Direction { command, read: true })?;
        if data.len() != expected {
            return Err(DecodeError::Length { command, expected, got: data.len() });
        }
        let b = data.first().copied().unwrap_or(0);
        let bad = || DecodeError::Value { command, byte: b };
        let le32 = |at: usize| {
            let mut w = [0u8; 4];
            if let Some(s) = data.get(at..at + 4) {
                w.copy_from_slice(s);
            }
            u32::from_le_bytes(w)
        };
        Ok(match command {
            // A standby read is "bits 1:0 ≠ 0" (TI's GetPowerMode).
            Command::PowerControl => {
                Value::PowerMode(if b & 3 != 0 { PowerMode::Standby } else { PowerMode::Normal })
            }
            Command::Version => Value::Version(Version {
                app: VersionNumber::from_word(le32(0)),
                api: VersionNumber::from_word(le32(4)),
                sw_config: VersionNumber::from_word(le32(8)),
                seq_config: VersionNumber::from_word(le32(12)),
            }),
            Command::LedCurrent => {
                Value::LedCurrent(LedCurrent { red: data[0], green: data[1], blue: data[2] })
            }
            Command::InputSource => Value::InputSource {
                source: InputSource::from_code(b & 7).ok_or_else(bad)?,
                port_width: (b >> 3) & 7,
            },
            Command::LedEnable => Value::LedEnable(LedEnable::from_byte(b)),
            Command::StatusHw => Value::HwStatus(HwStatus(b)),
            Command::StatusSys => Value::SysStatus(SysStatus(b)),
            Command::StatusMain => Value::MainStatus(MainStatus(b)),
            Command::LutValid => Value::Validation(ValidationStatus(b)),
            Command::DisplayMode => Value::DisplayMode(DisplayMode::from_code(b).ok_or_else(bad)?),
            Command::PatternSource => Value::PatternSource(PatternSource::from_code(b).ok_or_else(bad)?),
            Command::TriggerMode => Value::TriggerMode(TriggerMode::from_code(b).ok_or_else(bad)?),
            Command::Sequence => Value::Sequence(SequenceCommand::from_code(b).ok_or_else(bad)?),
            Command::ExposurePeriod => {
                Value::ExposurePeriod(ExposurePeriod { exposure_us: le32(0), period_us: le32(4) })
            }
            Command::PatternConfig => {
                Value::PatternConfig(PatternConfig::from_bytes([data[0], data[1], data[2], data[3]]))
            }
            Command::MailboxAddress => Value::MailboxAddress(b),
            Command::MailboxControl => Value::Mailbox(Mailbox::from_code(b).ok_or_else(bad)?),
            Command::FlashImageCount => Value::FlashImageCount(b),
            Command::SoftwareReset | Command::MailboxData => {
                return Err(DecodeError::Direction { command, read: true });
            }
        })
    }
}
