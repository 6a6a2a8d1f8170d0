//! Host → DLPC350 requests: the typed [`Request`], its encoding into 64-byte reports, and the
//! byte-fed [`RequestParser`] the simulated controller reads them with.
//!
//! A request message is `flags, sequence, length (u16 LE), CMD3, CMD2, data…` with length =
//! 2 + data bytes (hardware.md §2.2); it is cut into 64-byte reports, zero-padded, the later
//! reports carrying the raw continuation without a header.

use crate::error::{DecodeError, EncodeError, ParseError};
use crate::header::{ByteQueue, Flags, HEADER_LEN, into_reports};
use crate::value::Value;
use crate::{Command, MAX_MESSAGE_LEN, Report};

/// One request.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Request {
    /// Write a register.
    Set(Value),
    /// Write bytes to the open mailbox at its address (pattern LUT: 3 bytes per entry; image
    /// LUT: 1 byte per flash-image index).
    MailboxData(Vec<u8>),
    /// Start LUT validation (LUT_VALID write; poll its read until not busy).
    StartValidation,
    /// Software reset (TI sends it without asking for an ACK).
    SoftwareReset,
    /// Read a register.
    Get(Command),
}

impl Request {
    /// The command it carries.
    pub fn command(&self) -> Command {
        match self {
            Request::Set(v) => v.command(),
            Request::MailboxData(_) => Command::MailboxData,
            Request::StartValidation => Command::LutValid,
            Request::SoftwareReset => Command::SoftwareReset,
            Request::Get(c) => *c,
        }
    }

    /// Whether it reads.
    pub fn is_read(&self) -> bool {
        matches!(self, Request::Get(_))
    }

    /// Whether the device answers it (an ACK for writes, data for reads).
    pub fn expects_reply(&self) -> bool {
        !matches!(self, Request::SoftwareReset)
    }

    /// The flags byte it is sent with.
    pub fn flags(&self) -> Flags {
        match self {
            Request::Get(_) => Flags::host_read(),
            Request::SoftwareReset => Flags { reply: false, ..Flags::host_write() },
            _ => Flags::host_write(),
        }
    }

    /// The data bytes after the command word.
    pub fn data(&self) -> Result<Vec<u8>, EncodeError> {
        match self {
            Request::Set(v) => {
                if !v.settable() {
                    return Err(EncodeError::ReadOnly(v.command()));
                }
                v.to_bytes()
            }
            Request::MailboxData(d) => Ok(d.clone()),
            Request::StartValidation => Ok(vec![0]),
            Request::SoftwareReset => Ok(Vec::new()),
            Request::Get(c) => {
                if !c.readable() {
                    return Err(EncodeError::NotReadable(*c));
                }
                Ok(Vec::new())
            }
        }
    }

    /// The reports to send. `sequence` goes into byte 1 (TI counts writes and sends 0 with
    /// reads; either is accepted by the controller).
    pub fn encode(&self, sequence: u8) -> Result<Vec<Report>, EncodeError> {
        let data = self.data()?;
        let max = MAX_MESSAGE_LEN - HEADER_LEN - 2;
        if data.len() > max {
            return Err(EncodeError::TooLong { what: "request data", len: data.len(), max });
        }
        let [cmd3, cmd2] = self.command().code().to_le_bytes();
        let mut body = Vec::with_capacity(2 + data.len());
        body.extend_from_slice(&[cmd3, cmd2]);
        body.extend_from_slice(&data);
        Ok(into_reports(self.flags(), sequence, &body))
    }

    /// The request a received frame carries.
    pub fn decode(frame: &RequestFrame) -> Result<Request, DecodeError> {
        let command = Command::from_code(frame.command).ok_or(DecodeError::UnknownCommand(frame.command))?;
        if frame.flags.read {
            if !command.readable() {
                return Err(DecodeError::Direction { command, read: true });
            }
            return Ok(Request::Get(command));
        }
        match command {
            Command::MailboxData => Ok(Request::MailboxData(frame.data.clone())),
            Command::SoftwareReset => Ok(Request::SoftwareReset),
            Command::LutValid => match frame.data.len() {
                1 => Ok(Request::StartValidation),
                got => Err(DecodeError::Length { command, expected: 1, got }),
            },
            c if !c.writable() => Err(DecodeError::Direction { command, read: false }),
            c => Value::decode(c, &frame.data).map(Request::Set),
        }
    }
}

/// A request message as the controller receives it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RequestFrame {
    /// flags byte
    pub flags: Flags,
    /// sequence byte
    pub sequence: u8,
    /// the command word
    pub command: u16,
    /// data after the command word
    pub data: Vec<u8>,
}

/// The device-side parser: host bytes in, request frames out.
#[derive(Debug, Default, Clone)]
pub struct RequestParser {
    queue: ByteQueue,
}

impl RequestParser {
    /// An empty parser.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds received bytes.
    pub fn feed(&mut self, bytes: &[u8]) {
        self.queue.feed(bytes);
    }

    /// The next frame or error, if the bytes so far decide one.
    pub fn poll(&mut self) -> Option<Result<RequestFrame, ParseError>> {
        self.queue.poll(2).map(|r| {
            r.map(|(flags, sequence, body)| RequestFrame {
                flags,
                sequence,
                command: u16::from_le_bytes([body[0], body[1]]),
                data: body[2..].to_vec(),
            })
        })
    }

    /// The input is over: a message still pending is reported as cut off.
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

/// Every frame and error in `bytes`, as a parser fed them whole and then told the input ended.
pub fn parse_requests(bytes: &[u8]) -> Vec<Result<RequestFrame, ParseError>> {
    let mut p = RequestParser::new();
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
