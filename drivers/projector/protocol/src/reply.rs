//! DLPC350 → host replies: their encoding (used by the simulated controller) and the byte-fed
//! [`ReplyParser`] the driver reads them with.
//!
//! A reply is `flags, sequence, length (u16 LE), data…` with the data straight after the
//! header (TI reads it at `text.data[0]`), in 64-byte reports like a request. A read fails when
//! the NACK bit is set or the length is 0; a write fails when its ACK has the NACK bit
//! (hardware.md §2.2). The parser reports the reply; [`Reply::read_data`] and
//! [`Reply::check_ack`] apply those rules.

use crate::error::ParseError;
use crate::header::{ByteQueue, Destination, Flags, into_reports};
use crate::{Command, Report};

/// One reply.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Reply {
    /// flags byte (read bit mirrors the request; NACK set on failure)
    pub flags: Flags,
    /// sequence byte
    pub sequence: u8,
    /// data after the header
    pub data: Vec<u8>,
}

/// Why a reply does not answer a request.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum Refusal {
    /// NACK bit set.
    #[error("the controller refused it (NACK)")]
    Nack,
    /// A read answered with no data.
    #[error("the controller answered with no data")]
    Empty,
    /// A read answered by a write ACK, or the other way round.
    #[error("a {} answered with a {} reply", if *.expected_read { "read" } else { "write" }, if *.expected_read { "write" } else { "read" })]
    Direction {
        /// whether a read was sent
        expected_read: bool,
    },
}

impl Reply {
    /// A read reply carrying `data`.
    pub fn data(sequence: u8, data: &[u8]) -> Self {
        Self { flags: Flags::host_read(), sequence, data: data.to_vec() }
    }

    /// A write ACK echoing the command word, as one source saw the controller do.
    pub fn ack(sequence: u8, command: Command) -> Self {
        Self { flags: Flags::host_write(), sequence, data: command.code().to_le_bytes().to_vec() }
    }

    /// A NACK for a read (`read`) or a write.
    pub fn nack(sequence: u8, read: bool) -> Self {
        Self {
            flags: Flags { read, reply: true, nack: true, destination: Destination::ProjectorControl },
            sequence,
            data: Vec::new(),
        }
    }

    /// The reports it is sent in.
    pub fn encode(&self) -> Vec<Report> {
        into_reports(self.flags, self.sequence, &self.data)
    }

    /// The reports as one byte string.
    pub fn encode_bytes(&self) -> Vec<u8> {
        self.encode().concat()
    }

    /// The data of a read reply: refused on NACK, on no data, or on a write ACK.
    pub fn read_data(&self) -> Result<&[u8], Refusal> {
        if self.flags.nack {
            return Err(Refusal::Nack);
        }
        if !self.flags.read {
            return Err(Refusal::Direction { expected_read: true });
        }
        if self.data.is_empty() {
            return Err(Refusal::Empty);
        }
        Ok(&self.data)
    }

    /// Whether a write ACK says the write was taken.
    pub fn check_ack(&self) -> Result<(), Refusal> {
        if self.flags.nack {
            return Err(Refusal::Nack);
        }
        if self.flags.read {
            return Err(Refusal::Direction { expected_read: false });
        }
        Ok(())
    }
}

/// The host-side parser: device bytes in (whole reports, pieces or single bytes), replies out.
#[derive(Debug, Default, Clone)]
pub struct ReplyParser {
    queue: ByteQueue,
}

impl ReplyParser {
    /// An empty parser.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds received bytes.
    pub fn feed(&mut self, bytes: &[u8]) {
        self.queue.feed(bytes);
    }

    /// Adds one byte and returns the next result if it completes one.
    pub fn push(&mut self, byte: u8) -> Option<Result<Reply, ParseError>> {
        self.feed(&[byte]);
        self.poll()
    }

    /// The next reply or error, if the bytes so far decide one.
    pub fn poll(&mut self) -> Option<Result<Reply, ParseError>> {
        self.queue.poll(0).map(|r| r.map(|(flags, sequence, data)| Reply { flags, sequence, data }))
    }

    /// The input is over (or has been quiet): a reply still pending is reported as cut off and
    /// its first byte dropped, so the bytes behind it are scanned again.
    pub fn end_of_input(&mut self) -> Option<ParseError> {
        self.queue.end_of_input()
    }

    /// Bytes held back.
    pub fn pending(&self) -> &[u8] {
        self.queue.pending()
    }

    /// Drops what is held back.
    pub fn clear(&mut self) {
        self.queue.clear();
    }
}

/// Every reply and error in `bytes`, as a parser fed them whole and then told the input ended.
pub fn parse_replies(bytes: &[u8]) -> Vec<Result<Reply, ParseError>> {
    let mut p = ReplyParser::new();
    p.feed(bytes);
    let mut out = Vec::new();
    loop {
        while let Some(e) = p.poll() {
            out.push(e);
        }
        match p.end_of_input() {
            Some(e) => out.push(Err(e)),
            None => return out,
        }
    }
}
