//! The DLPC350 commands Coax uses, with their codes and payload sizes (hardware.md §2.3).
//!
//! A command word is `CMD2 << 8 | CMD3`; on the wire it is stored little-endian, so CMD3 (the
//! low byte) comes first.

/// A DLPC350 command (TI's names in the variant docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Command {
    /// POWER_CONTROL 0x0200: normal / standby.
    PowerControl,
    /// GET_VERSION 0x0205 (read only).
    Version,
    /// SW_RESET 0x0802 (write only, no ACK).
    SoftwareReset,
    /// LED_CURRENT 0x0B01: R, G, B PWM registers.
    LedCurrent,
    /// SOURCE_SEL 0x1A00: input source and port width.
    InputSource,
    /// LED_ENABLE 0x1A07.
    LedEnable,
    /// STATUS_HW 0x1A0A (read only).
    StatusHw,
    /// STATUS_SYS 0x1A0B (read only).
    StatusSys,
    /// STATUS_MAIN 0x1A0C (read only).
    StatusMain,
    /// LUT_VALID 0x1A1A: a write starts validation, a read returns its result.
    LutValid,
    /// DISP_MODE 0x1A1B: video or pattern mode.
    DisplayMode,
    /// PAT_DISP_MODE 0x1A22: pattern data from the video port or flash.
    PatternSource,
    /// PAT_TRIG_MODE 0x1A23.
    TriggerMode,
    /// PAT_START_STOP 0x1A24.
    Sequence,
    /// PAT_EXPO_PRD 0x1A29: exposure and frame period.
    ExposurePeriod,
    /// PAT_CONFIG 0x1A31: LUT control.
    PatternConfig,
    /// MBOX_ADDRESS 0x1A32.
    MailboxAddress,
    /// MBOX_CONTROL 0x1A33.
    MailboxControl,
    /// MBOX_DATA 0x1A34 (variable length).
    MailboxData,
    /// NUM_IMAGE_IN_FLASH 0x1A42 (read only).
    FlashImageCount,
}

impl Command {
    /// Every command.
    pub const ALL: [Command; 20] = [
        Command::PowerControl,
        Command::Version,
        Command::SoftwareReset,
        Command::LedCurrent,
        Command::InputSource,
        Command::LedEnable,
        Command::StatusHw,
        Command::StatusSys,
        Command::StatusMain,
        Command::LutValid,
        Command::DisplayMode,
        Command::PatternSource,
        Command::TriggerMode,
        Command::Sequence,
        Command::ExposurePeriod,
        Command::PatternConfig,
        Command::MailboxAddress,
        Command::MailboxControl,
        Command::MailboxData,
        Command::FlashImageCount,
    ];

    /// The command word, `CMD2 << 8 | CMD3`.
    pub fn code(self) -> u16 {
        match self {
            Command::PowerControl => 0x0200,
            Command::Version => 0x0205,
            Command::SoftwareReset => 0x0802,
            Command::LedCurrent => 0x0B01,
            Command::InputSource => 0x1A00,
            Command::LedEnable => 0x1A07,
            Command::StatusHw => 0x1A0A,
            Command::StatusSys => 0x1A0B,
            Command::StatusMain => 0x1A0C,
            Command::LutValid => 0x1A1A,
            Command::DisplayMode => 0x1A1B,
            Command::PatternSource => 0x1A22,
            Command::TriggerMode => 0x1A23,
            Command::Sequence => 0x1A24,
            Command::ExposurePeriod => 0x1A29,
            Command::PatternConfig => 0x1A31,
            Command::MailboxAddress => 0x1A32,
            Command::MailboxControl => 0x1A33,
            Command::MailboxData => 0x1A34,
            Command::FlashImageCount => 0x1A42,
        }
    }

    /// The command with this word, if Coax knows it.
    pub fn from_code(code: u16) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.code() == code)
    }

    /// TI's name, for messages.
    pub fn name(self) -> &'static str {
        match self {
            Command::PowerControl => "POWER_CONTROL",
            Command::Version => "GET_VERSION",
            Command::SoftwareReset => "SW_RESET",
            Command::LedCurrent => "LED_CURRENT",
            Command::InputSource => "SOURCE_SEL",
            Command::LedEnable => "LED_ENABLE",
            Command::StatusHw => "STATUS_HW",
            Command::StatusSys => "STATUS_SYS",
            Command::StatusMain => "STATUS_MAIN",
            Command::LutValid => "LUT_VALID",
            Command::DisplayMode => "DISP_MODE",
            Command::PatternSource => "PAT_DISP_MODE",
            Command::TriggerMode => "PAT_TRIG_MODE",
            Command::Sequence => "PAT_START_STOP",
            Command::ExposurePeriod => "PAT_EXPO_PRD",
            Command::PatternConfig => "PAT_CONFIG",
            Command::MailboxAddress => "MBOX_ADDRESS",
            Command::MailboxControl => "MBOX_CONTROL",
            Command::MailboxData => "MBOX_DATA",
            Command::FlashImageCount => "NUM_IMAGE_IN_FLASH",
        }
    }

    /// Data bytes of a write (`None`: variable, MBOX_DATA; `Some(0)` also for SW_RESET).
    /// Read-only commands return `None` from [`writable`](Self::writable).
    pub fn write_len(self) -> Option<usize> {
        match self {
            Command::MailboxData => None,
            Command::SoftwareReset => Some(0),
            other => other.read_len(),
        }
    }

    /// Data bytes of a read reply (`None` for commands that cannot be read).
    pub fn read_len(self) -> Option<usize> {
        match self {
            Command::Version => Some(16),
            Command::LedCurrent => Some(3),
            Command::ExposurePeriod => Some(8),
            Command::PatternConfig => Some(4),
            Command::PowerControl
            | Command::InputSource
            | Command::LedEnable
            | Command::StatusHw
            | Command::StatusSys
            | Command::StatusMain
            | Command::LutValid
            | Command::DisplayMode
            | Command::PatternSource
            | Command::TriggerMode
            | Command::Sequence
            | Command::MailboxAddress
            | Command::MailboxControl
            | Command::FlashImageCount => Some(1),
            Command::SoftwareReset | Command::MailboxData => None,
        }
    }

    /// Whether the host may write it.
    pub fn writable(self) -> bool {
        !matches!(
            self,
            Command::Version
                | Command::StatusHw
                | Command::StatusSys
                | Command::StatusMain
                | Command::FlashImageCount
        )
    }

    /// Whether the host may read it.
    pub fn readable(self) -> bool {
        self.read_len().is_some()
    }
}

impl std::fmt::Display for Command {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({:#06x})", self.name(), self.code())
    }
}
