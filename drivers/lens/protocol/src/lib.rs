//! The Optotune Lens Driver 4 (LD4) serial protocol as Coax uses it, with no I/O: request
//! encoding, a byte-fed reply parser (host side) and request parser (device side, for the
//! simulated LD4), CRC-16/ARC, and the value encodings (focal power per firmware type, °C, mA).
//!
//! The facts are those of `shared/reference/hardware.md` §1 rated `[2+]`; rows rated `[?]` (the
//! firmware-version request form, the `E…` error layout, the `V` reply layout) are handled so
//! that the driver can detect or configure them, and are marked where they are used.
//!
//! ```
//! use coax_lens_protocol::{FocalPowerEncoding, Reply, ReplyParser, Request};
//!
//! // +1.5 dpt on a type-F firmware, the frame of hardware.md §1.9.
//! let raw = FocalPowerEncoding::Plain.raw_from_dpt(1.5)?;
//! let frame = Request::SetFocalPower(raw).encode();
//! assert_eq!(&frame[..], &[0x50, 0x77, 0x44, 0x41, 0x01, 0x2C, 0x00, 0x00, 0xF1, 0x45]);
//!
//! // Replies may arrive in any pieces.
//! let reply = Reply::FocalPower(raw).encode();
//! let mut parser = ReplyParser::new();
//! let (a, b) = reply.split_at(3);
//! parser.feed(a);
//! assert_eq!(parser.poll(), None);
//! parser.feed(b);
//! assert_eq!(parser.poll(), Some(Ok(Reply::FocalPower(300))));
//! # Ok::<(), coax_lens_protocol::EncodeError>(())
//! ```
#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod crc;
pub mod encoding;
mod error;
mod frame;
pub mod reply;
pub mod request;
mod status;

pub use crc::{crc16, crc16_bytes};
pub use encoding::{CurrentScale, FirmwareType, FocalPowerEncoding};
pub use error::{EncodeError, ParseError};
pub use frame::{Frame, MAX_FRAME_LEN};
pub use reply::{
    ErrorCode, FirmwareVersion, RangeReport, Reply, ReplyKind, ReplyParseError, ReplyParser, parse_replies,
};
pub use request::{
    CurrentLimit, OperatingMode, Request, RequestParseError, RequestParser, VersionForm, parse_requests,
};
pub use status::Status;

/// Baud rate of the LD4's USB CDC port (nominal over USB; 8N1, no flow control).
pub const BAUD_RATE: u32 = 115_200;
