//! LD4 → host replies: their encoding (used by the simulated device) and the byte-fed reply
//! parser the driver reads them with.
//!
//! A reply is `payload ‖ CRC lo ‖ CRC hi ‖ \r\n`, the CRC over the payload (hardware.md §1.3).
//! Payload bytes and CRC bytes may themselves be `\r` or `\n`, so replies cannot be split at
//! CR LF. Instead the reply set is a prefix code: the first one to three letters of a reply
//! say which reply it is and hence how long it is, and the parser needs no hint about what was
//! asked. The exceptions are the handshake's `Ready\r\n` and the old firmware's `N\r\n` (literal
//! text, no CRC) and the newer firmware's error reply `E…`, whose layout is not confirmed
//! (§1.6, `[?]`): it is taken as `E`, up to [`MAX_ERROR_CODE_LEN`] code bytes, CRC, CR LF, and ends
//! at the first CR LF that follows a valid CRC.

use crate::crc::crc16;
use crate::error::ParseError;
use crate::frame::{ByteQueue, Frame, Scan, array, be_i16, be_u16, byte_in};
use crate::request::{CurrentLimit, OperatingMode};
use crate::status::Status;

/// Longest code of an `E…` error reply that the parser accepts.
pub const MAX_ERROR_CODE_LEN: usize = 7;

/// Longest `E…` error reply: `E`, code, CRC (2), CR LF (2).
pub const MAX_ERROR_FRAME_LEN: usize = 1 + MAX_ERROR_CODE_LEN + 4;

/// Firmware version from the `V` reply (`V major minor build:u16 revision:u16`; the layout is
/// one source's, `[?]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FirmwareVersion {
    /// major
    pub major: u8,
    /// minor
    pub minor: u8,
    /// build
    pub build: u16,
    /// revision
    pub revision: u16,
}

impl std::fmt::Display for FirmwareVersion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{}.{}.{}", self.major, self.minor, self.build, self.revision)
    }
}

/// The status byte and guaranteed focal-power range carried by the `MwCA` and `PwTA` replies
/// (raw focal-power values in the firmware type's encoding, maximum first on the wire).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct RangeReport {
    /// status byte
    pub status: Status,
    /// upper end of the guaranteed focal-power range (raw)
    pub max: i16,
    /// lower end of the guaranteed focal-power range (raw)
    pub min: i16,
}

/// The code bytes of an `E…` error reply (0 to [`MAX_ERROR_CODE_LEN`] bytes; meaning not
/// documented publicly, so kept as bytes).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct ErrorCode {
    bytes: [u8; MAX_ERROR_CODE_LEN],
    len: u8,
}

impl ErrorCode {
    /// An error code from bytes; `None` if longer than [`MAX_ERROR_CODE_LEN`].
    pub fn new(code: &[u8]) -> Option<Self> {
        if code.len() > MAX_ERROR_CODE_LEN {
            return None;
        }
        let mut bytes = [0; MAX_ERROR_CODE_LEN];
        bytes[..code.len()].copy_from_slice(code);
        Some(Self { bytes, len: code.len() as u8 })
    }

    /// The code bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes[..usize::from(self.len)]
    }
}

impl std::fmt::Debug for ErrorCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ErrorCode({:02X?})", self.as_bytes())
    }
}

impl std::fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.as_bytes().escape_ascii())
    }
}

/// One device → host reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Reply {
    /// `Ready\r\n`: the handshake answer.
    Ready,
    /// `H t`: firmware type letter.
    FirmwareType(u8),
    /// `V …`: firmware version.
    FirmwareVersion(FirmwareVersion),
    /// `X` + 8 ASCII: lens serial number.
    SerialNumber([u8; 8]),
    /// `IR` + 8 ASCII: driver ID.
    DeviceId([u8; 8]),
    /// `CMA v`: maximum output current, hundredths of a mA.
    MaxCurrent(i16),
    /// `CUA x` / `CLA x`: a software current limit (current code).
    CurrentLimit {
        /// which limit
        limit: CurrentLimit,
        /// current code
        raw: i16,
    },
    /// `A x`: current code.
    Current(i16),
    /// `M<m>A`: mode set (every mode but focal power).
    ModeSet(OperatingMode),
    /// `MCA status max min`: focal-power mode set, with the guaranteed range.
    FocalPowerMode(RangeReport),
    /// `MMA code`: the active mode (1 current … 5 focal power, 6 analog, 7 position-controlled).
    ActiveMode(u8),
    /// `PD fp`: focal power (raw).
    FocalPower(i16),
    /// `PT status max min`: temperature limits set, with the guaranteed range.
    TemperatureLimits(RangeReport),
    /// `TCA t`: lens temperature, °C × 16.
    LensTemperature(i16),
    /// `N\r\n`: CRC error (old firmware).
    LegacyCrcError,
    /// `E…`: error (newer firmware).
    DeviceError(ErrorCode),
}

/// Which reply a frame is, without its values (what a request expects back).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ReplyKind {
    /// `Ready`
    Ready,
    /// `H`
    FirmwareType,
    /// `V`
    FirmwareVersion,
    /// `X`
    SerialNumber,
    /// `IR`
    DeviceId,
    /// `CMA`
    MaxCurrent,
    /// `CUA` / `CLA`
    CurrentLimit(CurrentLimit),
    /// `A`
    Current,
    /// `M<m>A` (`MCA` for focal-power mode)
    ModeSet(OperatingMode),
    /// `MMA`
    ActiveMode,
    /// `PD`
    FocalPower,
    /// `PT`
    TemperatureLimits,
    /// `TCA`
    LensTemperature,
    /// `N`
    LegacyCrcError,
    /// `E`
    DeviceError,
}

impl std::fmt::Display for ReplyKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let name = match self {
            ReplyKind::Ready => "Ready",
            ReplyKind::FirmwareType => "H (firmware type)",
            ReplyKind::FirmwareVersion => "V (firmware version)",
            ReplyKind::SerialNumber => "X (serial number)",
            ReplyKind::DeviceId => "IR (device ID)",
            ReplyKind::MaxCurrent => "CMA (max current)",
            ReplyKind::CurrentLimit(CurrentLimit::Upper) => "CUA (upper current limit)",
            ReplyKind::CurrentLimit(CurrentLimit::Lower) => "CLA (lower current limit)",
            ReplyKind::Current => "A (current)",
            ReplyKind::ModeSet(OperatingMode::FocalPower) => "MCA (focal-power mode)",
            ReplyKind::ModeSet(_) => "M?A (mode set)",
            ReplyKind::ActiveMode => "MMA (active mode)",
            ReplyKind::FocalPower => "PD (focal power)",
            ReplyKind::TemperatureLimits => "PT (temperature limits)",
            ReplyKind::LensTemperature => "TCA (lens temperature)",
            ReplyKind::LegacyCrcError => "N (CRC error)",
            ReplyKind::DeviceError => "E (error)",
        };
        f.write_str(name)
    }
}

impl Reply {
    /// This reply's kind.
    pub fn kind(&self) -> ReplyKind {
        match *self {
            Reply::Ready => ReplyKind::Ready,
            Reply::FirmwareType(_) => ReplyKind::FirmwareType,
            Reply::FirmwareVersion(_) => ReplyKind::FirmwareVersion,
            Reply::SerialNumber(_) => ReplyKind::SerialNumber,
            Reply::DeviceId(_) => ReplyKind::DeviceId,
            Reply::MaxCurrent(_) => ReplyKind::MaxCurrent,
            Reply::CurrentLimit { limit, .. } => ReplyKind::CurrentLimit(limit),
            Reply::Current(_) => ReplyKind::Current,
            Reply::ModeSet(mode) => ReplyKind::ModeSet(mode),
            Reply::FocalPowerMode(_) => ReplyKind::ModeSet(OperatingMode::FocalPower),
            Reply::ActiveMode(_) => ReplyKind::ActiveMode,
            Reply::FocalPower(_) => ReplyKind::FocalPower,
            Reply::TemperatureLimits(_) => ReplyKind::TemperatureLimits,
            Reply::LensTemperature(_) => ReplyKind::LensTemperature,
            Reply::LegacyCrcError => ReplyKind::LegacyCrcError,
            Reply::DeviceError(_) => ReplyKind::DeviceError,
        }
    }

    /// Whether this is one of the device's error replies.
    pub fn is_error(&self) -> bool {
        matches!(self, Reply::LegacyCrcError | Reply::DeviceError(_))
    }

    /// The frame as the device sends it.
    ///
    /// `ModeSet(OperatingMode::FocalPower)` has no frame of its own (the device answers `MwCA`
    /// with [`Reply::FocalPowerMode`]); it is encoded as that reply with status 0 and an empty
    /// range, so that every value encodes to *something* the parser accepts.
    pub fn encode(&self) -> Frame {
        let mut f = Frame::new();
        match *self {
            Reply::Ready => {
                f.extend(b"Ready\r\n");
                return f;
            }
            Reply::LegacyCrcError => {
                f.extend(b"N\r\n");
                return f;
            }
            Reply::FirmwareType(t) => f.extend(&[b'H', t]),
            Reply::FirmwareVersion(v) => {
                f.extend(&[b'V', v.major, v.minor]);
                f.extend(&v.build.to_be_bytes());
                f.extend(&v.revision.to_be_bytes());
            }
            Reply::SerialNumber(s) => {
                f.extend(b"X");
                f.extend(&s);
            }
            Reply::DeviceId(id) => {
                f.extend(b"IR");
                f.extend(&id);
            }
            Reply::MaxCurrent(v) => {
                f.extend(b"CMA");
                f.extend(&v.to_be_bytes());
            }
            Reply::CurrentLimit { limit, raw } => {
                f.extend(&[b'C', if limit == CurrentLimit::Upper { b'U' } else { b'L' }, b'A']);
                f.extend(&raw.to_be_bytes());
            }
            Reply::Current(x) => {
                f.extend(b"A");
                f.extend(&x.to_be_bytes());
            }
            Reply::ModeSet(OperatingMode::FocalPower) => {
                return Reply::FocalPowerMode(RangeReport { status: Status(0), max: 0, min: 0 }).encode();
            }
            Reply::ModeSet(mode) => f.extend(&[b'M', mode.letter(), b'A']),
            Reply::FocalPowerMode(r) => {
                f.extend(&[b'M', b'C', b'A', r.status.0]);
                f.extend(&r.max.to_be_bytes());
                f.extend(&r.min.to_be_bytes());
            }
            Reply::ActiveMode(code) => f.extend(&[b'M', b'M', b'A', code]),
            Reply::FocalPower(fp) => {
                f.extend(b"PD");
                f.extend(&fp.to_be_bytes());
            }
            Reply::TemperatureLimits(r) => {
                f.extend(&[b'P', b'T', r.status.0]);
                f.extend(&r.max.to_be_bytes());
                f.extend(&r.min.to_be_bytes());
            }
            Reply::LensTemperature(t) => {
                f.extend(b"TCA");
                f.extend(&t.to_be_bytes());
            }
            Reply::DeviceError(code) => {
                f.extend(b"E");
                f.extend(code.as_bytes());
            }
        }
        f.push_crc();
        f.extend(b"\r\n");
        f
    }
}

/// A reply parse error (frame kinds named by [`ReplyKind`]).
pub type ReplyParseError = ParseError<ReplyKind>;

/// Host-side parser: fed the bytes the device sends, yields [`Reply`]s.
///
/// Split-invariant: the results depend only on the bytes fed, not on how they were cut into
/// [`feed`](Self::feed) / [`push`](Self::push) calls; call [`poll`](Self::poll) until it returns
/// `None` after each feed. Garbage and broken frames are reported as errors of one byte each and
/// the scan resumes at the next byte, so a good reply after garbage is still found. At most
/// [`crate::MAX_FRAME_LEN`] bytes are held back waiting for the rest of a frame.
#[derive(Debug, Default, Clone)]
pub struct ReplyParser {
    queue: ByteQueue,
    /// Set by [`end_of_input`](Self::end_of_input) until the next feed.
    input_ended: bool,
}

impl ReplyParser {
    /// An empty parser.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends received bytes.
    pub fn feed(&mut self, bytes: &[u8]) {
        if !bytes.is_empty() {
            self.input_ended = false;
        }
        self.queue.feed(bytes);
    }

    /// The next reply (or parse error) from the bytes fed so far, or `None` if more are needed.
    pub fn poll(&mut self) -> Option<Result<Reply, ReplyParseError>> {
        let input_ended = self.input_ended;
        self.queue.poll(|b| {
            match scan_reply(b) {
                // A frame still unfinished when the line went quiet is broken: give it up, so that
                // a reply held behind a stray lead byte (which looked like the start of a longer
                // frame) comes out.
                Scan::Incomplete if input_ended => Scan::Invalid(ParseError::Truncated {
                    lead: b.first().map_or('?', |&c| char::from(c)),
                    len: b.len(),
                }),
                other => other,
            }
        })
    }

    /// Feeds one byte and returns the next result (then [`poll`](Self::poll) for any more).
    pub fn push(&mut self, byte: u8) -> Option<Result<Reply, ReplyParseError>> {
        self.feed(&[byte]);
        self.poll()
    }

    /// Tells the parser that the line has gone quiet (no byte for longer than any gap inside a
    /// reply). A frame that has not ended is then broken: the next [`poll`](Self::poll)s report it
    /// as [`ParseError::Truncated`] and rescan the bytes behind its first byte, so that a reply
    /// held back by a stray lead byte (one that looked like the start of a longer frame) comes
    /// out. The next [`feed`](Self::feed) of bytes ends this state.
    pub fn end_of_input(&mut self) {
        self.input_ended = true;
    }

    /// Bytes held back waiting for the rest of a frame.
    pub fn pending(&self) -> &[u8] {
        self.queue.pending()
    }

    /// Forgets pending bytes.
    pub fn clear(&mut self) {
        self.queue.clear();
        self.input_ended = false;
    }
}

/// Parses every reply in `bytes` as one complete burst (convenience for tests and tools): ends
/// with [`ReplyParser::end_of_input`], so a trailing unfinished frame is reported as truncated.
pub fn parse_replies(bytes: &[u8]) -> Vec<Result<Reply, ReplyParseError>> {
    let mut p = ReplyParser::new();
    p.feed(bytes);
    let mut out: Vec<_> = std::iter::from_fn(|| p.poll()).collect();
    p.end_of_input();
    out.extend(std::iter::from_fn(|| p.poll()));
    out
}

/// Kind and total length (CRC and CR LF included) of a fixed-length reply, from its first
/// one to three bytes.
enum Shape {
    Need,
    Bad { at: usize, byte: u8 },
    Unknown,
    Fixed { kind: ReplyKind, len: usize },
}

fn reply_shape(b: &[u8]) -> Shape {
    macro_rules! need {
        ($at:expr, $allowed:expr) => {
            match byte_in(b, $at, $allowed) {
                None => return Shape::Need,
                Some(Err(byte)) => return Shape::Bad { at: $at, byte },
                Some(Ok(x)) => x,
            }
        };
    }
    let fixed = |kind, payload: usize| Shape::Fixed { kind, len: payload + 4 };
    match b.first().copied() {
        None => Shape::Need,
        Some(b'H') => fixed(ReplyKind::FirmwareType, 2),
        Some(b'V') => fixed(ReplyKind::FirmwareVersion, 7),
        Some(b'X') => fixed(ReplyKind::SerialNumber, 9),
        Some(b'A') => fixed(ReplyKind::Current, 3),
        Some(b'I') => {
            need!(1, b"R");
            fixed(ReplyKind::DeviceId, 10)
        }
        Some(b'C') => {
            let which = need!(1, b"MUL");
            need!(2, b"A");
            let kind = match which {
                b'M' => ReplyKind::MaxCurrent,
                b'U' => ReplyKind::CurrentLimit(CurrentLimit::Upper),
                _ => ReplyKind::CurrentLimit(CurrentLimit::Lower),
            };
            fixed(kind, 5)
        }
        Some(b'M') => {
            let second = need!(1, b"MCDSTQA");
            need!(2, b"A");
            match second {
                b'M' => fixed(ReplyKind::ActiveMode, 4),
                b'C' => fixed(ReplyKind::ModeSet(OperatingMode::FocalPower), 8),
                letter => match OperatingMode::from_letter(letter) {
                    Some(mode) => fixed(ReplyKind::ModeSet(mode), 3),
                    None => Shape::Bad { at: 1, byte: letter },
                },
            }
        }
        Some(b'P') => match need!(1, b"DT") {
            b'D' => fixed(ReplyKind::FocalPower, 4),
            _ => fixed(ReplyKind::TemperatureLimits, 7),
        },
        Some(b'T') => {
            need!(1, b"C");
            need!(2, b"A");
            fixed(ReplyKind::LensTemperature, 5)
        }
        Some(_) => Shape::Unknown,
    }
}

fn scan_reply(b: &[u8]) -> Scan<Reply, ReplyParseError> {
    let Some(&lead) = b.first() else { return Scan::Incomplete };
    match lead {
        b'R' => scan_literal(b, b"Ready\r\n", Reply::Ready),
        b'N' => scan_literal(b, b"N\r\n", Reply::LegacyCrcError),
        b'E' => scan_error_reply(b),
        _ => match reply_shape(b) {
            Shape::Need => Scan::Incomplete,
            Shape::Unknown => Scan::Invalid(ParseError::UnknownLead { byte: lead }),
            Shape::Bad { at, byte } => {
                Scan::Invalid(ParseError::UnexpectedByte { lead: char::from(lead), at, byte })
            }
            Shape::Fixed { kind, len } => {
                if b.len() < len {
                    return Scan::Incomplete;
                }
                let frame = &b[..len];
                let got = [frame[len - 2], frame[len - 1]];
                if got != *b"\r\n" {
                    return Scan::Invalid(ParseError::BadTerminator { kind, got });
                }
                let payload = &frame[..len - 4];
                let received = u16::from_le_bytes([frame[len - 4], frame[len - 3]]);
                let computed = crc16(payload);
                if received != computed {
                    return Scan::Invalid(ParseError::Crc { kind, received, computed });
                }
                Scan::Done { value: decode_fixed(kind, payload), len }
            }
        },
    }
}

/// The reply of `kind` from its payload (its length was checked by the scanner).
fn decode_fixed(kind: ReplyKind, p: &[u8]) -> Reply {
    let range = |status_at: usize| RangeReport {
        status: Status(p.get(status_at).copied().unwrap_or(0)),
        max: be_i16(p, status_at + 1),
        min: be_i16(p, status_at + 3),
    };
    match kind {
        ReplyKind::FirmwareType => Reply::FirmwareType(p.get(1).copied().unwrap_or(0)),
        ReplyKind::FirmwareVersion => Reply::FirmwareVersion(FirmwareVersion {
            major: p.get(1).copied().unwrap_or(0),
            minor: p.get(2).copied().unwrap_or(0),
            build: be_u16(p, 3),
            revision: be_u16(p, 5),
        }),
        ReplyKind::SerialNumber => Reply::SerialNumber(array(p, 1)),
        ReplyKind::DeviceId => Reply::DeviceId(array(p, 2)),
        ReplyKind::MaxCurrent => Reply::MaxCurrent(be_i16(p, 3)),
        ReplyKind::CurrentLimit(limit) => Reply::CurrentLimit { limit, raw: be_i16(p, 3) },
        ReplyKind::Current => Reply::Current(be_i16(p, 1)),
        ReplyKind::ModeSet(OperatingMode::FocalPower) => Reply::FocalPowerMode(range(3)),
        ReplyKind::ModeSet(mode) => Reply::ModeSet(mode),
        ReplyKind::ActiveMode => Reply::ActiveMode(p.get(3).copied().unwrap_or(0)),
        ReplyKind::FocalPower => Reply::FocalPower(be_i16(p, 2)),
        ReplyKind::TemperatureLimits => Reply::TemperatureLimits(range(2)),
        ReplyKind::LensTemperature => Reply::LensTemperature(be_i16(p, 3)),
        // Not fixed-length frames; never produced by `reply_shape`.
        ReplyKind::Ready => Reply::Ready,
        ReplyKind::LegacyCrcError => Reply::LegacyCrcError,
        ReplyKind::DeviceError => Reply::DeviceError(ErrorCode { bytes: [0; MAX_ERROR_CODE_LEN], len: 0 }),
    }
}

/// `E`, code bytes, CRC, CR LF: ends at the first CR LF preceded by a valid CRC.
fn scan_error_reply(b: &[u8]) -> Scan<Reply, ReplyParseError> {
    let shortest = 5; // `E` + CRC + CR LF
    for n in shortest..=b.len().min(MAX_ERROR_FRAME_LEN) {
        if b[n - 2..n] == *b"\r\n"
            && crc16(&b[..n - 2]) == 0
            && let Some(code) = ErrorCode::new(&b[1..n - 4])
        {
            return Scan::Done { value: Reply::DeviceError(code), len: n };
        }
    }
    if b.len() >= MAX_ERROR_FRAME_LEN {
        Scan::Invalid(ParseError::Unterminated { kind: ReplyKind::DeviceError, len: MAX_ERROR_FRAME_LEN })
    } else {
        Scan::Incomplete
    }
}

fn scan_literal(b: &[u8], literal: &[u8], value: Reply) -> Scan<Reply, ReplyParseError> {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_good_reply_after_garbage_is_found() {
        let mut bytes = vec![0xFF, b'A', 0x00, b'Q'];
        bytes.extend_from_slice(&Reply::FocalPower(300).encode());
        let out = parse_replies(&bytes);
        assert_eq!(out.last(), Some(&Ok(Reply::FocalPower(300))), "{out:?}");
        assert!(out[..out.len() - 1].iter().all(Result::is_err));
    }

    #[test]
    fn a_reply_behind_a_stray_lead_byte_comes_out_at_end_of_input() {
        // `X` starts a 13-byte serial-number reply; the 7-byte current reply behind it is held
        // back until the line goes quiet.
        let mut bytes = vec![b'X'];
        bytes.extend_from_slice(&Reply::Current(0).encode());
        let mut p = ReplyParser::new();
        p.feed(&bytes);
        assert_eq!(p.poll(), None);
        p.end_of_input();
        assert_eq!(p.poll(), Some(Err(ParseError::Truncated { lead: 'X', len: 8 })));
        assert_eq!(p.poll(), Some(Ok(Reply::Current(0))));
        assert_eq!(p.poll(), None);
    }

    #[test]
    fn a_reply_behind_a_stray_e_comes_out_at_end_of_input() {
        let mut bytes = vec![b'E'];
        bytes.extend_from_slice(&Reply::Current(-12).encode());
        let mut p = ReplyParser::new();
        p.feed(&bytes);
        // The stray `E` is waiting for its end: nothing yet.
        assert_eq!(p.poll(), None);
        p.end_of_input();
        assert_eq!(p.poll(), Some(Err(ParseError::Truncated { lead: 'E', len: 8 })));
        assert_eq!(p.poll(), Some(Ok(Reply::Current(-12))));
        assert_eq!(p.poll(), None);
    }
}
