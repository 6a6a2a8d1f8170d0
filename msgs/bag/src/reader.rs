//! `BagReader`: opens MCAP bags (ours, rosbag2's, the Python `mcap`/`rosbags` writers'),
//! answers `info()` and iterates messages in log-time order with topic/time filters.
//!
//! Two ways to build the index, and why:
//! - **Summary** (normal case): the footer points at the summary section; its Schema, Channel,
//!   Statistics and Chunk Index records give everything without touching the data section, so
//!   `info` on a 50 GB bag reads a few kilobytes.
//! - **Linear scan** (`crate::scan`): used when a file has no summary, and always in recovery
//!   mode. Records are walked from the header; every chunk is decompressed and CRC-checked, so
//!   a chunk counts only if it is intact. In recovery mode the walk does not stop at damage:
//!   it names what is wrong (truncated, corrupt length, CRC mismatch, bad opcode) and where,
//!   then resynchronises on the next valid chunk — located by an intact summary's chunk index,
//!   or by scanning forward for a chunk header whose length fields add up and whose CRC
//!   matches. A killed writer's unfinished last chunk (length still the placeholder
//!   `u64::MAX`) is where such a scan ends. [`crate::verify`] runs the same walk and reports
//!   every chunk's state.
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

use crate::format::{
    self, ChannelRec, FOOTER_RECORD_LEN, HeaderRec, MAGIC, RECORD_PREFIX_LEN, RecordIter, SchemaRec, op,
};
use crate::scan::{self, ScanMode, ScanOutput};
use crate::writer::META_TYPE_HASH;
use crate::{BagError, DamageKind};

/// How to build the index.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OpenMode {
    /// The file must be complete and consistent; any damage is an error naming the offset.
    #[default]
    Strict,
    /// Scan linearly, keep every intact chunk, step over damage (resynchronising on the next
    /// valid chunk, located through the summary's chunk index where the file still has one, or
    /// by scanning for the next chunk header) and report what was damaged and where. For
    /// killed recordings and damaged files.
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

/// Where and why a scan stopped or stepped over something.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ScanIssue {
    /// File offset of the damaged record or field.
    pub offset: u64,
    /// What is wrong, for programs.
    pub kind: DamageKind,
    /// What is wrong, for people.
    pub reason: String,
    /// Where the scan carried on after this damage (the next valid record), if it did.
    pub resumed_at: Option<u64>,
}

impl ScanIssue {
    pub(crate) fn new(offset: u64, kind: DamageKind, reason: impl Into<String>) -> Self {
        Self { offset, kind, reason: reason.into(), resumed_at: None }
    }

    /// The issue an error about file content describes (`None` for I/O and option errors).
    pub(crate) fn from_error(e: &BagError, fallback_offset: u64) -> Option<Self> {
        let kind = e.damage_kind()?;
        Some(Self::new(e.offset().unwrap_or(fallback_offset), kind, e.detail()))
    }
}

impl fmt::Display for ScanIssue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "byte {}: {}", self.offset, self.reason)?;
        if let Some(r) = self.resumed_at {
            write!(f, " (resumed at byte {r})")?;
        }
        Ok(())
    }
}

/// Outcome of a recovery scan.
#[derive(Debug, Clone, PartialEq, Eq, Default, serde::Serialize)]
pub struct RecoveryReport {
    /// `None` when the scan reached the Footer: the file ends as a complete bag. Otherwise the
    /// damage (or the end of the file) after which no valid record follows.
    pub stopped_at: Option<ScanIssue>,
    /// Damage the scan stepped over, in file order: each with its kind and offset and where
    /// the scan resumed.
    pub damage: Vec<ScanIssue>,
    pub chunks_recovered: u64,
    pub messages_recovered: u64,
    /// Messages in intact chunks on channels whose Channel record was lost with the damage
    /// (neither an intact chunk nor an intact summary holds it): they have no topic or type,
    /// so they are counted here and not returned.
    pub messages_orphaned: u64,
    /// Bytes the scan could not use: damaged records and what it stepped over to resynchronise.
    pub bytes_skipped: u64,
    /// Bytes from the start of the file up to the end of the last good record.
    pub valid_bytes: u64,
    /// The summary section at the end was intact (its CRC matched, or it carries none) and lent
    /// its channels and chunk index to the scan.
    pub summary_used: bool,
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
                None if r.damage.is_empty() => writeln!(f, "Recovered:   file is complete")?,
                None => writeln!(
                    f,
                    "Recovered:   {} chunks, {} messages; the file ends with a valid Footer",
                    r.chunks_recovered, r.messages_recovered
                )?,
            }
            for s in &r.damage {
                writeln!(f, "Damaged:     {s}")?;
            }
            if r.messages_orphaned > 0 {
                writeln!(
                    f,
                    "Orphaned:    {} messages in intact chunks whose Channel record was lost",
                    r.messages_orphaned
                )?;
            }
            if r.damage.iter().any(|d| d.kind != DamageKind::Truncated) || r.bytes_skipped > 0 {
                writeln!(
                    f,
                    "Skipped:     {} bytes{}",
                    r.bytes_skipped,
                    if r.summary_used { " (intact summary used to locate chunks)" } else { "" }
                )?;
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
pub(crate) enum LocKind {
    Chunk,
    /// A Message record outside any chunk.
    Loose,
}

#[derive(Debug, Clone)]
pub(crate) struct ChunkLoc {
    /// File offset of the record (opcode byte).
    pub(crate) offset: u64,
    /// Whole record length including the 9-byte prefix.
    pub(crate) length: u64,
    pub(crate) start_ns: u64,
    pub(crate) end_ns: u64,
    pub(crate) kind: LocKind,
    /// Channels present, if known.
    pub(crate) channels: Option<BTreeSet<u16>>,
    /// Message Index record offsets per channel (summary only).
    pub(crate) message_index_offsets: BTreeMap<u16, u64>,
    pub(crate) compression: String,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct ChannelStats {
    pub(crate) count: u64,
    pub(crate) first_ns: Option<u64>,
    pub(crate) last_ns: Option<u64>,
}

impl ChannelStats {
    pub(crate) fn add(&mut self, t: u64) {
        self.count += 1;
        self.first_ns = Some(self.first_ns.map_or(t, |f| f.min(t)));
        self.last_ns = Some(self.last_ns.map_or(t, |l| l.max(t)));
    }
    pub(crate) fn merge(&mut self, o: &ChannelStats) {
        self.count += o.count;
        for t in [o.first_ns, o.last_ns].into_iter().flatten() {
            self.first_ns = Some(self.first_ns.map_or(t, |f| f.min(t)));
            self.last_ns = Some(self.last_ns.map_or(t, |l| l.max(t)));
        }
    }
}

/// The opened file: positioned reads of bounded size, and the facts that decide how a length
/// that runs past the end is reported.
#[derive(Debug)]
pub(crate) struct BagFile {
    pub(crate) path: PathBuf,
    file: File,
    pub(crate) size: u64,
    /// The file's last 8 bytes are the MCAP magic: its writer finished it, so a length that
    /// runs past the end is a corrupt length, not a truncation.
    pub(crate) ends_with_magic: bool,
    pub(crate) max_chunk_bytes: u64,
}

/// Largest non-chunk record (schema, channel, summary section) the reader loads.
pub(crate) const MAX_SMALL_RECORD_BYTES: u64 = 64 << 20;

impl BagFile {
    /// Opens a `.mcap` file, or the one `.mcap` file of a rosbag2 directory. An empty file is
    /// [`BagError::Empty`] in every mode: there is nothing to read or recover.
    pub(crate) fn open(path: &Path, max_chunk_bytes: u64) -> Result<Self, BagError> {
        let path = resolve_bag_path(path)?;
        let io = |source| BagError::Io { path: path.clone(), source };
        let file = File::open(&path).map_err(io)?;
        let size = file.metadata().map_err(io)?.len();
        if size == 0 {
            return Err(BagError::Empty { path });
        }
        let mut f = BagFile { path, file, size, ends_with_magic: false, max_chunk_bytes };
        if size >= 2 * MAGIC.len() as u64 {
            f.ends_with_magic = f.read_at(size - MAGIC.len() as u64, MAGIC.len() as u64)? == MAGIC;
        }
        Ok(f)
    }

    pub(crate) fn read_at(&self, offset: u64, len: u64) -> Result<Vec<u8>, BagError> {
        if offset.checked_add(len).is_none_or(|end| end > self.size) {
            return Err(BagError::Truncated {
                offset,
                reason: format!("{len} bytes expected here, {} remain", self.size.saturating_sub(offset)),
                file_size_bytes: self.size,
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
                    file_size_bytes: self.size,
                }
            } else {
                BagError::Io { path: self.path.clone(), source }
            }
        })?;
        Ok(buf)
    }

    /// The 9-byte record prefix at `offset`, unchecked.
    pub(crate) fn read_prefix_raw(&self, offset: u64) -> Result<(u8, u64), BagError> {
        if self.size.saturating_sub(offset) < RECORD_PREFIX_LEN {
            return Err(BagError::Truncated {
                offset,
                reason: format!(
                    "only {} bytes remain where a record should start",
                    self.size.saturating_sub(offset)
                ),
                file_size_bytes: self.size,
            });
        }
        let p = self.read_at(offset, RECORD_PREFIX_LEN)?;
        let mut l = [0u8; 8];
        l.copy_from_slice(&p[1..9]);
        Ok((p[0], u64::from_le_bytes(l)))
    }

    /// Reads the 9-byte record prefix at `offset`; checks the content fits the file.
    pub(crate) fn read_prefix(&self, offset: u64) -> Result<(u8, u64), BagError> {
        let (opcode, len) = self.read_prefix_raw(offset)?;
        self.check_fits(offset, opcode, len)?;
        Ok((opcode, len))
    }

    /// `Ok` if a record of `len` content bytes at `offset` fits in the file; otherwise says
    /// whether the file is truncated or the length field corrupt: in a file that ends with the
    /// magic, or with a length above anything the reader accepts, it is the length; a chunk
    /// length of `u64::MAX` is a killed writer's unfinished chunk; else the file is cut short.
    pub(crate) fn check_fits(&self, offset: u64, opcode: u8, len: u64) -> Result<(), BagError> {
        let avail = self.size.saturating_sub(offset.saturating_add(RECORD_PREFIX_LEN));
        if len <= avail {
            return Ok(());
        }
        let limit = self.record_limit(opcode);
        Err(if self.ends_with_magic {
            BagError::corrupt_length(
                offset,
                opcode,
                len,
                format!("but only {avail} bytes follow in a file that ends with the MCAP magic"),
            )
        } else if opcode == op::CHUNK && len == u64::MAX {
            BagError::Truncated {
                offset,
                reason: "an unfinished chunk: its length field is still the writer's placeholder \
                         (the writer stopped while writing it)"
                    .into(),
                file_size_bytes: self.size,
            }
        } else if len > limit {
            BagError::corrupt_length(
                offset,
                opcode,
                len,
                format!(
                    "above the reader limit of {limit} bytes for this record (and only {avail} bytes follow)"
                ),
            )
        } else {
            BagError::Truncated {
                offset,
                reason: format!(
                    "record opcode 0x{opcode:02x} claims {len} content bytes but only {avail} remain"
                ),
                file_size_bytes: self.size,
            }
        })
    }

    /// Largest content length the reader accepts for a record with this opcode.
    pub(crate) fn record_limit(&self, opcode: u8) -> u64 {
        match opcode {
            op::CHUNK | op::MESSAGE => self.max_chunk_bytes,
            // Attachments, metadata and user records are skipped, never loaded whole.
            op::ATTACHMENT | op::METADATA | 0x80..=0xff => u64::MAX,
            _ => MAX_SMALL_RECORD_BYTES,
        }
    }
}

/// An opened bag. Cheap to query; messages are read on demand.
#[derive(Debug)]
pub struct BagReader {
    f: BagFile,
    header: HeaderRec,
    channels: BTreeMap<u16, Arc<ChannelInfo>>,
    chunks: Vec<ChunkLoc>,
    stats: BTreeMap<u16, ChannelStats>,
    source: IndexSource,
    recovery: Option<RecoveryReport>,
}

impl BagReader {
    /// Opens in [`OpenMode::Strict`].
    pub fn open(path: impl AsRef<Path>) -> Result<Self, BagError> {
        Self::open_with(path, &ReadOptions::default())
    }

    /// Opens a `.mcap` file, or a rosbag2 directory holding exactly one `.mcap` file (what
    /// rosbags and `ros2 bag record -s mcap` produce).
    pub fn open_with(path: impl AsRef<Path>, opts: &ReadOptions) -> Result<Self, BagError> {
        let f = BagFile::open(path.as_ref(), opts.max_chunk_bytes)?;
        let mut r = BagReader {
            f,
            header: HeaderRec { profile: String::new(), library: String::new() },
            channels: BTreeMap::new(),
            chunks: Vec::new(),
            stats: BTreeMap::new(),
            source: IndexSource::LinearScan,
            recovery: None,
        };
        match opts.mode {
            OpenMode::Strict => r.index_strict()?,
            OpenMode::Recover => r.index_recover()?,
            OpenMode::Auto => {
                if let Err(e) = r.index_strict() {
                    match e {
                        BagError::Io { .. } | BagError::InvalidOption { .. } => return Err(e),
                        _ => {
                            r.reset_index();
                            r.index_recover()?;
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

    fn index_strict(&mut self) -> Result<(), BagError> {
        self.read_start()?;
        if !self.read_summary()? {
            self.reset_index();
            let out = scan::scan(&self.f, ScanMode::Strict)?;
            self.index_from_scan(out, true)?;
        }
        Ok(())
    }

    fn index_recover(&mut self) -> Result<(), BagError> {
        let out = scan::scan(&self.f, ScanMode::Recover)?;
        self.index_from_scan(out, false)
    }

    /// Builds the index from a linear scan. Channels are resolved only now, so a Channel record
    /// that the scan met late (the summary's copy) still names the messages of earlier chunks.
    /// `strict`: messages on unknown channels are an error; otherwise they are counted.
    fn index_from_scan(&mut self, out: ScanOutput, strict: bool) -> Result<(), BagError> {
        if let Some(h) = &out.header {
            self.header = h.clone();
        }
        let resolved = out.resolve();
        if strict && let Some(o) = resolved.orphans.first() {
            return Err(BagError::corrupt(o.offset, o.reason.clone()));
        }
        for c in resolved.channels {
            self.channels.insert(c.id, Arc::new(c));
        }
        let mut report = RecoveryReport {
            stopped_at: out.stop.clone(),
            damage: out.damage.clone(),
            valid_bytes: out.valid_bytes,
            bytes_skipped: out.bytes_skipped,
            summary_used: out.summary_used(),
            ..RecoveryReport::default()
        };
        for (loc, stats) in resolved.chunks {
            for (id, s) in &stats {
                self.stats.entry(*id).or_default().merge(s);
                report.messages_recovered += s.count;
            }
            if loc.kind == LocKind::Chunk {
                report.chunks_recovered += 1;
            }
            self.chunks.push(loc);
        }
        report.messages_orphaned = resolved.orphaned_messages;
        report.damage.extend(resolved.orphans);
        report.damage.sort_by_key(|d| d.offset);
        self.chunks.sort_by_key(|c| (c.start_ns, c.offset));
        self.source = IndexSource::LinearScan;
        if !strict {
            self.recovery = Some(report);
        }
        Ok(())
    }

    pub fn path(&self) -> &Path {
        &self.f.path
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
            path: self.f.path.clone(),
            file_size_bytes: self.f.size,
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

    // ---- summary path ------------------------------------------------------------------

    /// Checks the start magic and the Header record (strict reads).
    fn read_start(&mut self) -> Result<(), BagError> {
        if self.f.size < MAGIC.len() as u64 {
            return Err(BagError::Truncated {
                offset: 0,
                reason: "file is shorter than the MCAP magic".into(),
                file_size_bytes: self.f.size,
            });
        }
        let magic = self.f.read_at(0, MAGIC.len() as u64)?;
        if magic != MAGIC {
            return Err(BagError::corrupt(0, format!("not an MCAP file: starts with {magic:02x?}")));
        }
        let at = MAGIC.len() as u64;
        let (opcode, len) = self.f.read_prefix_raw(at)?;
        if opcode != op::HEADER {
            return Err(BagError::BadOpcode {
                offset: at,
                opcode,
                reason: "expected the Header record (0x01) after the magic".into(),
            });
        }
        self.f.check_fits(at, opcode, len)?;
        if len > MAX_SMALL_RECORD_BYTES {
            return Err(BagError::corrupt_length(at, opcode, len, "too large for a Header record"));
        }
        let body = self.f.read_at(at + RECORD_PREFIX_LEN, len)?;
        self.header = format::parse_header(&body, at + RECORD_PREFIX_LEN)?;
        Ok(())
    }

    /// Builds the index from the summary. `Ok(false)` when the file has no usable summary
    /// (summary_start = 0, or one without statistics/chunk indexes) and must be scanned.
    fn read_summary(&mut self) -> Result<bool, BagError> {
        let tail_len = FOOTER_RECORD_LEN + MAGIC.len() as u64;
        let footer_at = match self.f.size.checked_sub(tail_len) {
            Some(f) if f >= MAGIC.len() as u64 => f,
            _ => {
                return Err(BagError::Truncated {
                    offset: self.f.size,
                    reason: "file is too short to hold a Footer and end magic".into(),
                    file_size_bytes: self.f.size,
                });
            }
        };
        let tail = self.f.read_at(footer_at, tail_len)?;
        if tail[FOOTER_RECORD_LEN as usize..] != MAGIC {
            return Err(BagError::Truncated {
                offset: self.f.size - MAGIC.len() as u64,
                reason: "no end magic: the file is truncated or its writer did not finish".into(),
                file_size_bytes: self.f.size,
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
        if summary_len > MAX_SMALL_RECORD_BYTES.max(self.f.max_chunk_bytes) {
            return Err(BagError::corrupt(
                footer.summary_start,
                format!("summary section of {summary_len} bytes is implausibly large"),
            ));
        }
        let summary = self.f.read_at(footer.summary_start, summary_len)?;
        if footer.summary_crc != 0 {
            // Spec: CRC over the summary section and the footer up to summary_crc.
            let mut h = crc32fast::Hasher::new();
            h.update(&summary);
            h.update(&tail[..FOOTER_RECORD_LEN as usize - 4]);
            let crc = h.finalize();
            if crc != footer.summary_crc {
                return Err(BagError::CrcMismatch {
                    offset: footer.summary_start,
                    what: "summary",
                    stored: footer.summary_crc,
                    computed: crc,
                });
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
        let (opcode, len) = self.f.read_prefix(at)?;
        if opcode != op::MESSAGE_INDEX || len > MAX_SMALL_RECORD_BYTES {
            return Err(BagError::corrupt(
                at,
                format!("expected Message Index record, found opcode 0x{opcode:02x} len {len}"),
            ));
        }
        let body = self.f.read_at(at + RECORD_PREFIX_LEN, len)?;
        let (ch, bounds) = format::parse_message_index_bounds(&body, at + RECORD_PREFIX_LEN)?;
        if ch != id {
            return Err(BagError::corrupt(
                at,
                format!("Message Index for channel {ch} where channel {id} was indexed"),
            ));
        }
        Ok(bounds)
    }

    /// Loads one indexed location and returns its records buffer plus message headers.
    fn load(&self, loc: &ChunkLoc) -> Result<(Arc<Vec<u8>>, Vec<format::MessageRec>), BagError> {
        if loc.length > self.f.max_chunk_bytes.saturating_add(RECORD_PREFIX_LEN) {
            return Err(BagError::corrupt(
                loc.offset,
                format!("record of {} bytes exceeds the reader limit", loc.length),
            ));
        }
        let expected = match loc.kind {
            LocKind::Chunk => op::CHUNK,
            LocKind::Loose => op::MESSAGE,
        };
        let (opcode, len) = self.f.read_prefix_raw(loc.offset)?;
        if opcode != expected {
            return Err(BagError::BadOpcode {
                offset: loc.offset,
                opcode,
                reason: format!("the index expects a record with opcode 0x{expected:02x} here"),
            });
        }
        if RECORD_PREFIX_LEN.checked_add(len) != Some(loc.length) {
            return Err(BagError::corrupt_length(
                loc.offset,
                opcode,
                len,
                format!(
                    "where the index says the record has {} content bytes",
                    loc.length.saturating_sub(RECORD_PREFIX_LEN)
                ),
            ));
        }
        self.f.check_fits(loc.offset, opcode, len)?;
        let content_at = loc.offset + RECORD_PREFIX_LEN;
        let body = self.f.read_at(content_at, len)?;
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
                        self.f.max_chunk_bytes,
                    )?;
                    let r = 0..out.len();
                    (out, r)
                };
                let off = records.start;
                let mut msgs = Vec::new();
                for rec in RecordIter::new(&buf[records.clone()], 0, "chunk records") {
                    let rec = rec.map_err(|e| format::chunk_inner_error(loc.offset, e))?;
                    if rec.opcode == op::MESSAGE {
                        let content = off + rec.content.start..off + rec.content.end;
                        let m = format::parse_message(&buf, content, 0)
                            .map_err(|e| format::chunk_inner_error(loc.offset, e))?;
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
            return Err(BagError::CrcMismatch {
                offset,
                what: "chunk",
                stored: chunk.uncompressed_crc,
                computed: crc,
            });
        }
    }
    Ok(())
}

pub(crate) fn channel_info(c: ChannelRec, schemas: &BTreeMap<u16, SchemaRec>) -> ChannelInfo {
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
                if self.reader.recovery.is_some() {
                    // counted as orphaned in the recovery report
                    continue;
                }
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
