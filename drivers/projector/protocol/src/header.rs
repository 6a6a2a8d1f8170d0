//! The 4-byte message header: flags, sequence, length (hardware.md §2.2).

/// Header bytes: flags, sequence, length (u16 LE).
pub const HEADER_LEN: usize = 4;

/// Where a message goes (flags bits 2:0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Destination {
    /// 0: projector control (every command Coax uses).
    ProjectorControl,
    /// 1: RFC.
    Rfc,
    /// 7: debug.
    Debug,
}

impl Destination {
    /// The 3-bit code.
    pub fn code(self) -> u8 {
        match self {
            Destination::ProjectorControl => 0,
            Destination::Rfc => 1,
            Destination::Debug => 7,
        }
    }

    /// From the 3-bit code (`None` for the codes no source names).
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            0 => Some(Destination::ProjectorControl),
            1 => Some(Destination::Rfc),
            7 => Some(Destination::Debug),
            _ => None,
        }
    }
}

/// The flags byte: bit 7 read (1) / write (0), bit 6 reply wanted, bit 5 NACK (set by the
/// device on failure), bits 4:3 reserved (0), bits 2:0 destination.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Flags {
    /// a read (else a write)
    pub read: bool,
    /// the host wants a reply (reads) or an ACK (writes)
    pub reply: bool,
    /// the device refused the command
    pub nack: bool,
    /// destination
    pub destination: Destination,
}

impl Flags {
    const READ: u8 = 0x80;
    const REPLY: u8 = 0x40;
    const NACK: u8 = 0x20;
    const RESERVED: u8 = 0x18;

    /// Flags of a host read (`0xC0`).
    pub fn host_read() -> Self {
        Self { read: true, reply: true, nack: false, destination: Destination::ProjectorControl }
    }

    /// Flags of a host write asking for an ACK (`0x40`).
    pub fn host_write() -> Self {
        Self { read: false, reply: true, nack: false, destination: Destination::ProjectorControl }
    }

    /// The byte.
    pub fn to_byte(self) -> u8 {
        (if self.read { Self::READ } else { 0 })
            | (if self.reply { Self::REPLY } else { 0 })
            | (if self.nack { Self::NACK } else { 0 })
            | self.destination.code()
    }

    /// From the byte: `None` if a reserved bit is set or the destination is unknown (so a stray
    /// byte is unlikely to pass for a header).
    pub fn from_byte(b: u8) -> Option<Self> {
        if b & Self::RESERVED != 0 {
            return None;
        }
        Some(Self {
            read: b & Self::READ != 0,
            reply: b & Self::REPLY != 0,
            nack: b & Self::NACK != 0,
            destination: Destination::from_code(b & 0x07)?,
        })
    }
}

/// What the start of a byte buffer holds.
#[derive(Debug)]
pub(crate) enum Scan {
    /// A valid prefix of a message: wait for more.
    Incomplete,
    /// A whole message: its header and data, and the bytes its reports take.
    Done { flags: Flags, sequence: u8, body: Vec<u8>, consumed: usize },
    /// The first byte cannot start a message.
    Invalid(crate::ParseError),
}

/// Reports a message of `len` bytes after the header takes: the first holds the header and up
/// to 60 bytes, every further report 64 raw bytes (TI's `DLPC350_SendMsg`).
pub(crate) fn reports_for(len: usize) -> usize {
    (HEADER_LEN + len).div_ceil(crate::REPORT_LEN).max(1)
}

/// Scans one message at the start of `buf`. The verdict depends only on the bytes, and is
/// reached by the end of the first report for an error, so splitting the input cannot change
/// the parse. `min_len` is the least length field allowed (2 for requests: the command word).
pub(crate) fn scan(buf: &[u8], min_len: usize) -> Scan {
    let Some(&flags_byte) = buf.first() else { return Scan::Incomplete };
    let Some(flags) = Flags::from_byte(flags_byte) else {
        return Scan::Invalid(crate::ParseError::BadFlags(flags_byte));
    };
    let (Some(&sequence), Some(&lo), Some(&hi)) = (buf.get(1), buf.get(2), buf.get(3)) else {
        return Scan::Incomplete;
    };
    let len = usize::from(u16::from_le_bytes([lo, hi]));
    let max = crate::MAX_MESSAGE_LEN - HEADER_LEN;
    if len > max {
        return Scan::Invalid(crate::ParseError::BadLength { len, max });
    }
    if len < min_len {
        return Scan::Invalid(crate::ParseError::ShortRequest(len));
    }
    let consumed = reports_for(len) * crate::REPORT_LEN;
    if buf.len() < consumed {
        return Scan::Incomplete;
    }
    let body = buf[HEADER_LEN..HEADER_LEN + len].to_vec();
    Scan::Done { flags, sequence, body, consumed }
}

/// Header, then `body`, cut into zero-padded reports.
pub(crate) fn into_reports(flags: Flags, sequence: u8, body: &[u8]) -> Vec<crate::Report> {
    let len = body.len() as u16;
    let mut msg = vec![flags.to_byte(), sequence];
    msg.extend_from_slice(&len.to_le_bytes());
    msg.extend_from_slice(body);
    msg.chunks(crate::REPORT_LEN)
        .map(|chunk| {
            let mut r = [0u8; crate::REPORT_LEN];
            r[..chunk.len()].copy_from_slice(chunk);
            r
        })
        .collect()
}

/// A scanned message: flags, sequence, the bytes after the header.
pub(crate) type Message = (Flags, u8, Vec<u8>);

/// Bytes received and not yet taken by a scan: a whole message is consumed with its padding,
/// an error consumes one byte.
#[derive(Debug, Default, Clone)]
pub(crate) struct ByteQueue {
    buf: Vec<u8>,
    start: usize,
}

impl ByteQueue {
    pub(crate) fn feed(&mut self, bytes: &[u8]) {
        if self.start > 0 && self.start >= self.buf.len() / 2 {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        self.buf.extend_from_slice(bytes);
    }

    pub(crate) fn pending(&self) -> &[u8] {
        &self.buf[self.start..]
    }

    pub(crate) fn consume(&mut self, n: usize) {
        self.start = (self.start + n).min(self.buf.len());
        if self.start == self.buf.len() {
            self.buf.clear();
            self.start = 0;
        }
    }

    pub(crate) fn clear(&mut self) {
        self.buf.clear();
        self.start = 0;
    }

    pub(crate) fn poll(&mut self, min_len: usize) -> Option<Result<Message, crate::ParseError>> {
        if self.pending().is_empty() {
            return None;
        }
        match scan(self.pending(), min_len) {
            Scan::Incomplete => None,
            Scan::Done { flags, sequence, body, consumed } => {
                self.consume(consumed);
                Some(Ok((flags, sequence, body)))
            }
            Scan::Invalid(e) => {
                self.consume(1);
                Some(Err(e))
            }
        }
    }

    /// The input is over (or quiet): a message still pending is cut off; its first byte is
    /// dropped so that anything behind it is scanned again.
    pub(crate) fn end_of_input(&mut self) -> Option<crate::ParseError> {
        let n = self.pending().len();
        if n == 0 {
            return None;
        }
        self.consume(1);
        Some(crate::ParseError::Truncated(n))
    }
}
