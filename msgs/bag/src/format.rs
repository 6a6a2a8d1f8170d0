//! Sans-IO parsing of the MCAP records the reader needs (spec: mcap.dev/spec, summarized in
//! `reference/interop.md` §4.1).
//!
//! We parse ourselves instead of calling `mcap::parse_record` because the reader must be total
//! on hostile input: every length prefix is checked against the bytes actually present before
//! anything is sliced or allocated, and every error carries the absolute file offset of the
//! field that failed. Parsers work on byte slices that the reader has already loaded; `base`
//! is the file offset of the slice's first byte.

use std::collections::BTreeMap;
use std::ops::Range;

use crate::BagError;

/// The 8 magic bytes at both ends of an MCAP file.
pub const MAGIC: [u8; 8] = [0x89, b'M', b'C', b'A', b'P', 0x30, b'\r', b'\n'];
/// Opcode (1) + content length (8).
pub const RECORD_PREFIX_LEN: u64 = 9;
/// Footer record: prefix + summary_start u64 + summary_offset_start u64 + summary_crc u32.
pub const FOOTER_RECORD_LEN: u64 = RECORD_PREFIX_LEN + 20;

/// Record opcodes (mcap spec).
pub mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const MESSAGE_INDEX: u8 = 0x07;
    pub const CHUNK_INDEX: u8 = 0x08;
    pub const ATTACHMENT: u8 = 0x09;
    pub const ATTACHMENT_INDEX: u8 = 0x0A;
    pub const STATISTICS: u8 = 0x0B;
    pub const METADATA: u8 = 0x0C;
    pub const METADATA_INDEX: u8 = 0x0D;
    pub const SUMMARY_OFFSET: u8 = 0x0E;
    pub const DATA_END: u8 = 0x0F;
}

/// Chunk content bytes besides the compression name and the records: start and end time,
/// uncompressed size (3 × u64), uncompressed CRC (u32), the compression name's u32 length
/// prefix and the records' u64 length prefix.
pub const CHUNK_FIXED_LEN: u64 = 8 + 8 + 8 + 4 + 4 + 8;
/// Longest compression name a chunk header may carry (the spec's are `zstd` and `lz4`).
pub const MAX_COMPRESSION_NAME_LEN: usize = 16;
/// Content length of a Data End record (one u32 CRC).
pub const DATA_END_LEN: u64 = 4;
/// Content length of a Footer record.
pub const FOOTER_LEN: u64 = 20;

/// Bounds-checked little-endian reader over one record's content.
pub struct Parser<'a> {
    buf: &'a [u8],
    pos: usize,
    base: u64,
    what: &'static str,
}

impl<'a> Parser<'a> {
    /// `base` is the file offset of `buf[0]`; `what` names the record in error messages.
    pub fn new(buf: &'a [u8], base: u64, what: &'static str) -> Self {
        Self { buf, pos: 0, base, what }
    }

    /// File offset of the next unread byte.
    pub fn offset(&self) -> u64 {
        self.base + self.pos as u64
    }

    /// Position inside the slice.
    pub fn pos(&self) -> usize {
        self.pos
    }

    pub fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }

    fn take(&mut self, n: usize, field: &str) -> Result<&'a [u8], BagError> {
        if n > self.remaining() {
            return Err(BagError::corrupt(
                self.offset(),
                format!(
                    "{} field {field} needs {n} bytes but only {} remain in the record",
                    self.what,
                    self.remaining()
                ),
            ));
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn array<const N: usize>(&mut self, field: &str) -> Result<[u8; N], BagError> {
        let s = self.take(N, field)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    pub fn u16(&mut self, field: &str) -> Result<u16, BagError> {
        Ok(u16::from_le_bytes(self.array(field)?))
    }

    pub fn u32(&mut self, field: &str) -> Result<u32, BagError> {
        Ok(u32::from_le_bytes(self.array(field)?))
    }

    pub fn u64(&mut self, field: &str) -> Result<u64, BagError> {
        Ok(u64::from_le_bytes(self.array(field)?))
    }

    /// u32 length-prefixed byte string.
    pub fn bytes_u32(&mut self, field: &str) -> Result<&'a [u8], BagError> {
        let n = self.u32(field)? as usize;
        self.take(n, field)
    }

    /// u64 length-prefixed byte string, returned as a range of the slice (chunks are large).
    pub fn range_u64(&mut self, field: &str) -> Result<Range<usize>, BagError> {
        let at = self.offset();
        let n = self.u64(field)?;
        let n = usize::try_from(n).map_err(|_| {
            BagError::corrupt(at, format!("{} field {field} length {n} is absurd", self.what))
        })?;
        let start = self.pos;
        self.take(n, field)?;
        Ok(start..start + n)
    }

    pub fn string(&mut self, field: &str) -> Result<String, BagError> {
        let at = self.offset();
        let b = self.bytes_u32(field)?;
        String::from_utf8(b.to_vec())
            .map_err(|_| BagError::corrupt(at, format!("{} field {field} is not UTF-8", self.what)))
    }

    /// The bytes left in the record.
    pub fn rest(&mut self) -> Range<usize> {
        let r = self.pos..self.buf.len();
        self.pos = self.buf.len();
        r
    }

    /// Map<string,string> with a u32 byte-length prefix.
    pub fn string_map(&mut self, field: &str) -> Result<BTreeMap<String, String>, BagError> {
        let body = self.bytes_u32(field)?;
        let base = self.offset() - body.len() as u64;
        let mut p = Parser::new(body, base, self.what);
        let mut map = BTreeMap::new();
        while p.remaining() > 0 {
            let k = p.string(field)?;
            let v = p.string(field)?;
            map.insert(k, v);
        }
        Ok(map)
    }

    /// Map<u16,u64> with a u32 byte-length prefix.
    pub fn u16_u64_map(&mut self, field: &str) -> Result<BTreeMap<u16, u64>, BagError> {
        let body = self.bytes_u32(field)?;
        let base = self.offset() - body.len() as u64;
        let mut p = Parser::new(body, base, self.what);
        let mut map = BTreeMap::new();
        while p.remaining() > 0 {
            let k = p.u16(field)?;
            let v = p.u64(field)?;
            map.insert(k, v);
        }
        Ok(map)
    }
}

/// Header record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HeaderRec {
    pub profile: String,
    pub library: String,
}

pub fn parse_header(buf: &[u8], base: u64) -> Result<HeaderRec, BagError> {
    let mut p = Parser::new(buf, base, "Header");
    Ok(HeaderRec { profile: p.string("profile")?, library: p.string("library")? })
}

/// Footer record.
#[derive(Debug, Clone, Copy)]
pub struct FooterRec {
    pub summary_start: u64,
    pub summary_offset_start: u64,
    pub summary_crc: u32,
}

pub fn parse_footer(buf: &[u8], base: u64) -> Result<FooterRec, BagError> {
    let mut p = Parser::new(buf, base, "Footer");
    Ok(FooterRec {
        summary_start: p.u64("summary_start")?,
        summary_offset_start: p.u64("summary_offset_start")?,
        summary_crc: p.u32("summary_crc")?,
    })
}

/// Schema record (data decoded lossily: ros2msg/ros2idl are text).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SchemaRec {
    pub id: u16,
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

pub fn parse_schema(buf: &[u8], base: u64) -> Result<SchemaRec, BagError> {
    let mut p = Parser::new(buf, base, "Schema");
    Ok(SchemaRec {
        id: p.u16("id")?,
        name: p.string("name")?,
        encoding: p.string("encoding")?,
        data: p.bytes_u32("data")?.to_vec(),
    })
}

/// Channel record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelRec {
    pub id: u16,
    pub schema_id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
}

pub fn parse_channel(buf: &[u8], base: u64) -> Result<ChannelRec, BagError> {
    let mut p = Parser::new(buf, base, "Channel");
    Ok(ChannelRec {
        id: p.u16("id")?,
        schema_id: p.u16("schema_id")?,
        topic: p.string("topic")?,
        message_encoding: p.string("message_encoding")?,
        metadata: p.string_map("metadata")?,
    })
}

/// Message record header; `data` is a range of the parsed slice.
#[derive(Debug, Clone)]
pub struct MessageRec {
    pub channel_id: u16,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Range<usize>,
}

/// `offset_in_buf` is where the record content starts inside `buf`; the data range returned
/// is relative to `buf`, so chunk payloads can be handed out without copying.
pub fn parse_message(buf: &[u8], content: Range<usize>, base: u64) -> Result<MessageRec, BagError> {
    let body = &buf[content.clone()];
    let mut p = Parser::new(body, base + content.start as u64, "Message");
    let channel_id = p.u16("channel_id")?;
    let sequence = p.u32("sequence")?;
    let log_time = p.u64("log_time")?;
    let publish_time = p.u64("publish_time")?;
    let rest = p.rest();
    Ok(MessageRec {
        channel_id,
        sequence,
        log_time,
        publish_time,
        data: content.start + rest.start..content.start + rest.end,
    })
}

/// Chunk record header; `records` is the (compressed) records range of the parsed slice.
#[derive(Debug, Clone)]
pub struct ChunkRec {
    pub message_start_time: u64,
    pub message_end_time: u64,
    pub uncompressed_size: u64,
    pub uncompressed_crc: u32,
    pub compression: String,
    pub records: Range<usize>,
}

/// `base` is the file offset of the chunk's content (its record starts 9 bytes before). The
/// fields must add up to exactly the record's content length; if they do not, either the
/// record's length field or the records' length prefix is wrong, and the error says so.
pub fn parse_chunk(buf: &[u8], base: u64) -> Result<ChunkRec, BagError> {
    let record_at = base.saturating_sub(RECORD_PREFIX_LEN);
    let mut p = Parser::new(buf, base, "Chunk");
    let message_start_time = p.u64("message_start_time")?;
    let message_end_time = p.u64("message_end_time")?;
    let uncompressed_size = p.u64("uncompressed_size")?;
    let uncompressed_crc = p.u32("uncompressed_crc")?;
    let compression = p.string("compression")?;
    let records_len = p.u64("records")?;
    let remaining = p.remaining() as u64;
    if records_len != remaining {
        let need = (buf.len() as u64 - remaining).saturating_add(records_len);
        return Err(BagError::corrupt_length(
            record_at,
            op::CHUNK,
            buf.len() as u64,
            format!(
                "but its fields need {need} (records length prefix {records_len}): the record's \
                 length or the records' length prefix is damaged"
            ),
        ));
    }
    let records = p.rest();
    Ok(ChunkRec {
        message_start_time,
        message_end_time,
        uncompressed_size,
        uncompressed_crc,
        compression,
        records,
    })
}

/// Whether `b` (bytes from a candidate offset on) plausibly starts a Chunk record whose content
/// is at most `avail` bytes (what is left of the file after the 9-byte prefix) and at most
/// `max_bytes`: opcode, a length that fits, a short ASCII compression name, a records length
/// prefix that adds up exactly with the length field, and an uncompressed size within the limit
/// (equal to the records length when uncompressed). Used to resynchronise after damage; the
/// candidate is then decoded and CRC-checked in full. Random bytes pass with a probability of
/// about 2⁻⁶⁴ (the records length must match the length field exactly).
pub fn looks_like_chunk(b: &[u8], avail: u64, max_bytes: u64) -> bool {
    const NAME_AT: usize = RECORD_PREFIX_LEN as usize + 28;
    if b.len() < NAME_AT + 4 || b[0] != op::CHUNK {
        return false;
    }
    let le64 = |at: usize| -> Option<u64> { Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?)) };
    let Some(len) = le64(1) else { return false };
    if len < CHUNK_FIXED_LEN || len > avail || len > max_bytes {
        return false;
    }
    let name_len = u32::from_le_bytes([b[NAME_AT], b[NAME_AT + 1], b[NAME_AT + 2], b[NAME_AT + 3]]) as usize;
    if name_len > MAX_COMPRESSION_NAME_LEN {
        return false;
    }
    let Some(name) = b.get(NAME_AT + 4..NAME_AT + 4 + name_len) else { return false };
    if !name.iter().all(|c| c.is_ascii_alphanumeric()) {
        return false;
    }
    let Some(records_len) = le64(NAME_AT + 4 + name_len) else { return false };
    if CHUNK_FIXED_LEN + name_len as u64 + records_len != len {
        return false;
    }
    let Some(uncompressed) = le64(RECORD_PREFIX_LEN as usize + 16) else { return false };
    uncompressed <= max_bytes && (!name.is_empty() || uncompressed == records_len)
}

/// Bytes a candidate check may need to look at from its offset on.
pub const CANDIDATE_LOOKAHEAD: usize =
    RECORD_PREFIX_LEN as usize + CHUNK_FIXED_LEN as usize + MAX_COMPRESSION_NAME_LEN;

/// Whether `b` starts a Data End record (opcode 0x0F, length 4).
pub fn looks_like_data_end(b: &[u8]) -> bool {
    b.len() >= 13 && b[0] == op::DATA_END && b[1..9] == DATA_END_LEN.to_le_bytes()
}

/// Whether `b` starts a Footer record (opcode 0x02, length 20) followed by the end magic.
pub fn looks_like_footer(b: &[u8]) -> bool {
    let end = (FOOTER_RECORD_LEN) as usize;
    b.len() >= end + MAGIC.len()
        && b[0] == op::FOOTER
        && b[1..9] == FOOTER_LEN.to_le_bytes()
        && b[end..end + MAGIC.len()] == MAGIC
}

/// Chunk Index record (summary section).
#[derive(Debug, Clone)]
pub struct ChunkIndexRec {
    pub message_start_time: u64,
    pub message_end_time: u64,
    pub chunk_start_offset: u64,
    pub chunk_length: u64,
    pub message_index_offsets: BTreeMap<u16, u64>,
    pub compression: String,
    pub compressed_size: u64,
    pub uncompressed_size: u64,
}

pub fn parse_chunk_index(buf: &[u8], base: u64) -> Result<ChunkIndexRec, BagError> {
    let mut p = Parser::new(buf, base, "ChunkIndex");
    let message_start_time = p.u64("message_start_time")?;
    let message_end_time = p.u64("message_end_time")?;
    let chunk_start_offset = p.u64("chunk_start_offset")?;
    let chunk_length = p.u64("chunk_length")?;
    let message_index_offsets = p.u16_u64_map("message_index_offsets")?;
    let _message_index_length = p.u64("message_index_length")?;
    let compression = p.string("compression")?;
    let compressed_size = p.u64("compressed_size")?;
    let uncompressed_size = p.u64("uncompressed_size")?;
    Ok(ChunkIndexRec {
        message_start_time,
        message_end_time,
        chunk_start_offset,
        chunk_length,
        message_index_offsets,
        compression,
        compressed_size,
        uncompressed_size,
    })
}

/// Statistics record (summary section).
#[derive(Debug, Clone, Default)]
pub struct StatisticsRec {
    pub message_count: u64,
    pub chunk_count: u32,
    pub message_start_time: u64,
    pub message_end_time: u64,
    pub channel_message_counts: BTreeMap<u16, u64>,
}

pub fn parse_statistics(buf: &[u8], base: u64) -> Result<StatisticsRec, BagError> {
    let mut p = Parser::new(buf, base, "Statistics");
    let message_count = p.u64("message_count")?;
    let _schema_count = p.u16("schema_count")?;
    let _channel_count = p.u32("channel_count")?;
    let _attachment_count = p.u32("attachment_count")?;
    let _metadata_count = p.u32("metadata_count")?;
    let chunk_count = p.u32("chunk_count")?;
    let message_start_time = p.u64("message_start_time")?;
    let message_end_time = p.u64("message_end_time")?;
    let channel_message_counts = p.u16_u64_map("channel_message_counts")?;
    Ok(StatisticsRec {
        message_count,
        chunk_count,
        message_start_time,
        message_end_time,
        channel_message_counts,
    })
}

/// Message Index record: a channel and its (log time, offset in the chunk's records) entries.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MessageIndexRec {
    pub channel_id: u16,
    pub entries: Vec<(u64, u64)>,
}

/// Parses a Message Index record exactly: the entries' length prefix must account for every
/// byte of the record and be a whole number of 16-byte entries. `base` is the content's file
/// offset (the record starts 9 bytes before).
pub fn parse_message_index(buf: &[u8], base: u64) -> Result<MessageIndexRec, BagError> {
    let record_at = base.saturating_sub(RECORD_PREFIX_LEN);
    let mut p = Parser::new(buf, base, "MessageIndex");
    let channel_id = p.u16("channel_id")?;
    let entries_len = p.u32("records")? as u64;
    if entries_len != p.remaining() as u64 || !entries_len.is_multiple_of(16) {
        return Err(BagError::corrupt_length(
            record_at,
            op::MESSAGE_INDEX,
            buf.len() as u64,
            format!(
                "but its entries' length prefix says {entries_len} bytes of 16-byte entries where \
                 {} bytes follow",
                p.remaining()
            ),
        ));
    }
    let mut entries = Vec::with_capacity((entries_len / 16) as usize);
    while p.remaining() > 0 {
        let t = p.u64("log_time")?;
        let o = p.u64("offset")?;
        entries.push((t, o));
    }
    Ok(MessageIndexRec { channel_id, entries })
}

/// Min and max log time listed in a Message Index record, if it lists any.
pub fn parse_message_index_bounds(buf: &[u8], base: u64) -> Result<(u16, Option<(u64, u64)>), BagError> {
    let mut p = Parser::new(buf, base, "MessageIndex");
    let channel_id = p.u16("channel_id")?;
    let entries = p.bytes_u32("records")?;
    let entries_base = p.offset() - entries.len() as u64;
    let mut e = Parser::new(entries, entries_base, "MessageIndex");
    let mut bounds: Option<(u64, u64)> = None;
    while e.remaining() > 0 {
        let t = e.u64("log_time")?;
        let _offset = e.u64("offset")?;
        bounds = Some(match bounds {
            None => (t, t),
            Some((a, b)) => (a.min(t), b.max(t)),
        });
    }
    Ok((channel_id, bounds))
}

/// Data End record: the CRC of the data section (0 = not computed).
pub fn parse_data_end(buf: &[u8], base: u64) -> Result<u32, BagError> {
    Parser::new(buf, base, "DataEnd").u32("data_section_crc")
}

/// One record inside a loaded buffer: opcode, content range within the buffer, record start.
#[derive(Debug, Clone)]
pub struct RawRecord {
    pub opcode: u8,
    pub start: usize,
    pub content: Range<usize>,
}

/// Iterates the records of a fully loaded buffer (a decompressed chunk or the summary
/// section). Stops with an error at the first record whose length runs past the buffer.
pub struct RecordIter<'a> {
    buf: &'a [u8],
    pos: usize,
    base: u64,
    what: &'static str,
    failed: bool,
}

impl<'a> RecordIter<'a> {
    pub fn new(buf: &'a [u8], base: u64, what: &'static str) -> Self {
        Self { buf, pos: 0, base, what, failed: false }
    }
}

impl Iterator for RecordIter<'_> {
    type Item = Result<RawRecord, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed || self.pos >= self.buf.len() {
            return None;
        }
        let start = self.pos;
        let remaining = self.buf.len() - start;
        let at = self.base + start as u64;
        if (remaining as u64) < RECORD_PREFIX_LEN {
            self.failed = true;
            return Some(Err(BagError::corrupt(
                at,
                format!("{}: {remaining} stray bytes where a record should start", self.what),
            )));
        }
        let opcode = self.buf[start];
        let mut len_bytes = [0u8; 8];
        len_bytes.copy_from_slice(&self.buf[start + 1..start + 9]);
        let len = u64::from_le_bytes(len_bytes);
        let avail = remaining as u64 - RECORD_PREFIX_LEN;
        if len > avail {
            self.failed = true;
            return Some(Err(BagError::corrupt_length(
                at,
                opcode,
                len,
                format!("but only {avail} bytes remain in the {}", self.what),
            )));
        }
        let content_start = start + RECORD_PREFIX_LEN as usize;
        let content_end = content_start + len as usize;
        self.pos = content_end;
        Some(Ok(RawRecord { opcode, start, content: content_start..content_end }))
    }
}

/// Offsets inside decompressed chunk records are not file offsets: report the chunk's offset
/// and keep the inner position in the text (and the kind of damage).
pub fn chunk_inner_error(chunk_offset: u64, e: BagError) -> BagError {
    match e {
        BagError::Corrupt { offset, reason } => {
            BagError::corrupt(chunk_offset, format!("inside chunk (byte {offset} of its records): {reason}"))
        }
        BagError::CorruptLength { offset, opcode, length_bytes, reason } => BagError::corrupt_length(
            chunk_offset,
            opcode,
            length_bytes,
            format!("{reason} (record at byte {offset} of the chunk's records)"),
        ),
        other => other,
    }
}

/// Decompresses (or copies) a chunk's records, bounded by `max_bytes`, and checks the CRC.
/// `offset` is the chunk record's file offset, for errors.
pub fn decompress_chunk(
    chunk: &ChunkRec,
    compressed: &[u8],
    offset: u64,
    max_bytes: u64,
) -> Result<Vec<u8>, BagError> {
    if chunk.uncompressed_size > max_bytes {
        return Err(BagError::corrupt(
            offset,
            format!(
                "chunk claims {} uncompressed bytes, above the reader limit of {max_bytes}",
                chunk.uncompressed_size
            ),
        ));
    }
    // Bounded by max_bytes above, so the cast and the allocation are justified.
    let size = chunk.uncompressed_size as usize;
    let data = match chunk.compression.as_str() {
        "" => {
            if compressed.len() != size {
                return Err(BagError::corrupt(
                    offset,
                    format!("uncompressed chunk holds {} bytes but declares {size}", compressed.len()),
                ));
            }
            compressed.to_vec()
        }
        "zstd" => {
            let out = zstd::bulk::decompress(compressed, size)
                .map_err(|e| BagError::corrupt(offset, format!("zstd chunk does not decompress: {e}")))?;
            if out.len() != size {
                return Err(BagError::corrupt(
                    offset,
                    format!("zstd chunk decompressed to {} bytes but declares {size}", out.len()),
                ));
            }
            out
        }
        other => {
            return Err(BagError::UnsupportedCompression { offset, compression: other.to_string() });
        }
    };
    // CRC 0 means "not computed" (rosbag2 writes noChunkCRC by default).
    if chunk.uncompressed_crc != 0 {
        let crc = crc32fast::hash(&data);
        if crc != chunk.uncompressed_crc {
            return Err(BagError::CrcMismatch {
                offset,
                what: "chunk",
                stored: chunk.uncompressed_crc,
                computed: crc,
            });
        }
    }
    Ok(data)
}

#[cfg(test)]
mod tests {
    //! Golden byte layouts (made by hand from the spec; `struct.pack` in Python gives the same
    //! bytes) and the damaged variants the recovery scan must tell apart.
    use super::*;

    /// An uncompressed Chunk record at file offset 0 holding one Message record:
    /// channel 1, sequence 7, log time 0x10, publish time 0x11, data "abc".
    #[rustfmt::skip]
    const CHUNK: [u8; 83] = [
        0x06, 0x4a, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, // opcode, content length 74
        0x10, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,       // message_start_time
        0x10, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,       // message_end_time
        0x22, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,       // uncompressed_size 34
        0x2d, 0xdb, 0x4b, 0x11,                               // uncompressed_crc
        0x00, 0x00, 0x00, 0x00,                               // compression "" (length 0)
        0x22, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,       // records length 34
        0x05, 0x19, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, // Message, content length 25
        0x01, 0x00, 0x07, 0x00, 0x00, 0x00,                   // channel 1, sequence 7
        0x10, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,       // log_time
        0x11, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,       // publish_time
        0x61, 0x62, 0x63,                                     // "abc"
    ];

    /// A Message Index record for channel 1 with one entry (log time 0x10, offset 0).
    #[rustfmt::skip]
    const MESSAGE_INDEX: [u8; 31] = [
        0x07, 0x16, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, // opcode, content length 22
        0x01, 0x00, 0x10, 0x00, 0x00, 0x00,                   // channel 1, entries: 16 bytes
        0x10, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,       // log_time
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,       // offset in the records
    ];

    const MAX: u64 = 1 << 30;

    #[test]
    fn golden_chunk_decodes_and_is_a_resync_candidate() {
        let c = parse_chunk(&CHUNK[9..], 9).expect("golden chunk");
        assert_eq!((c.message_start_time, c.uncompressed_size, c.compression.as_str()), (0x10, 34, ""));
        let records = decompress_chunk(&c, &CHUNK[9..][c.records.clone()], 0, MAX).expect("CRC matches");
        let m = parse_message(&records, 9..records.len(), 0).expect("message");
        assert_eq!((m.channel_id, m.sequence, m.log_time, m.publish_time), (1, 7, 0x10, 0x11));
        assert_eq!(&records[m.data], b"abc");
        assert!(looks_like_chunk(&CHUNK, 74, MAX));
        // with the rest of a file after it
        let mut longer = CHUNK.to_vec();
        longer.extend_from_slice(&MESSAGE_INDEX);
        assert!(looks_like_chunk(&longer, 74 + 31, MAX));
    }

    #[test]
    fn damaged_chunk_headers_are_no_resync_candidates() {
        let damaged = |at: usize, v: u8| {
            let mut b = CHUNK;
            b[at] = v;
            b
        };
        assert!(!looks_like_chunk(&CHUNK, 73, MAX), "content runs past the file");
        assert!(!looks_like_chunk(&CHUNK, 74, 73), "above the limit");
        assert!(!looks_like_chunk(&damaged(0, 0x07), 74, MAX), "opcode");
        assert!(!looks_like_chunk(&damaged(1, 0x4b), 75, MAX), "length disagrees with records length");
        assert!(!looks_like_chunk(&damaged(41, 0x23), 74, MAX), "records length disagrees");
        assert!(!looks_like_chunk(&damaged(25, 0x21), 74, MAX), "uncompressed size of a plain chunk");
        assert!(!looks_like_chunk(&damaged(37, 0xff), 74, MAX), "compression name length");
        assert!(!looks_like_chunk(&CHUNK[..40], 74, MAX), "too few bytes to judge");
    }

    #[test]
    fn chunk_fields_that_do_not_add_up_are_a_corrupt_length_at_the_record() {
        // one byte more content than the fields account for (record at offset 1000)
        let mut body = CHUNK[9..].to_vec();
        body.push(0);
        match parse_chunk(&body, 1009) {
            Err(BagError::CorruptLength { offset: 1000, opcode: op::CHUNK, length_bytes: 75, reason }) => {
                assert!(reason.contains("fields need 74"), "{reason}");
            }
            other => panic!("{other:?}"),
        }
        // a records length prefix that runs past the record
        let mut body = CHUNK[9..].to_vec();
        body[32] = 0x23;
        assert!(matches!(parse_chunk(&body, 1009), Err(BagError::CorruptLength { offset: 1000, .. })));
    }

    #[test]
    fn a_flipped_record_byte_is_a_crc_mismatch() {
        let mut b = CHUNK;
        b[80] ^= 0x01; // in "abc"
        let c = parse_chunk(&b[9..], 9).expect("framing intact");
        match decompress_chunk(&c, &b[9..][c.records.clone()], 0, MAX) {
            Err(BagError::CrcMismatch { offset: 0, what: "chunk", stored: 0x114b_db2d, computed }) => {
                assert_ne!(computed, 0x114b_db2d);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn golden_message_index_and_its_damage() {
        let mi = parse_message_index(&MESSAGE_INDEX[9..], 509).expect("golden");
        assert_eq!(mi, MessageIndexRec { channel_id: 1, entries: vec![(0x10, 0)] });
        let mut b = MESSAGE_INDEX[9..].to_vec();
        b[2] = 0x0f; // entries length 15: not a whole entry, and not what follows
        assert!(matches!(
            parse_message_index(&b, 509),
            Err(BagError::CorruptLength { offset: 500, opcode: op::MESSAGE_INDEX, length_bytes: 22, .. })
        ));
        b[2] = 0x20; // 32 bytes claimed, 16 present
        assert!(matches!(parse_message_index(&b, 509), Err(BagError::CorruptLength { .. })));
    }

    #[test]
    fn data_end_and_footer_patterns() {
        #[rustfmt::skip]
        let data_end = [0x0f, 0x04, 0, 0, 0, 0, 0, 0, 0, 0xaa, 0xbb, 0xcc, 0xdd];
        assert!(looks_like_data_end(&data_end));
        assert!(!looks_like_data_end(&data_end[..12]));
        let mut other = data_end;
        other[1] = 0x05;
        assert!(!looks_like_data_end(&other));
        let mut footer = vec![op::FOOTER];
        footer.extend_from_slice(&FOOTER_LEN.to_le_bytes());
        footer.extend_from_slice(&[0; 20]);
        footer.extend_from_slice(&MAGIC);
        assert!(looks_like_footer(&footer));
        let n = footer.len();
        footer[n - 1] = 0;
        assert!(!looks_like_footer(&footer), "no end magic after it");
    }
}
