//! `BagReader`: opens MCAP bags (ours, rosbag2's, the Python `mcap`/`rosbags` writers'),
//! answers `info()` and iterates messages in log-time order with topic/time filters.
//!
//! Two ways to build the index, and why:
//! - **Summary** (normal case): the footer points at the summary section; its Schema, Channel,
//!   Statistics and Chunk Index records give everything without touching the data section, so
//!   `info` on a 50 GB bag reads a few kilobytes.
//! - **Linear scan**: used when a file has no summary, and always in recovery mode. Records
//!   are walked from the header; every chunk is decompressed and CRC-checked, so a chunk
//!   counts only if it is complete. The scan stops at the first record whose framing is
//!   broken (a killed writer leaves an unfinished chunk whose length field is still the
//!   placeholder `u64::MAX`) and reports where and why; chunks that are framed correctly but
//!   damaged inside are skipped and listed.
//!
//! All reads are positioned reads of bounded size: a length field is checked against the file
//! size (and `max_chunk_bytes`) before anything is allocated, so hostile input cannot panic
//! the reader or make it allocate more than the file can justify.

use std::cmp::{Ordering, Reverse};
use std::collections::{BTreeMap, BTreeSet, BinaryHeap};
use std::fmt;
use std::fs::File;
use std::ops::{Deref, Range};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::BagError;
use crate::format::{
    self, ChannelRec, FOOTER_RECORD_LEN, HeaderRec, MAGIC, RECORD_PREFIX_LEN, RecordIter, SchemaRec, op,
};
use crate::writer::META_TYPE_HASH;

/// How to build the index.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OpenMode {
    /// The file must be complete and consistent; any damage is an error naming the offset.
    #[default]
    Strict,
    /// Ignore the summary, scan linearly, keep every complete chunk and report where the scan
    /// stopped. For killed recordings.
    Recover,
    /// Strict first; if that fails on file content, recover.
    Auto,
}

/// Reader tuning.
#[derive(Debug, Clone)]
pub struct ReadOptions {
    pub mode: OpenMode,
    /// Largest chunk (compressed record or decompressed records) the reader will load.
    pub max_chunk_bytes: u64,
}

impl Default for ReadOptions {
    fn default() -> Self {
        Self { mode: OpenMode::Strict, max_chunk_bytes: 1 << 30 }
    }
}

/// A channel of the bag with its schema resolved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    pub id: u16,
    pub topic: String,
    /// Schema name, e.g. `sensor_msgs/msg/Image` (empty if the channel has no schema).
    pub type_name: String,
    pub schema_encoding: String,
    pub schema_text: String,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
    /// `topic_type_hash` metadata, if the writer stored one (rosbags does not).
    pub type_hash: Option<String>,
}

/// Where and why a scan stopped or skipped something.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ScanIssue {
    pub offset: u64,
    pub reason: String,
}

/// Outcome of a recovery scan.
#[derive(Debug, Clone, PartialEq, Eq, Default, serde::Serialize)]
pub struct RecoveryReport {
    /// `None` when the scan reached the footer: the file was complete after all.
    pub stopped_at: Option<ScanIssue>,
    /// Chunks that were framed correctly but could not be decoded.
    pub skipped_chunks: Vec<ScanIssue>,
    pub chunks_recovered: u64,
    pub messages_recovered: u64,
    /// Bytes from the start of the file up to the end of the last good record.
    pub valid_bytes: u64,
}

/// Which index the reader built.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum IndexSource {
    Summary,
    LinearScan,
}

/// Per-topic part of [`BagInfo`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TopicInfo {
    pub topic: String,
    pub type_name: String,
    pub type_hash: Option<String>,
    pub message_encoding: String,
    pub schema_encoding: String,
    pub message_count: u64,
    pub first_ns: Option<u64>,
    pub last_ns: Option<u64>,
    /// (count − 1) / (last − first); `None` with fewer than two messages.
    pub rate_hz: Option<f64>,
}

/// What `coax bag info` prints.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BagInfo {
    pub path: PathBuf,
    pub file_size_bytes: u64,
    pub profile: String,
    pub library: String,
    pub message_count: u64,
    pub start_ns: Option<u64>,
    pub end_ns: Option<u64>,
    pub duration_ns: u64,
    pub chunk_count: u64,
    /// Distinct chunk compressions (`""` = none).
    pub compression: Vec<String>,
    pub index_source: IndexSource,
    /// True when the index came from a recovery scan.
    pub recovered: bool,
    pub recovery: Option<RecoveryReport>,
    pub topics: Vec<TopicInfo>,
}

impl fmt::Display for BagInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "Files:       {}", self.path.display())?;
        writeln!(f, "Size:        {} bytes", self.file_size_bytes)?;
        writeln!(f, "Profile:     {} (written by {})", self.profile, self.library)?;
        writeln!(f, "Duration:    {:.3} s", self.duration_ns as f64 * 1e-9)?;
        if let (Some(s), Some(e)) = (self.start_ns, self.end_ns) {
            writeln!(f, "Start:       {:.9} s", s as f64 * 1e-9)?;
            writeln!(f, "End:         {:.9} s", e as f64 * 1e-9)?;
        }
        writeln!(f, "Messages:    {}", self.message_count)?;
        let comp: Vec<&str> =
            self.compression.iter().map(|c| if c.is_empty() { "none" } else { c.as_str() }).collect();
        writeln!(f, "Chunks:      {} ({})", self.chunk_count, comp.join(", "))?;
        if let Some(r) = &self.recovery {
            match &r.stopped_at {
                Some(s) => writeln!(
                    f,
                    "Recovered:   {} chunks, {} messages; scan stopped at byte {}: {}",
                    r.chunks_recovered, r.messages_recovered, s.offset, s.reason
                )?,
                None => writeln!(f, "Recovered:   file is complete")?,
            }
            for s in &r.skipped_chunks {
                writeln!(f, "Skipped:     chunk at byte {}: {}", s.offset, s.reason)?;
            }
        }
        writeln!(f, "Topics:")?;
        for t in &self.topics {
            let rate = t.rate_hz.map(|r| format!("{r:.2} Hz")).unwrap_or_else(|| "-".into());
            writeln!(
                f,
                "  {} | {} | {} msgs | {} | {}",
                t.topic,
                t.type_name,
                t.message_count,
                rate,
                t.type_hash.as_deref().unwrap_or("no type hash")
            )?;
        }
        Ok(())
    }
}

/// Message payload: a slice of a shared chunk buffer (no copy per message).
#[derive(Clone)]
pub struct Payload {
    buf: Arc<Vec<u8>>,
    range: Range<usize>,
}

impl Payload {
    /// Wraps owned bytes (tests, synthetic players).
    pub fn from_vec(v: Vec<u8>) -> Self {
        let range = 0..v.len();
        Self { buf: Arc::new(v), range }
    }
}

impl Deref for Payload {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        &self.buf[self.range.clone()]
    }
}

impl AsRef<[u8]> for Payload {
    fn as_ref(&self) -> &[u8] {
        self
    }
}

impl fmt::Debug for Payload {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Payload({} bytes)", self.range.len())
    }
}

/// One message read from a bag.
#[derive(Debug, Clone)]
pub struct BagMessage {
    pub channel: Arc<ChannelInfo>,
    pub sequence: u32,
    pub log_time_ns: u64,
    pub publish_time_ns: u64,
    pub data: Payload,
}

/// Selects messages; times are relative to the bag's first message.
#[derive(Debug, Clone, Default)]
pub struct MessageFilter {
    /// Empty = all topics.
    pub topics: Vec<String>,
    pub start_offset_ns: u64,
    /// `None` = to the end. The window is inclusive at both ends.
    pub duration_ns: Option<u64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum LocKind {
    Chunk,
    /// A Message record outside any chunk.
    Loose,
}

#[derive(Debug, Clone)]
struct ChunkLoc {
    /// File offset of the record (opcode byte).
    offset: u64,
    /// Whole record length including the 9-byte prefix.
    length: u64,
    start_ns: u64,
    end_ns: u64,
    kind: LocKind,
    /// Channels present, if known.
    channels: Option<BTreeSet<u16>>,
    /// Message Index record offsets per channel (summary only).
    message_index_offsets: BTreeMap<u16, u64>,
    compression: String,
}

#[derive(Debug, Clone, Copy, Default)]
struct ChannelStats {
    count: u64,
    first_ns: Option<u64>,
    last_ns: Option<u64>,
}

impl ChannelStats {
    fn add(&mut self, t: u64) {
        self.count += 1;
        self.first_ns = Some(self.first_ns.map_or(t, |f| f.min(t)));
        self.last_ns = Some(self.last_ns.map_or(t, |l| l.max(t)));
    }
    fn merge(&mut self, o: &ChannelStats) {
        self.count += o.count;
        for t in [o.first_ns, o.last_ns].into_iter().flatten() {
            self.first_ns = Some(self.first_ns.map_or(t, |f| f.min(t)));
            self.last_ns = Some(self.last_ns.map_or(t, |l| l.max(t)));
        }
    }
}

/// An opened bag. Cheap to query; messages are read on demand.
#[derive(Debug)]
pub struct BagReader {
    path: PathBuf,
    file: File,
    file_size: u64,
    header: HeaderRec,
    channels: BTreeMap<u16, Arc<ChannelInfo>>,
    chunks: Vec<ChunkLoc>,
    stats: BTreeMap<u16, ChannelStats>,
    source: IndexSource,
    recovery: Option<RecoveryReport>,
    max_chunk_bytes: u64,
}

/// Largest non-chunk record (schema, channel, summary section) the reader loads.
const MAX_SMALL_RECORD_BYTES: u64 = 64 << 20;

impl BagReader {
    /// Opens in [`OpenMode::Strict`].
    pub fn open(path: impl AsRef<Path>) -> Result<Self, BagError> {
        Self::open_with(path, &ReadOptions::default())
    }

    /// Opens a `.mcap` file, or a rosbag2 directory holding exactly one `.mcap` file (what
    /// rosbags and `ros2 bag record -s mcap` produce).
    pub fn open_with(path: impl AsRef<Path>, opts: &ReadOptions) -> Result<Self, BagError> {
        let path = resolve_bag_path(path.as_ref())?;
        let io = |source| BagError::Io { path: path.clone(), source };
        let file = File::open(&path).map_err(io)?;
        let file_size = file.metadata().map_err(io)?.len();
        let mut r = BagReader {
            path,
            file,
            file_size,
            header: HeaderRec { profile: String::new(), library: String::new() },
            channels: BTreeMap::new(),
            chunks: Vec::new(),
            stats: BTreeMap::new(),
            source: IndexSource::LinearScan,
            recovery: None,
            max_chunk_bytes: opts.max_chunk_bytes,
        };
        let data_start = r.read_start()?;
        match opts.mode {
            OpenMode::Strict => r.index_strict(data_start)?,
            OpenMode::Recover => r.scan(data_start, false)?,
            OpenMode::Auto => {
                if let Err(e) = r.index_strict(data_start) {
                    match e {
                        BagError::Io { .. } | BagError::InvalidOption { .. } => return Err(e),
                        _ => {
                            r.reset_index();
                            r.scan(data_start, false)?;
                        }
                    }
                }
            }
        }
        Ok(r)
    }

    fn reset_index(&mut self) {
        self.channels.clear();
        self.chunks.clear();
        self.stats.clear();
        self.recovery = None;
    }

    fn index_strict(&mut self, data_start: u64) -> Result<(), BagError> {
        if !self.read_summary()? {
            self.reset_index();
            self.scan(data_start, true)?;
        }
        Ok(())
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn profile(&self) -> &str {
        &self.header.profile
    }

    pub fn library(&self) -> &str {
        &self.header.library
    }

    /// Channels by id.
    pub fn channels(&self) -> impl Iterator<Item = &Arc<ChannelInfo>> {
        self.channels.values()
    }

    /// Set when the index came from a recovery scan.
    pub fn recovery(&self) -> Option<&RecoveryReport> {
        self.recovery.as_ref()
    }

    /// Log time of the first message, if any.
    pub fn start_ns(&self) -> Option<u64> {
        self.stats.values().filter_map(|s| s.first_ns).min()
    }

    /// Log time of the last message, if any.
    pub fn end_ns(&self) -> Option<u64> {
        self.stats.values().filter_map(|s| s.last_ns).max()
    }

    /// Topics, types, counts, rates, times, size, compression, chunk count.
    pub fn info(&self) -> BagInfo {
        let mut topics = Vec::new();
        for (id, ch) in &self.channels {
            let s = self.stats.get(id).copied().unwrap_or_default();
            let rate_hz = match (s.first_ns, s.last_ns) {
                (Some(a), Some(b)) if s.count >= 2 && b > a => {
                    Some((s.count - 1) as f64 / ((b - a) as f64 * 1e-9))
                }
                _ => None,
            };
            topics.push(TopicInfo {
                topic: ch.topic.clone(),
                type_name: ch.type_name.clone(),
                type_hash: ch.type_hash.clone(),
                message_encoding: ch.message_encoding.clone(),
                schema_encoding: ch.schema_encoding.clone(),
                message_count: s.count,
                first_ns: s.first_ns,
                last_ns: s.last_ns,
                rate_hz,
            });
        }
        topics.sort_by(|a, b| a.topic.cmp(&b.topic));
        let start_ns = self.start_ns();
        let end_ns = self.end_ns();
        let compression: BTreeSet<String> =
            self.chunks.iter().filter(|c| c.kind == LocKind::Chunk).map(|c| c.compression.clone()).collect();
        BagInfo {
            path: self.path.clone(),
            file_size_bytes: self.file_size,
            profile: self.header.profile.clone(),
            library: self.header.library.clone(),
            message_count: self.stats.values().map(|s| s.count).sum(),
            start_ns,
            end_ns,
            duration_ns: match (start_ns, end_ns) {
                (Some(a), Some(b)) => b.saturating_sub(a),
                _ => 0,
            },
            chunk_count: self.chunks.iter().filter(|c| c.kind == LocKind::Chunk).count() as u64,
            compression: compression.into_iter().collect(),
            index_source: self.source,
            recovered: self.recovery.is_some(),
            recovery: self.recovery.clone(),
            topics,
        }
    }

    /// Messages matching `filter`, in log-time order (ties in file order).
    pub fn messages(&self, filter: &MessageFilter) -> Messages<'_> {
        let channels: Option<BTreeSet<u16>> = if filter.topics.is_empty() {
            None
        } else {
            Some(
                self.channels
                    .values()
                    .filter(|c| filter.topics.iter().any(|t| *t == c.topic))
                    .map(|c| c.id)
                    .collect(),
            )
        };
        let base = self.start_ns().unwrap_or(0);
        let t_lo = base.saturating_add(filter.start_offset_ns);
        let t_hi = filter.duration_ns.map_or(u64::MAX, |d| t_lo.saturating_add(d));
        let mut order: Vec<usize> = (0..self.chunks.len())
            .filter(|&i| {
                let c = &self.chunks[i];
                let time_ok = c.end_ns >= t_lo && c.start_ns <= t_hi;
                let chan_ok = match (&channels, &c.channels) {
                    (Some(want), Some(have)) => !want.is_disjoint(have),
                    _ => true,
                };
                time_ok && chan_ok
            })
            .collect();
        order.sort_by_key(|&i| (self.chunks[i].start_ns, self.chunks[i].offset));
        Messages {
            reader: self,
            order,
            next_chunk: 0,
            heap: BinaryHeap::new(),
            insert_seq: 0,
            channels,
            t_lo,
            t_hi,
            failed: false,
        }
    }

    // ---- low-level I/O ---------------------------------------------------------------

    fn read_at(&self, offset: u64, len: u64) -> Result<Vec<u8>, BagError> {
        if offset.checked_add(len).is_none_or(|end| end > self.file_size) {
            return Err(BagError::Truncated {
                offset,
                reason: format!("{len} bytes expected here"),
                file_size_bytes: self.file_size,
            });
        }
        let len_usize = usize::try_from(len)
            .map_err(|_| BagError::corrupt(offset, format!("length {len} does not fit memory")))?;
        let mut buf = vec![0u8; len_usize];
        read_exact_at(&self.file, &mut buf, offset).map_err(|source| {
            if source.kind() == std::io::ErrorKind::UnexpectedEof {
                BagError::Truncated {
                    offset,
                    reason: "file shrank while reading".into(),
                    file_size_bytes: self.file_size,
                }
            } else {
                BagError::Io { path: self.path.clone(), source }
            }
        })?;
        Ok(buf)
    }

    /// Reads the 9-byte record prefix at `offset`; checks the content fits the file.
    fn read_prefix(&self, offset: u64) -> Result<(u8, u64), BagError> {
        let p = self.read_at(offset, RECORD_PREFIX_LEN)?;
        let opcode = p[0];
        let mut l = [0u8; 8];
        l.copy_from_slice(&p[1..9]);
        let len = u64::from_le_bytes(l);
        let avail = self.file_size - offset - RECORD_PREFIX_LEN;
        if len > avail {
            let hint = if opcode == op::CHUNK && len == u64::MAX {
                " (an unfinished chunk: the writer stopped while writing it)"
            } else {
                ""
            };
            return Err(BagError::Truncated {
                offset,
                reason: format!(
                    "record opcode 0x{opcode:02x} claims {len} content bytes but only {avail} \
                     remain{hint}"
                ),
                file_size_bytes: self.file_size,
            });
        }
        Ok((opcode, len))
    }

    /// Checks both magics' start and the Header record; returns the data section's first offset.
    fn read_start(&mut self) -> Result<u64, BagError> {
        if self.file_size < MAGIC.len() as u64 {
            return Err(BagError::Truncated {
                offset: 0,
                reason: "file is shorter than the MCAP magic".into(),
                file_size_bytes: self.file_size,
            });
        }
        let magic = self.read_at(0, MAGIC.len() as u64)?;
        if magic != MAGIC {
            return Err(BagError::corrupt(0, format!("not an MCAP file: starts with {magic:02x?}")));
        }
        let at = MAGIC.len() as u64;
        let (opcode, len) = self.read_prefix(at)?;
        if opcode != op::HEADER {
            return Err(BagError::corrupt(
                at,
                format!("expected Header record (0x01), found opcode 0x{opcode:02x}"),
            ));
        }
        if len > MAX_SMALL_RECORD_BYTES {
            return Err(BagError::corrupt(at, format!("Header record of {len} bytes")));
        }
        let body = self.read_at(at + RECORD_PREFIX_LEN, len)?;
        self.header = format::parse_header(&body, at + RECORD_PREFIX_LEN)?;
        Ok(at + RECORD_PREFIX_LEN + len)
    }

    // ---- summary path ------------------------------------------------------------------

    /// Builds the index from the summary. `Ok(false)` when the file has no usable summary
    /// (summary_start = 0, or one without statistics/chunk indexes) and must be scanned.
    fn read_summary(&mut self) -> Result<bool, BagError> {
        let tail_len = FOOTER_RECORD_LEN + MAGIC.len() as u64;
        let footer_at = match self.file_size.checked_sub(tail_len) {
            Some(f) if f >= MAGIC.len() as u64 => f,
            _ => {
                return Err(BagError::Truncated {
                    offset: self.file_size,
                    reason: "file is too short to hold a Footer and end magic".into(),
                    file_size_bytes: self.file_size,
                });
            }
        };
        let tail = self.read_at(footer_at, tail_len)?;
        if tail[FOOTER_RECORD_LEN as usize..] != MAGIC {
            return Err(BagError::Truncated {
                offset: self.file_size - MAGIC.len() as u64,
                reason: "no end magic: the file is truncated or its writer did not finish".into(),
                file_size_bytes: self.file_size,
            });
        }
        let mut l = [0u8; 8];
        l.copy_from_slice(&tail[1..9]);
        if tail[0] != op::FOOTER || u64::from_le_bytes(l) != 20 {
            return Err(BagError::corrupt(
                footer_at,
                "end magic present but no 20-byte Footer record before it",
            ));
        }
        let footer = format::parse_footer(&tail[9..29], footer_at + RECORD_PREFIX_LEN)?;
        if footer.summary_start == 0 {
            return Ok(false);
        }
        if footer.summary_start < MAGIC.len() as u64 || footer.summary_start > footer_at {
            return Err(BagError::corrupt(
                footer_at,
                format!("Footer summary_start {} lies outside the file body", footer.summary_start),
            ));
        }
        let summary_len = footer_at - footer.summary_start;
        if summary_len > MAX_SMALL_RECORD_BYTES.max(self.max_chunk_bytes) {
            return Err(BagError::corrupt(
                footer.summary_start,
                format!("summary section of {summary_len} bytes is implausibly large"),
            ));
        }
        let summary = self.read_at(footer.summary_start, summary_len)?;
        if footer.summary_crc != 0 {
            // Spec: CRC over the summary section and the footer up to summary_crc.
            let mut h = crc32fast::Hasher::new();
            h.update(&summary);
            h.update(&tail[..FOOTER_RECORD_LEN as usize - 4]);
            let crc = h.finalize();
            if crc != footer.summary_crc {
                return Err(BagError::corrupt(
                    footer.summary_start,
                    format!(
                        "summary CRC mismatch: footer says 0x{:08x}, computed 0x{crc:08x}",
                        footer.summary_crc
                    ),
                ));
            }
        }
        let mut schemas = BTreeMap::new();
        let mut channel_recs = Vec::new();
        let mut statistics = None;
        let mut chunk_indexes = Vec::new();
        let base = footer.summary_start;
        for rec in RecordIter::new(&summary, base, "summary") {
            let rec = rec?;
            let body = &summary[rec.content.clone()];
            let at = base + rec.content.start as u64;
            match rec.opcode {
                op::SCHEMA => {
                    let s = format::parse_schema(body, at)?;
                    schemas.insert(s.id, s);
                }
                op::CHANNEL => channel_recs.push(format::parse_channel(body, at)?),
                op::STATISTICS => statistics = Some(format::parse_statistics(body, at)?),
                op::CHUNK_INDEX => {
                    chunk_indexes.push((at, format::parse_chunk_index(body, at)?));
                }
                _ => {}
            }
        }
        let Some(statistics) = statistics else {
            return Ok(false);
        };
        if chunk_indexes.is_empty() && statistics.message_count > 0 {
            // Messages outside chunks are not indexed by the summary.
            return Ok(false);
        }
        for c in channel_recs {
            let info = channel_info(c, &schemas);
            self.channels.insert(info.id, Arc::new(info));
        }
        for (at, ci) in chunk_indexes {
            let end = ci.chunk_start_offset.checked_add(ci.chunk_length);
            if ci.chunk_start_offset < MAGIC.len() as u64
                || end.is_none_or(|e| e > footer.summary_start)
                || ci.chunk_length < RECORD_PREFIX_LEN
            {
                return Err(BagError::corrupt(
                    at,
                    format!(
                        "Chunk Index points at {}+{} bytes, outside the data section",
                        ci.chunk_start_offset, ci.chunk_length
                    ),
                ));
            }
            let channels = if ci.message_index_offsets.is_empty() {
                None
            } else {
                Some(ci.message_index_offsets.keys().copied().collect())
            };
            self.chunks.push(ChunkLoc {
                offset: ci.chunk_start_offset,
                length: ci.chunk_length,
                start_ns: ci.message_start_time,
                end_ns: ci.message_end_time,
                kind: LocKind::Chunk,
                channels,
                message_index_offsets: ci.message_index_offsets,
                compression: ci.compression,
            });
        }
        self.chunks.sort_by_key(|c| (c.start_ns, c.offset));
        for (&id, &count) in &statistics.channel_message_counts {
            if count == 0 {
                continue;
            }
            let (first, last) = self.channel_time_bounds(id, &statistics)?;
            self.stats.insert(id, ChannelStats { count, first_ns: Some(first), last_ns: Some(last) });
        }
        self.source = IndexSource::Summary;
        Ok(true)
    }

    /// First and last log time of a channel from the Message Index records of the chunks that
    /// hold it (a few small reads), falling back to chunk or file bounds if a writer did not
    /// emit message indexes.
    fn channel_time_bounds(&self, id: u16, stats: &format::StatisticsRec) -> Result<(u64, u64), BagError> {
        let holding: Vec<&ChunkLoc> =
            self.chunks.iter().filter(|c| c.channels.as_ref().is_none_or(|s| s.contains(&id))).collect();
        if holding.is_empty() {
            return Ok((stats.message_start_time, stats.message_end_time));
        }
        let mut first: Option<u64> = None;
        // Sorted by start: once a chunk starts after the best first time, none can beat it.
        for c in &holding {
            if first.is_some_and(|f| c.start_ns > f) {
                break;
            }
            let t = match self.index_bounds(c, id)? {
                Some((a, _)) => a,
                None => c.start_ns,
            };
            first = Some(first.map_or(t, |f| f.min(t)));
        }
        let mut by_end = holding.clone();
        by_end.sort_by_key(|c| Reverse(c.end_ns));
        let mut last: Option<u64> = None;
        for c in &by_end {
            if last.is_some_and(|l| c.end_ns < l) {
                break;
            }
            let t = match self.index_bounds(c, id)? {
                Some((_, b)) => b,
                None => c.end_ns,
            };
            last = Some(last.map_or(t, |l| l.max(t)));
        }
        Ok((first.unwrap_or(0), last.unwrap_or(0)))
    }

    fn index_bounds(&self, c: &ChunkLoc, id: u16) -> Result<Option<(u64, u64)>, BagError> {
        let Some(&at) = c.message_index_offsets.get(&id) else {
            return Ok(None);
        };
        let (opcode, len) = self.read_prefix(at)?;
        if opcode != op::MESSAGE_INDEX || len > MAX_SMALL_RECORD_BYTES {
            return Err(BagError::corrupt(
                at,
                format!("expected Message Index record, found opcode 0x{opcode:02x} len {len}"),
            ));
        }
        let body = self.read_at(at + RECORD_PREFIX_LEN, len)?;
        let (ch, bounds) = format::parse_message_index_bounds(&body, at + RECORD_PREFIX_LEN)?;
        if ch != id {
            return Err(BagError::corrupt(
                at,
                format!("Message Index for channel {ch} where channel {id} was indexed"),
            ));
        }
        Ok(bounds)
    }

    // ---- linear scan -------------------------------------------------------------------

    /// Walks the data section. `strict`: any problem is an error. Otherwise stop at the first
    /// broken framing, skip damaged chunks, and record a [`RecoveryReport`].
    fn scan(&mut self, data_start: u64, strict: bool) -> Result<(), BagError> {
        let mut schemas: BTreeMap<u16, SchemaRec> = BTreeMap::new();
        let mut report = RecoveryReport { valid_bytes: data_start, ..RecoveryReport::default() };
        let mut pos = data_start;
        let stop: Option<BagError> = loop {
            if pos == self.file_size {
                break Some(BagError::Truncated {
                    offset: pos,
                    reason: "file ends without a Footer record".into(),
                    file_size_bytes: self.file_size,
                });
            }
            let (opcode, len) = match self.read_prefix(pos) {
                Ok(p) => p,
                Err(e) => break Some(e),
            };
            if opcode == 0 || (0x10..0x80).contains(&opcode) {
                break Some(BagError::corrupt(pos, format!("invalid record opcode 0x{opcode:02x}")));
            }
            let content_at = pos + RECORD_PREFIX_LEN;
            let record_end = content_at + len;
            match opcode {
                op::CHUNK => match self.scan_chunk(pos, len, &mut schemas) {
                    Ok((loc, chunk_stats)) => {
                        for (id, s) in chunk_stats {
                            self.stats.entry(id).or_default().merge(&s);
                            report.messages_recovered += s.count;
                        }
                        self.chunks.push(loc);
                        report.chunks_recovered += 1;
                    }
                    Err(BagError::Io { path, source }) => {
                        return Err(BagError::Io { path, source });
                    }
                    Err(e) => {
                        if strict {
                            return Err(e);
                        }
                        report.skipped_chunks.push(ScanIssue { offset: pos, reason: e.to_string() });
                    }
                },
                op::SCHEMA | op::CHANNEL | op::MESSAGE | op::FOOTER => {
                    if len > MAX_SMALL_RECORD_BYTES.max(self.max_chunk_bytes) {
                        break Some(BagError::corrupt(
                            pos,
                            format!("record opcode 0x{opcode:02x} of {len} bytes is too large"),
                        ));
                    }
                    let body = match self.read_at(content_at, len) {
                        Ok(b) => b,
                        Err(e) => break Some(e),
                    };
                    let r = match opcode {
                        op::SCHEMA => format::parse_schema(&body, content_at).map(|s| {
                            schemas.insert(s.id, s);
                        }),
                        op::CHANNEL => format::parse_channel(&body, content_at).map(|c| {
                            self.add_scanned_channel(c, &schemas);
                        }),
                        op::MESSAGE => self.scan_loose_message(pos, len, &body, content_at),
                        _ => format::parse_footer(&body, content_at).map(|_| ()),
                    };
                    if let Err(e) = r {
                        break Some(e);
                    }
                    if opcode == op::FOOTER {
                        let end_ok = self.read_at(record_end, MAGIC.len() as u64).is_ok_and(|m| m == MAGIC);
                        if end_ok {
                            report.valid_bytes = record_end + MAGIC.len() as u64;
                            break None;
                        }
                        break Some(BagError::corrupt(record_end, "Footer is not followed by the end magic"));
                    }
                }
                _ => {}
            }
            report.valid_bytes = record_end;
            pos = record_end;
        };
        for loc in &mut self.chunks {
            loc.channels.get_or_insert_with(BTreeSet::new);
        }
        self.chunks.sort_by_key(|c| (c.start_ns, c.offset));
        self.source = IndexSource::LinearScan;
        if strict {
            if let Some(e) = stop {
                return Err(e);
            }
            return Ok(());
        }
        report.stopped_at = stop
            .map(|e| ScanIssue { offset: e.offset().unwrap_or(report.valid_bytes), reason: e.to_string() });
        self.recovery = Some(report);
        Ok(())
    }

    fn add_scanned_channel(&mut self, c: ChannelRec, schemas: &BTreeMap<u16, SchemaRec>) {
        let info = channel_info(c, schemas);
        self.channels.entry(info.id).or_insert_with(|| Arc::new(info));
    }

    fn scan_loose_message(
        &mut self,
        pos: u64,
        len: u64,
        body: &[u8],
        content_at: u64,
    ) -> Result<(), BagError> {
        let m = format::parse_message(body, 0..body.len(), content_at)?;
        if !self.channels.contains_key(&m.channel_id) {
            return Err(BagError::corrupt(pos, format!("Message for unknown channel {}", m.channel_id)));
        }
        self.stats.entry(m.channel_id).or_default().add(m.log_time);
        self.chunks.push(ChunkLoc {
            offset: pos,
            length: RECORD_PREFIX_LEN + len,
            start_ns: m.log_time,
            end_ns: m.log_time,
            kind: LocKind::Loose,
            channels: Some(BTreeSet::from([m.channel_id])),
            message_index_offsets: BTreeMap::new(),
            compression: String::new(),
        });
        Ok(())
    }

    /// Decodes a whole chunk; nothing is committed unless every record in it is valid.
    fn scan_chunk(
        &mut self,
        pos: u64,
        len: u64,
        schemas: &mut BTreeMap<u16, SchemaRec>,
    ) -> Result<(ChunkLoc, BTreeMap<u16, ChannelStats>), BagError> {
        if len > self.max_chunk_bytes {
            return Err(BagError::corrupt(
                pos,
                format!("chunk of {len} bytes exceeds the reader limit {}", self.max_chunk_bytes),
            ));
        }
        let content_at = pos + RECORD_PREFIX_LEN;
        let body = self.read_at(content_at, len)?;
        let chunk = format::parse_chunk(&body, content_at)?;
        let records =
            format::decompress_chunk(&chunk, &body[chunk.records.clone()], pos, self.max_chunk_bytes)?;
        let mut new_schemas = Vec::new();
        let mut new_channels = Vec::new();
        let mut stats: BTreeMap<u16, ChannelStats> = BTreeMap::new();
        let in_chunk = |e: BagError| chunk_inner_error(pos, e);
        for rec in RecordIter::new(&records, 0, "chunk records") {
            let rec = rec.map_err(in_chunk)?;
            let b = &records[rec.content.clone()];
            match rec.opcode {
                op::SCHEMA => new_schemas.push(format::parse_schema(b, 0).map_err(in_chunk)?),
                op::CHANNEL => new_channels.push(format::parse_channel(b, 0).map_err(in_chunk)?),
                op::MESSAGE => {
                    let m = format::parse_message(&records, rec.content.clone(), 0).map_err(in_chunk)?;
                    let known = self.channels.contains_key(&m.channel_id)
                        || new_channels.iter().any(|c| c.id == m.channel_id);
                    if !known {
                        return Err(BagError::corrupt(
                            pos,
                            format!("chunk holds a message for unknown channel {}", m.channel_id),
                        ));
                    }
                    stats.entry(m.channel_id).or_default().add(m.log_time);
                }
                _ => {}
            }
        }
        for s in new_schemas {
            schemas.insert(s.id, s);
        }
        for c in new_channels {
            self.add_scanned_channel(c, schemas);
        }
        let (start_ns, end_ns) = stats.values().fold((u64::MAX, 0), |(a, b), s| {
            (a.min(s.first_ns.unwrap_or(u64::MAX)), b.max(s.last_ns.unwrap_or(0)))
        });
        let (start_ns, end_ns) = if stats.is_empty() {
            (chunk.message_start_time, chunk.message_end_time)
        } else {
            (start_ns, end_ns)
        };
        Ok((
            ChunkLoc {
                offset: pos,
                length: RECORD_PREFIX_LEN + len,
                start_ns,
                end_ns,
                kind: LocKind::Chunk,
                channels: Some(stats.keys().copied().collect()),
                message_index_offsets: BTreeMap::new(),
                compression: chunk.compression,
            },
            stats,
        ))
    }

    /// Loads one indexed location and returns its records buffer plus message headers.
    fn load(&self, loc: &ChunkLoc) -> Result<(Arc<Vec<u8>>, Vec<format::MessageRec>), BagError> {
        if loc.length > self.max_chunk_bytes.saturating_add(RECORD_PREFIX_LEN) {
            return Err(BagError::corrupt(
                loc.offset,
                format!("record of {} bytes exceeds the reader limit", loc.length),
            ));
        }
        let (opcode, len) = self.read_prefix(loc.offset)?;
        let expected = match loc.kind {
            LocKind::Chunk => op::CHUNK,
            LocKind::Loose => op::MESSAGE,
        };
        if opcode != expected || RECORD_PREFIX_LEN + len != loc.length {
            return Err(BagError::corrupt(
                loc.offset,
                format!(
                    "index expects opcode 0x{expected:02x} of {} bytes here, found opcode \
                     0x{opcode:02x} of {} bytes",
                    loc.length,
                    RECORD_PREFIX_LEN + len
                ),
            ));
        }
        let content_at = loc.offset + RECORD_PREFIX_LEN;
        let body = self.read_at(content_at, len)?;
        match loc.kind {
            LocKind::Loose => {
                let m = format::parse_message(&body, 0..body.len(), content_at)?;
                Ok((Arc::new(body), vec![m]))
            }
            LocKind::Chunk => {
                let chunk = format::parse_chunk(&body, content_at)?;
                // `records` is a range of `buf`; uncompressed chunks are used in place, which
                // saves a copy of every frame on the play path.
                let (buf, records) = if chunk.compression.is_empty() {
                    check_plain_chunk(&chunk, &body[chunk.records.clone()], loc.offset)?;
                    let r = chunk.records.clone();
                    (body, r)
                } else {
                    let out = format::decompress_chunk(
                        &chunk,
                        &body[chunk.records.clone()],
                        loc.offset,
                        self.max_chunk_bytes,
                    )?;
                    let r = 0..out.len();
                    (out, r)
                };
                let off = records.start;
                let mut msgs = Vec::new();
                for rec in RecordIter::new(&buf[records.clone()], 0, "chunk records") {
                    let rec = rec.map_err(|e| chunk_inner_error(loc.offset, e))?;
                    if rec.opcode == op::MESSAGE {
                        let content = off + rec.content.start..off + rec.content.end;
                        let m = format::parse_message(&buf, content, 0)
                            .map_err(|e| chunk_inner_error(loc.offset, e))?;
                        msgs.push(m);
                    }
                }
                Ok((Arc::new(buf), msgs))
            }
        }
    }
}

fn resolve_bag_path(path: &Path) -> Result<PathBuf, BagError> {
    if !path.is_dir() {
        return Ok(path.to_path_buf());
    }
    let entries =
        std::fs::read_dir(path).map_err(|source| BagError::Io { path: path.to_path_buf(), source })?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    files.sort();
    match files.len() {
        1 => Ok(files.swap_remove(0)),
        n => Err(BagError::InvalidOption {
            name: "path",
            reason: format!(
                "directory {} holds {n} .mcap files; pass one of them (split bags are not \
                 merged)",
                path.display()
            ),
        }),
    }
}

fn check_plain_chunk(chunk: &format::ChunkRec, r: &[u8], offset: u64) -> Result<(), BagError> {
    if r.len() as u64 != chunk.uncompressed_size {
        return Err(BagError::corrupt(
            offset,
            format!("uncompressed chunk holds {} bytes but declares {}", r.len(), chunk.uncompressed_size),
        ));
    }
    if chunk.uncompressed_crc != 0 {
        let crc = crc32fast::hash(r);
        if crc != chunk.uncompressed_crc {
            return Err(BagError::corrupt(
                offset,
                format!("chunk CRC mismatch: stored 0x{:08x}, computed 0x{crc:08x}", chunk.uncompressed_crc),
            ));
        }
    }
    Ok(())
}

/// Offsets inside decompressed chunk records are not file offsets: report the chunk's offset
/// and keep the inner position in the text.
fn chunk_inner_error(chunk_offset: u64, e: BagError) -> BagError {
    match e {
        BagError::Corrupt { offset, reason } => {
            BagError::corrupt(chunk_offset, format!("inside chunk (byte {offset} of its records): {reason}"))
        }
        other => other,
    }
}

fn channel_info(c: ChannelRec, schemas: &BTreeMap<u16, SchemaRec>) -> ChannelInfo {
    let (type_name, schema_encoding, schema_text) = match schemas.get(&c.schema_id) {
        Some(s) => (s.name.clone(), s.encoding.clone(), String::from_utf8_lossy(&s.data).into_owned()),
        None => (String::new(), String::new(), String::new()),
    };
    let type_hash = c.metadata.get(META_TYPE_HASH).filter(|h| !h.is_empty()).cloned();
    ChannelInfo {
        id: c.id,
        topic: c.topic,
        type_name,
        schema_encoding,
        schema_text,
        message_encoding: c.message_encoding,
        metadata: c.metadata,
        type_hash,
    }
}

#[cfg(unix)]
fn read_exact_at(file: &File, buf: &mut [u8], offset: u64) -> std::io::Result<()> {
    use std::os::unix::fs::FileExt;
    file.read_exact_at(buf, offset)
}

#[cfg(windows)]
fn read_exact_at(file: &File, mut buf: &mut [u8], mut offset: u64) -> std::io::Result<()> {
    use std::os::windows::fs::FileExt;
    while !buf.is_empty() {
        match file.seek_read(buf, offset) {
            Ok(0) => return Err(std::io::ErrorKind::UnexpectedEof.into()),
            Ok(n) => {
                buf = &mut buf[n..];
                offset += n as u64;
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

struct Pending {
    log_time_ns: u64,
    insert_seq: u64,
    channel_id: u16,
    sequence: u32,
    publish_time_ns: u64,
    buf: Arc<Vec<u8>>,
    range: Range<usize>,
}

impl PartialEq for Pending {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == Ordering::Equal
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Pending {
    /// Reversed so `BinaryHeap` (a max-heap) pops the earliest message first.
    fn cmp(&self, o: &Self) -> Ordering {
        (o.log_time_ns, o.insert_seq).cmp(&(self.log_time_ns, self.insert_seq))
    }
}

/// Iterator returned by [`BagReader::messages`]. Holds only the chunks whose messages are
/// still pending (chunks overlapping in time are merged through a heap).
pub struct Messages<'r> {
    reader: &'r BagReader,
    order: Vec<usize>,
    next_chunk: usize,
    heap: BinaryHeap<Pending>,
    insert_seq: u64,
    channels: Option<BTreeSet<u16>>,
    t_lo: u64,
    t_hi: u64,
    failed: bool,
}

impl Messages<'_> {
    fn load_next_chunk(&mut self) -> Result<(), BagError> {
        let loc = &self.reader.chunks[self.order[self.next_chunk]];
        self.next_chunk += 1;
        let (buf, msgs) = self.reader.load(loc)?;
        for m in msgs {
            if m.log_time < self.t_lo || m.log_time > self.t_hi {
                continue;
            }
            if self.channels.as_ref().is_some_and(|c| !c.contains(&m.channel_id)) {
                continue;
            }
            if !self.reader.channels.contains_key(&m.channel_id) {
                return Err(BagError::corrupt(
                    loc.offset,
                    format!("message for unknown channel {}", m.channel_id),
                ));
            }
            self.heap.push(Pending {
                log_time_ns: m.log_time,
                insert_seq: self.insert_seq,
                channel_id: m.channel_id,
                sequence: m.sequence,
                publish_time_ns: m.publish_time,
                buf: buf.clone(),
                range: m.data,
            });
            self.insert_seq += 1;
        }
        Ok(())
    }
}

impl Iterator for Messages<'_> {
    type Item = Result<BagMessage, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        loop {
            let more = self.next_chunk < self.order.len();
            let must_load = more
                && match self.heap.peek() {
                    None => true,
                    Some(p) => self.reader.chunks[self.order[self.next_chunk]].start_ns <= p.log_time_ns,
                };
            if !must_load {
                break;
            }
            if let Err(e) = self.load_next_chunk() {
                self.failed = true;
                return Some(Err(e));
            }
        }
        let p = self.heap.pop()?;
        let channel = self.reader.channels.get(&p.channel_id)?.clone();
        Some(Ok(BagMessage {
            channel,
            sequence: p.sequence,
            log_time_ns: p.log_time_ns,
            publish_time_ns: p.publish_time_ns,
            data: Payload { buf: p.buf, range: p.range },
        }))
    }
}
