//! The TI DLPC350 USB HID protocol as Coax uses it, with no I/O: the commands a structured-light
//! sequence needs ([`Command`]), their register values ([`Value`]) and the 24-bit pattern-LUT
//! entry ([`LutEntry`]), request encoding into 64-byte reports ([`Request::encode`]), and two
//! byte-fed parsers that accept input split anywhere: [`ReplyParser`] (host side) and
//! [`RequestParser`] (device side, for the simulated DLPC350).
//!
//! The facts are those of `shared/reference/hardware.md` §2 rated `[2+]`. Rows rated `[1]` or
//! `[?]` (whether a write ACK echoes the command bytes, the minimum exposure per bit depth, which
//! LED channel drives the NIR emitter) are left to the driver to configure or detect.
//!
//! ```
//! use coax_projector_protocol::{DisplayMode, Reply, ReplyParser, Request, Value};
//!
//! // DISP_MODE = pattern, the frame of hardware.md §2.6.
//! let reports = Request::Set(Value::DisplayMode(DisplayMode::Pattern)).encode(0)?;
//! assert_eq!(&reports[0][..7], &[0x40, 0x00, 0x03, 0x00, 0x1B, 0x1A, 0x01]);
//!
//! // A reply may arrive in any pieces.
//! let reply = Reply::data(0, &[0x01]).encode_bytes();
//! let mut parser = ReplyParser::new();
//! parser.feed(&reply[..10]);
//! assert_eq!(parser.poll(), None);
//! parser.feed(&reply[10..]);
//! assert_eq!(parser.poll().map(|r| r.map(|r| r.data)), Some(Ok(vec![0x01])));
//! # Ok::<(), coax_projector_protocol::EncodeError>(())
//! ```
#![forbid(unsafe_code)]
#![deny(missing_docs)]

mod command;
mod error;
mod header;
pub mod lut;
mod reply;
mod request;
pub mod value;

pub use command::Command;
pub use error::{DecodeError, EncodeError, ParseError};
pub use header::{Destination, Flags, HEADER_LEN};
pub use lut::{LedSelect, LutEntry, TriggerType};
pub use reply::{Refusal, Reply, ReplyParser, parse_replies};
pub use request::{Request, RequestFrame, RequestParser, parse_requests};
pub use value::{
    DisplayMode, ExposurePeriod, HwStatus, InputSource, LedCurrent, LedEnable, Mailbox, MainStatus,
    PatternConfig, PatternSource, PowerMode, SequenceCommand, SysStatus, TriggerMode, ValidationStatus,
    Value, Version, VersionNumber,
};

/// USB vendor ID of the DLPC350 (Texas Instruments).
pub const USB_VID: u16 = 0x0451;
/// USB product ID of the DLPC350.
pub const USB_PID: u16 = 0x6401;
/// The USB interface the DLPC350's HID endpoints are on.
pub const USB_INTERFACE: u8 = 0;
/// Size of one HID report, bytes (without hidapi's report-ID byte).
pub const REPORT_LEN: usize = 64;
/// Longest message (header, command and data over all its reports) TI's API sends.
pub const MAX_MESSAGE_LEN: usize = 512;
/// DMD columns in pattern mode.
pub const DMD_COLUMNS: usize = 912;
/// DMD rows in pattern mode.
pub const DMD_ROWS: usize = 1140;
/// Longest pattern LUT.
pub const MAX_PATTERN_LUT_ENTRIES: usize = 128;
/// Longest image-index LUT.
pub const MAX_IMAGE_LUT_ENTRIES: usize = 64;
/// Least gap between the end of an exposure and the end of its frame period when the two differ
/// (and before the next pattern after a black fill), µs.
pub const MIN_DARK_GAP_US: u32 = 230;

/// One 64-byte HID report.
pub type Report = [u8; REPORT_LEN];
