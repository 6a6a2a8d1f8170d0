//! Host → LD4 requests: the command set Coax uses (hardware.md §1.4), their encoding, and the
//! byte-fed request parser the simulated device reads them with.
//!
//! A request is ASCII command letters plus a fixed binary payload, then the CRC-16/ARC low byte
//! first; no length field, no terminator. Only the handshake (`Start`) carries no CRC.

use crate::crc::crc16;
use crate::error::ParseError;
use crate::frame::{ByteQueue, Frame, Scan, be_i16, byte_in};
use crate::reply::ReplyKind;

/// The LD4 operating modes set with `Mw<m>A` (hardware.md §1.4, `[2+]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum OperatingMode {
    /// `D`: DC current (the mode after power-up and after the handshake).
    Current,
    /// `S`: sinusoidal signal generator.
    Sinusoidal,
    /// `T`: triangular signal generator.
    Triangular,
    /// `Q`: rectangular signal generator.
    Rectangular,
    /// `C`: focal-power mode (closed loop on the lens temperature, "controlled").
    FocalPower,
    /// `A`: analog input.
    Analog,
}

impl OperatingMode {
    /// Every mode, in `MMA` code order.
    pub const ALL: [OperatingMode; 6] = [
        OperatingMode::Current,
        OperatingMode::Sinusoidal,
        OperatingMode::Triangular,
        OperatingMode::Rectangular,
        OperatingMode::FocalPower,
        OperatingMode::Analog,
    ];

    /// The letter in `Mw<m>A` and in the `M<m>A` acknowledgement.
    pub fn letter(self) -> u8 {
        match self {
            OperatingMode::Current => b'D',
            OperatingMode::Sinusoidal => b'S',
            OperatingMode::Triangular => b'T',
            OperatingMode::Rectangular => b'Q',
            OperatingMode::FocalPower => b'C',
            OperatingMode::Analog => b'A',
        }
    }

    /// The mode with this letter.
    pub fn from_letter(letter: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.letter() == letter)
    }

    /// The code in the `MMA` (get mode) reply: 1 = current … 6 = analog.
    pub fn code(self) -> u8 {
        match self {
            OperatingMode::Current => 1,
            OperatingMode::Sinusoidal => 2,
            OperatingMode::Triangular => 3,
            OperatingMode::Rectangular => 4,
            OperatingMode::FocalPower => 5,
            OperatingMode::Analog => 6,
        }
    }

    /// The mode with this `MMA` code (7, position-controlled, has no `Mw` letter: `None`).
    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.code() == code)
    }
}

/// Which software current limit (`CrUA` / `CrLA`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CurrentLimit {
    /// `U`: upper limit.
    Upper,
    /// `L`: lower limit.
    Lower,
}

impl CurrentLimit {
    fn letter(self) -> u8 {
        match self {
            CurrentLimit::Upper => b'U',
            CurrentLimit::Lower => b'L',
        }
    }
}

/// The two forms of the firmware-version request seen in public drivers (hardware.md §1.4,
/// `[?]`): the driver tries them at start-up rather than assuming one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum VersionForm {
    /// `V` + CRC (pyopto).
    Short,
    /// `V 0x00` + CRC (elhananby).
    WithZero,
}

/// One host → device request. Values are the raw wire integers; [`crate::encoding`] converts
/// them from physical units.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Request {
    /// `Start` (no CRC): answered with `Ready\r\n`; resets the lens current to zero.
    Handshake,
    /// `H`: firmware type letter.
    FirmwareType,
    /// `V` / `V\0`: firmware version.
    FirmwareVersion(VersionForm),
    /// `X`: lens serial number (8 ASCII bytes).
    SerialNumber,
    /// `IR` + 8 zeros: the driver's own ID (8 ASCII bytes).
    DeviceId,
    /// `CrMA 0 0`: maximum output current (hundredths of a mA).
    MaxCurrent,
    /// `CrUA 0 0` / `CrLA 0 0`: a software current limit (current code).
    GetCurrentLimit(CurrentLimit),
    /// `Aw x`: set the current code (no reply on success).
    SetCurrent(i16),
    /// `Ar 0 0`: read the current code.
    GetCurrent,
    /// `Mw<m>A`: set the operating mode.
    SetMode(OperatingMode),
    /// `MMA`: read the operating mode.
    GetMode,
    /// `PwDA fp 0 0`: set the focal power (raw, firmware-type encoding; no reply on success).
    SetFocalPower(i16),
    /// `PrDA 0 0 0 0`: read the focal power (raw).
    GetFocalPower,
    /// `PwTA Tmax Tmin`: set the temperature limits (raw, °C × 16); the reply carries the
    /// focal-power range guaranteed over that window.
    SetTemperatureLimits {
        /// upper limit, °C × 16
        max: i16,
        /// lower limit, °C × 16
        min: i16,
    },
    /// `TCA`: read the lens temperature (°C × 16).
    LensTemperature,
}

impl Request {
    /// The frame to send, CRC included.
    pub fn encode(&self) -> Frame {
        let mut f = Frame::new();
        match *self {
            Request::Handshake => {
                f.extend(b"Start");
                return f;
            }
            Request::FirmwareType => f.extend(b"H"),
            Request::FirmwareVersion(VersionForm::Short) => f.extend(b"V"),
            Request::FirmwareVersion(VersionForm::WithZero) => f.extend(b"V\0"),
            Request::SerialNumber => f.extend(b"X"),
            Request::DeviceId => {
                f.extend(b"IR");
                f.extend(&[0; 8]);
            }
            Request::MaxCurrent => f.extend(b"CrMA\0\0"),
            Request::GetCurrentLimit(limit) => f.extend(&[b'C', b'r', limit.letter(), b'A', 0, 0]),
            Request::SetCurrent(x) => {
                f.extend(b"Aw");
                f.extend(&x.to_be_bytes());
            }
            Request::GetCurrent => f.extend(b"Ar\0\0"),
            Request::SetMode(mode) => f.extend(&[b'M', b'w', mode.letter(), b'A']),
            Request::GetMode => f.extend(b"MMA"),
            Request::SetFocalPower(raw) => {
                f.extend(b"PwDA");
                f.extend(&raw.to_be_bytes());
                f.extend(&[0, 0]);
            }
            Request::GetFocalPower => f.extend(b"PrDA\0\0\0\0"),
            Request::SetTemperatureLimits { max, min } => {
                f.extend(b"PwTA");
                f.extend(&max.to_be_bytes());
                f.extend(&min.to_be_bytes());
            }
            Request::LensTemperature => f.extend(b"TCA"),
        }
        f.push_crc();
        f
    }

    /// The kind of reply the device sends back, or `None` for the set commands that are silent
    /// on success (`Aw`, `PwDA`): those are confirmed by reading the value back.
    pub fn expected_reply(&self) -> Option<ReplyKind> {
        Some(match *self {
            Request::Handshake => ReplyKind::Ready,
            Request::FirmwareType => ReplyKind::FirmwareType,
            Request::FirmwareVersion(_) => ReplyKind::FirmwareVersion,
            Request::SerialNumber => ReplyKind::SerialNumber,
            Request::DeviceId => ReplyKind::DeviceId,
            Request::MaxCurrent => ReplyKind::MaxCurrent,
            Request::GetCurrentLimit(limit) => ReplyKind::CurrentLimit(limit),
            Request::SetCurrent(_) | Request::SetFocalPower(_) => return None,
            Request::GetCurrent => ReplyKind::Current,
            Request::SetMode(mode) => ReplyKind::ModeSet(mode),
            Request::GetMode => ReplyKind::ActiveMode,
            Request::GetFocalPower => ReplyKind::FocalPower,
            Request::SetTemperatureLimits { .. } => ReplyKind::TemperatureLimits,
            Request::LensTemperature => ReplyKind::LensTemperature,
        })
    }

    /// The command's mnemonic as the manual-derived tables write it (`PwDA`, `TCA`, …).
    pub fn mnemonic(&self) -> &'static str {
        match *self {
            Request::Handshake => "Start",
            Request::FirmwareType => "H",
            Request::FirmwareVersion(VersionForm::Short) => "V",
            Request::FirmwareVersion(VersionForm::WithZero) => "V\\0",
            Request::SerialNumber => "X",
            Request::DeviceId => "IR",
            Request::MaxCurrent => "CrMA",
            Request::GetCurrentLimit(CurrentLimit::Upper) => "CrUA",
            Request::GetCurrentLimit(CurrentLimit::Lower) => "CrLA",
            Request::SetCurrent(_) => "Aw",
            Request::GetCurrent => "Ar",
            Request::SetMode(OperatingMode::Current) => "MwDA",
            Request::SetMode(OperatingMode::Sinusoidal) => "MwSA",
            Request::SetMode(OperatingMode::Triangular) => "MwTA",
            Request::SetMode(OperatingMode::Rectangular) => "MwQA",
            Request::SetMode(OperatingMode::FocalPower) => "MwCA",
            Request::SetMode(OperatingMode::Analog) => "MwAA",
            Request::GetMode => "MMA",
            Request::SetFocalPower(_) => "PwDA",
            Request::GetFocalPower => "PrDA",
            Request::SetTemperatureLimits { .. } => "PwTA",
            Request::LensTemperature => "TCA",
        }
    }
}

/// A request parse error (frame kinds named by command mnemonic).
pub type RequestParseError = ParseError<&'static str>;

/// Device-side parser: fed the bytes the host sends, yields [`Request`]s.
///
/// Split-invariant: the sequence of results depends only on the bytes fed, not on how they were
/// cut into [`feed`](Self::feed) calls. Call [`poll`](Self::poll) until it returns `None` after
/// each feed. Unknown commands and broken frames cost one byte each and the scan resumes at the
/// next byte. The zero padding of `PrDA`, `CrMA`, `IR` … is not checked (the device ignores it).
#[derive(Debug, Default, Clone)]
pub struct RequestParser {
    queue: ByteQueue,
}

impl RequestParser {
    /// An empty parser.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends received bytes.
    pub fn feed(&mut self, bytes: &[u8]) {
        self.queue.feed(bytes);
    }

    /// The next request (or parse error) from the bytes fed so far, or `None` if more are needed.
    pub fn poll(&mut self) -> Option<Result<Request, RequestParseError>> {
        self.queue.poll(scan_request)
    }

    /// Feeds one byte and returns the next result (then [`poll`](Self::poll) for any more).
    pub fn push(&mut self, byte: u8) -> Option<Result<Request, RequestParseError>> {
        self.feed(&[byte]);
        self.poll()
    }

    /// Bytes held back waiting for the rest of a frame.
    pub fn pending(&self) -> &[u8] {
        self.queue.pending()
    }

    /// Forgets pending bytes.
    pub fn clear(&mut self) {
        self.queue.clear();
    }
}

/// Parses every request in `bytes` (convenience for tests and tools).
pub fn parse_requests(bytes: &[u8]) -> Vec<Result<Request, RequestParseError>> {
    let mut p = RequestParser::new();
    p.feed(bytes);
    std::iter::from_fn(|| p.poll()).collect()
}

/// The shape of a request, known from its first 1–4 bytes.
enum Shape {
    Need,
    Bad { at: usize, byte: u8 },
    Unknown,
    Fixed { len: usize, mnemonic: &'static str, decode: fn(&[u8]) -> Request },
}

fn request_shape(b: &[u8]) -> Shape {
    macro_rules! need {
        ($at:expr, $allowed:expr) => {
            match byte_in(b, $at, $allowed) {
                None => return Shape::Need,
                Some(Err(byte)) => return Shape::Bad { at: $at, byte },
                Some(Ok(x)) => x,
            }
        };
    }
    fn fixed(len: usize, mnemonic: &'static str, decode: fn(&[u8]) -> Request) -> Shape {
        Shape::Fixed { len, mnemonic, decode }
    }
    match b.first().copied() {
        None => Shape::Need,
        Some(b'H') => fixed(3, "H", |_| Request::FirmwareType),
        Some(b'X') => fixed(3, "X", |_| Request::SerialNumber),
        Some(b'I') => {
            need!(1, b"R");
            fixed(12, "IR", |_| Request::DeviceId)
        }
        Some(b'C') => {
            need!(1, b"r");
            let which = need!(2, b"MUL");
            need!(3, b"A");
            match which {
                b'M' => fixed(8, "CrMA", |_| Request::MaxCurrent),
                b'U' => fixed(8, "CrUA", |_| Request::GetCurrentLimit(CurrentLimit::Upper)),
                _ => fixed(8, "CrLA", |_| Request::GetCurrentLimit(CurrentLimit::Lower)),
            }
        }
        Some(b'A') => match need!(1, b"wr") {
            b'w' => fixed(6, "Aw", |b| Request::SetCurrent(be_i16(b, 2))),
            _ => fixed(6, "Ar", |_| Request::GetCurrent),
        },
        Some(b'M') => match need!(1, b"wM") {
            b'w' => {
                let letter = need!(2, b"DSTQCA");
                need!(3, b"A");
                let mnemonic =
                    OperatingMode::from_letter(letter).map_or("Mw?A", |m| Request::SetMode(m).mnemonic());
                fixed(6, mnemonic, |b| {
                    Request::SetMode(
                        b.get(2)
                            .copied()
                            .and_then(OperatingMode::from_letter)
                            .unwrap_or(OperatingMode::Current),
                    )
                })
            }
            _ => {
                need!(2, b"A");
                fixed(5, "MMA", |_| Request::GetMode)
            }
        },
        Some(b'P') => match need!(1, b"wr") {
            b'w' => match need!(2, b"DT") {
                b'D' => {
                    need!(3, b"A");
                    fixed(10, "PwDA", |b| Request::SetFocalPower(be_i16(b, 4)))
                }
                _ => {
                    need!(3, b"A");
                    fixed(10, "PwTA", |b| Request::SetTemperatureLimits {
                        max: be_i16(b, 4),
                        min: be_i16(b, 6),
                    })
                }
            },
            _ => {
                need!(2, b"D");
                need!(3, b"A");
                fixed(10, "PrDA", |_| Request::GetFocalPower)
            }
        },
        Some(b'T') => {
            need!(1, b"C");
            need!(2, b"A");
            fixed(5, "TCA", |_| Request::LensTemperature)
        }
        Some(_) => Shape::Unknown,
    }
}

fn scan_request(b: &[u8]) -> Scan<Request, RequestParseError> {
    let Some(&lead) = b.first() else { return Scan::Incomplete };
    match lead {
        b'S' => scan_literal(b, b"Start", Request::Handshake),
        // `V` + CRC or `V 0x00` + CRC: the short form is recognised by its CRC at 3 bytes.
        b'V' => {
            if b.len() < 3 {
                return Scan::Incomplete;
            }
            if crc16(&b[..3]) == 0 {
                return Scan::Done { value: Request::FirmwareVersion(VersionForm::Short), len: 3 };
            }
            if b[1] != 0 {
                return crc_error(b, 3, "V");
            }
            if b.len() < 4 {
                return Scan::Incomplete;
            }
            if crc16(&b[..4]) == 0 {
                Scan::Done { value: Request::FirmwareVersion(VersionForm::WithZero), len: 4 }
            } else {
                crc_error(b, 4, "V\\0")
            }
        }
        _ => match request_shape(b) {
            Shape::Need => Scan::Incomplete,
            Shape::Unknown => Scan::Invalid(ParseError::UnknownLead { byte: lead }),
            Shape::Bad { at, byte } => {
                Scan::Invalid(ParseError::UnexpectedByte { lead: char::from(lead), at, byte })
            }
            Shape::Fixed { len, mnemonic, decode } => {
                if b.len() < len {
                    Scan::Incomplete
                } else if crc16(&b[..len]) != 0 {
                    crc_error(b, len, mnemonic)
                } else {
                    Scan::Done { value: decode(&b[..len]), len }
                }
            }
        },
    }
}

fn scan_literal<E>(b: &[u8], literal: &[u8], value: Request) -> Scan<Request, ParseError<E>>
where
    E: std::fmt::Debug + std::fmt::Display,
{
    for (i, (&got, &want)) in b.iter().zip(literal).enumerate() {
        if got != want {
            return Scan::Invalid(ParseError::UnexpectedByte {
                lead: char::from(literal[0]),
                at: i,
                byte: got,
            });
        }
    }
    if b.len() < literal.len() { Scan::Incomplete } else { Scan::Done { value, len: literal.len() } }
}

fn crc_error<T>(b: &[u8], len: usize, mnemonic: &'static str) -> Scan<T, RequestParseError> {
    let payload = &b[..len - 2];
    let received = u16::from_le_bytes([b[len - 2], b[len - 1]]);
    Scan::Invalid(ParseError::Crc { kind: mnemonic, received, computed: crc16(payload) })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mode_letters_and_codes_are_bijective() {
        for m in OperatingMode::ALL {
            assert_eq!(OperatingMode::from_letter(m.letter()), Some(m));
            assert_eq!(OperatingMode::from_code(m.code()), Some(m));
        }
        assert_eq!(OperatingMode::from_code(7), None);
        assert_eq!(OperatingMode::from_letter(b'X'), None);
    }

    #[test]
    fn short_version_request_is_not_mistaken_for_the_long_one() {
        // The short form's CRC must not start with 0x00, or the two would be ambiguous at byte 2.
        let short = Request::FirmwareVersion(VersionForm::Short).encode();
        assert_ne!(short[1], 0);
        assert_eq!(parse_requests(&short), vec![Ok(Request::FirmwareVersion(VersionForm::Short))]);
        let long = Request::FirmwareVersion(VersionForm::WithZero).encode();
        assert_eq!(parse_requests(&long), vec![Ok(Request::FirmwareVersion(VersionForm::WithZero))]);
    }

    #[test]
    fn bad_crc_is_reported_with_the_command() {
        let mut frame = Request::GetFocalPower.encode().to_vec();
        let last = frame.len() - 1;
        frame[last] ^= 0x40;
        let out = parse_requests(&frame);
        assert!(matches!(out[0], Err(ParseError::Crc { kind: "PrDA", .. })), "{out:?}");
    }
}
