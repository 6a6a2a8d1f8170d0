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
    pub const STATISTICS: u8 = 0x0B;
    pub const DATA_END: u8 = 0x0F;
}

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

pub fn parse_chunk(buf: &[u8], base: u64) -> Result<ChunkRec, BagError> {
    let mut p = Parser::new(buf, base, "Chunk");
    let message_start_time = p.u64("message_start_time")?;
    let message_end_time = p.u64("message_end_time")?;
    let uncompressed_size = p.u64("uncompressed_size")?;
    let uncompressed_crc = p.u32("uncompressed_crc")?;
    let compression = p.string("compression")?;
    let records = p.range_u64("records")?;
    if p.remaining() != 0 {
        return Err(BagError::corrupt(
            p.offset(),
            format!("Chunk has {} bytes after its records", p.remaining()),
        ));
    }
    Ok(ChunkRec {
        message_start_time,
        message_end_time,
        uncompressed_size,
        uncompressed_crc,
        compression,
        records,
    })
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
            return Some(Err(BagError::corrupt(
                at,
                format!(
                    "{}: record opcode 0x{opcode:02x} claims {len} bytes but only {avail} remain",
                    self.what
                ),
            )));
        }
        let content_start = start + RECORD_PREFIX_LEN as usize;
        let content_end = content_start + len as usize;
        self.pos = content_end;
        Some(Ok(RawRecord { opcode, start, content: content_start..content_end }))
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
            return Err(BagError::corrupt(
                offset,
                format!("chunk CRC mismatch: stored 0x{:08x}, computed 0x{crc:08x}", chunk.uncompressed_crc),
            ));
        }
    }
    Ok(data)
}
