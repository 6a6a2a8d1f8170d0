//! The record walk behind recovery ([`OpenMode::Recover`](crate::OpenMode::Recover)), the
//! strict read of files without a summary, and [`verify`].
//!
//! The walk goes record by record from the Header. Each record's opcode and length are checked
//! before anything is loaded; a chunk counts only when its fields add up exactly, it
//! decompresses and its CRC matches; a Message Index must be framed exactly. Strict mode stops
//! at the first problem with an error. The other modes record the damage ([`ScanIssue`]: kind,
//! offset, reason) and resynchronise on the nearest of
//! - the next chunk offset in the summary's chunk index (the Footer at the end of the file
//!   points at the summary, so damage in the middle does not hide it), and
//! - the next offset where a chunk header's fields add up ([`format::looks_like_chunk`]), or a
//!   Data End record or a Footer followed by the end magic begins;
//!
//! and that candidate is then checked in full like any other record, so a false candidate only
//! moves the search on by a byte. After the walk, chunks in the summary's index that the walk
//! did not reach are read directly. Channel records are collected from intact chunks, the
//! summary and the data section, and resolved at the end, so messages of a chunk that follows
//! a damaged first chunk still get their topic from the summary's copy. A summary whose CRC
//! does not match lends only its chunk index (each chunk is checked anyway), never its
//! Channel records: a flipped byte in a topic would mislabel every message of that channel.
//! Intact chunks whose channels nothing intact names are counted as orphaned, not returned.
//!
//! Verify mode also checks what the fast paths trust: every Message Index entry points at a
//! message of its channel and log time, the data section CRC (Data End record) matches, and the
//! summary's chunk index and statistics agree with the chunks actually found.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};

use crate::format::{
    self, CANDIDATE_LOOKAHEAD, ChannelRec, ChunkIndexRec, FOOTER_RECORD_LEN, HeaderRec, MAGIC,
    RECORD_PREFIX_LEN, RecordIter, SchemaRec, StatisticsRec, op,
};
use crate::reader::{
    BagFile, ChannelInfo, ChannelStats, ChunkLoc, LocKind, MAX_SMALL_RECORD_BYTES, ReadOptions, ScanIssue,
    channel_info,
};
use crate::{BagError, DamageKind};

/// What the walk is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ScanMode {
    /// Any problem is an error (files without a usable summary).
    Strict,
    /// Step over damage and keep every intact chunk.
    Recover,
    /// As `Recover`, plus the index and CRC checks that only `verify` needs.
    Verify,
}

/// How far channel definitions from a source can be trusted (lower is better): from a chunk
/// or summary whose CRC matched, or only parsed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Trust {
    CrcChecked,
    Parsed,
}

/// A chunk that decoded and passed its checks.
#[derive(Debug, Clone)]
pub(crate) struct GoodChunk {
    offset: u64,
    /// Whole record, prefix included.
    length: u64,
    compression: String,
    header_start_ns: u64,
    header_end_ns: u64,
    records_len: u64,
    uncompressed_size: u64,
    stats: BTreeMap<u16, ChannelStats>,
    /// Message Index record offsets per channel (verify mode only).
    mi_offsets: BTreeMap<u16, u64>,
}

/// A Message record outside any chunk.
#[derive(Debug, Clone)]
pub(crate) struct LooseMsg {
    offset: u64,
    length: u64,
    channel_id: u16,
    log_ns: u64,
}

/// The data section CRC (the Data End record's), as `verify` found it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CrcCheck {
    /// Stored and equal to the CRC of the bytes.
    Matched,
    /// The writer stored 0 (not computed).
    NotStored,
    /// Stored and different (also listed as a problem).
    Mismatch,
    /// Not checked: damage before the Data End record, or no Data End record.
    NotChecked,
}

/// The summary section, as the scan found it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SummaryState {
    /// Present and its CRC matched.
    Intact,
    /// Present, parsed, but the writer stored no CRC for it.
    NoCrc,
    /// No summary (no Footer at the end, or a Footer that points at none).
    Absent,
    /// Present but damaged (CRC mismatch, or the Footer points outside the file).
    Damaged,
}

/// One chunk as [`verify`] found it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ChunkCheck {
    /// File offset of the Chunk record.
    pub offset: u64,
    /// Record length including its 9-byte prefix, as its length field says (which may be
    /// the damage).
    pub length_bytes: u64,
    /// Compression name (`""` = none); `None` if the chunk is damaged.
    pub compression: Option<String>,
    /// Messages in the chunk (0 if it is damaged).
    pub messages: u64,
    /// The writer stored a CRC and it matched. `false` on an intact chunk means no CRC was
    /// stored (rosbag2's default): its framing was checked, its bytes could not be.
    pub crc_checked: bool,
    /// What is wrong with it; `None` = intact.
    pub problem: Option<ScanIssue>,
}

/// What [`verify`] found: every chunk's state and every problem, with offsets.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct VerifyReport {
    pub path: PathBuf,
    pub file_size_bytes: u64,
    /// Every chunk the scan met, in file order.
    pub chunks: Vec<ChunkCheck>,
    pub chunks_intact: u64,
    /// Messages in intact chunks (and loose messages) on known channels.
    pub messages_intact: u64,
    pub data_section_crc: CrcCheck,
    pub summary: SummaryState,
    /// The file ends with a valid Footer and end magic.
    pub complete: bool,
    /// Everything wrong, in file order (chunk problems included).
    pub problems: Vec<ScanIssue>,
}

impl VerifyReport {
    /// No problem found.
    pub fn is_ok(&self) -> bool {
        self.problems.is_empty()
    }
}

impl fmt::Display for VerifyReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let damaged = self.chunks.iter().filter(|c| c.problem.is_some()).count();
        let no_crc = self.chunks.iter().filter(|c| c.problem.is_none() && !c.crc_checked).count();
        write!(
            f,
            "Verify:      {} chunks: {} intact, {damaged} damaged; {} messages in intact chunks",
            self.chunks.len(),
            self.chunks_intact,
            self.messages_intact
        )?;
        if no_crc > 0 {
            write!(f, " ({no_crc} chunks carry no CRC: framing checked only)")?;
        }
        writeln!(f)?;
        let crc = match self.data_section_crc {
            CrcCheck::Matched => "matched",
            CrcCheck::NotStored => "not stored by the writer",
            CrcCheck::Mismatch => "MISMATCH",
            CrcCheck::NotChecked => "not checked (damage before the Data End record, or none)",
        };
        writeln!(f, "Data CRC:    {crc}")?;
        let summary = match self.summary {
            SummaryState::Intact => "intact (CRC matched)",
            SummaryState::NoCrc => "present, no CRC stored",
            SummaryState::Absent => "absent",
            SummaryState::Damaged => "DAMAGED",
        };
        writeln!(f, "Summary:     {summary}")?;
        for p in &self.problems {
            writeln!(f, "Problem:     {p}")?;
        }
        if self.is_ok() {
            writeln!(f, "Result:      OK")
        } else {
            writeln!(f, "Result:      {} problems", self.problems.len())
        }
    }
}

/// Checks every chunk's CRC and every record's framing of the bag at `path` (a full read of
/// the file), the Message Index records against the chunks, the data section and summary CRCs,
/// and the summary's index against the chunks found. Errors only for I/O and empty files;
/// damage is in the report.
pub fn verify(path: impl AsRef<Path>, opts: &ReadOptions) -> Result<VerifyReport, BagError> {
    let f = BagFile::open(path.as_ref(), opts.max_chunk_bytes)?;
    let out = scan(&f, ScanMode::Verify)?;
    let resolved = out.resolve();
    let mut problems = out.damage.clone();
    problems.extend(resolved.orphans.iter().cloned());
    problems.extend(out.stop.iter().cloned());
    problems.sort_by_key(|p| p.offset);
    let mut chunks = out.checks.clone();
    chunks.sort_by_key(|c| c.offset);
    let messages_intact = resolved.chunks.iter().flat_map(|(_, s)| s.values()).map(|s| s.count).sum();
    Ok(VerifyReport {
        path: f.path.clone(),
        file_size_bytes: f.size,
        chunks_intact: chunks.iter().filter(|c| c.problem.is_none()).count() as u64,
        chunks,
        messages_intact,
        data_section_crc: out.data_crc,
        summary: out.summary,
        complete: out.stop.is_none(),
        problems,
    })
}

/// Everything a scan found.
#[derive(Debug)]
pub(crate) struct ScanOutput {
    pub(crate) header: Option<HeaderRec>,
    /// Damage stepped over (not sorted until the scan ends).
    pub(crate) damage: Vec<ScanIssue>,
    /// Where the walk ended without a Footer; `None` = it reached one.
    pub(crate) stop: Option<ScanIssue>,
    pub(crate) valid_bytes: u64,
    pub(crate) bytes_skipped: u64,
    schemas: BTreeMap<u16, (Trust, SchemaRec)>,
    channels: BTreeMap<u16, (Trust, ChannelRec)>,
    chunks: Vec<GoodChunk>,
    loose: Vec<LooseMsg>,
    checks: Vec<ChunkCheck>,
    data_crc: CrcCheck,
    summary: SummaryState,
    magic_ok: bool,
}

/// Index entries with channels resolved.
pub(crate) struct Resolved {
    pub(crate) channels: Vec<ChannelInfo>,
    /// Locations with the stats of their messages on known channels.
    pub(crate) chunks: Vec<(ChunkLoc, BTreeMap<u16, ChannelStats>)>,
    /// One issue per chunk (or loose message) holding messages on unknown channels.
    pub(crate) orphans: Vec<ScanIssue>,
    pub(crate) orphaned_messages: u64,
}

impl ScanOutput {
    /// The summary was intact (or carried no CRC) and lent its channels and chunk index.
    pub(crate) fn summary_used(&self) -> bool {
        matches!(self.summary, SummaryState::Intact | SummaryState::NoCrc)
    }

    pub(crate) fn resolve(&self) -> Resolved {
        let schemas: BTreeMap<u16, SchemaRec> =
            self.schemas.iter().map(|(k, (_, s))| (*k, s.clone())).collect();
        let channels: BTreeMap<u16, ChannelInfo> =
            self.channels.iter().map(|(k, (_, c))| (*k, channel_info(c.clone(), &schemas))).collect();
        let mut r =
            Resolved { channels: Vec::new(), chunks: Vec::new(), orphans: Vec::new(), orphaned_messages: 0 };
        for c in &self.chunks {
            let (known, unknown): (BTreeMap<u16, ChannelStats>, BTreeMap<u16, ChannelStats>) =
                c.stats.iter().map(|(k, s)| (*k, *s)).partition(|(k, _)| channels.contains_key(k));
            if !unknown.is_empty() {
                let n: u64 = unknown.values().map(|s| s.count).sum();
                let ids: Vec<String> = unknown.keys().map(|k| k.to_string()).collect();
                r.orphaned_messages += n;
                r.orphans.push(ScanIssue::new(
                    c.offset,
                    DamageKind::UnknownChannel,
                    format!(
                        "intact chunk holds {n} messages on channel(s) {} whose Channel record was lost",
                        ids.join(", ")
                    ),
                ));
            }
            if known.is_empty() && !unknown.is_empty() {
                continue;
            }
            let (start_ns, end_ns) = if known.is_empty() {
                (c.header_start_ns, c.header_end_ns)
            } else {
                (
                    known.values().filter_map(|s| s.first_ns).min().unwrap_or(c.header_start_ns),
                    known.values().filter_map(|s| s.last_ns).max().unwrap_or(c.header_end_ns),
                )
            };
            let loc = ChunkLoc {
                offset: c.offset,
                length: c.length,
                start_ns,
                end_ns,
                kind: LocKind::Chunk,
                channels: Some(known.keys().copied().collect()),
                message_index_offsets: BTreeMap::new(),
                compression: c.compression.clone(),
            };
            r.chunks.push((loc, known));
        }
        for m in &self.loose {
            if !channels.contains_key(&m.channel_id) {
                r.orphaned_messages += 1;
                r.orphans.push(ScanIssue::new(
                    m.offset,
                    DamageKind::UnknownChannel,
                    format!("Message record for channel {} whose Channel record was lost", m.channel_id),
                ));
                continue;
            }
            let mut s = ChannelStats::default();
            s.add(m.log_ns);
            let loc = ChunkLoc {
                offset: m.offset,
                length: m.length,
                start_ns: m.log_ns,
                end_ns: m.log_ns,
                kind: LocKind::Loose,
                channels: Some(BTreeSet::from([m.channel_id])),
                message_index_offsets: BTreeMap::new(),
                compression: String::new(),
            };
            r.chunks.push((loc, BTreeMap::from([(m.channel_id, s)])));
        }
        r.channels = channels.into_values().collect();
        r
    }
}

/// Walks the file at `f`. Errors: the first problem in strict mode; otherwise only I/O errors,
/// and (recovery) a file in which nothing at all of an MCAP file was found.
pub(crate) fn scan(f: &BagFile, mode: ScanMode) -> Result<ScanOutput, BagError> {
    let mut s = Scanner {
        f,
        mode,
        out: ScanOutput {
            header: None,
            damage: Vec::new(),
            stop: None,
            valid_bytes: 0,
            bytes_skipped: 0,
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            chunks: Vec::new(),
            loose: Vec::new(),
            checks: Vec::new(),
            data_crc: CrcCheck::NotChecked,
            summary: SummaryState::Absent,
            magic_ok: false,
        },
        hints: BTreeMap::new(),
        tried: BTreeSet::new(),
        crc: (mode == ScanMode::Verify).then(crc32fast::Hasher::new),
        open_chunk: None,
        summary: None,
        after_data_end: false,
    };
    if mode != ScanMode::Strict {
        s.read_summary()?;
    }
    s.walk()?;
    if mode != ScanMode::Strict {
        s.visit_missed_hints()?;
    }
    if mode == ScanMode::Verify {
        s.check_summary_index();
    }
    let mut out = s.out;
    out.damage.sort_by_key(|d| d.offset);
    let found_nothing = !out.magic_ok
        && out.header.is_none()
        && out.chunks.is_empty()
        && out.loose.is_empty()
        && out.channels.is_empty();
    if mode == ScanMode::Recover && found_nothing {
        return Err(BagError::corrupt(
            0,
            "not an MCAP file: no magic, Header record, chunk or summary found anywhere in it",
        ));
    }
    Ok(out)
}

/// The last intact chunk, while its Message Index records may still follow (verify mode).
struct OpenChunk {
    /// Index into `ScanOutput::chunks`.
    index: usize,
    /// Message records by offset in the chunk's records: (channel, log time).
    messages: BTreeMap<u64, (u16, u64)>,
    counts: BTreeMap<u16, u64>,
    /// Entries listed per channel by the Message Index records seen so far.
    indexed: BTreeMap<u16, u64>,
}

/// What the Footer at the end says about the summary.
struct SummaryRead {
    start: u64,
    crc_ok: Option<bool>,
    statistics: Option<StatisticsRec>,
    chunk_indexes: Vec<(u64, ChunkIndexRec)>,
}

/// A chunk decoded from its record's content.
struct DecodedChunk {
    chunk: format::ChunkRec,
    crc_checked: bool,
    schemas: Vec<SchemaRec>,
    channels: Vec<ChannelRec>,
    /// (offset in the records, channel, log time) of every Message record.
    messages: Vec<(u64, u16, u64)>,
}

enum Step {
    /// The record ends here; the next starts here.
    Next(u64),
    /// Footer and end magic reached; the valid bytes end here.
    End(u64),
}

struct Scanner<'f> {
    f: &'f BagFile,
    mode: ScanMode,
    out: ScanOutput,
    /// Chunk offset → record length, from the summary's chunk index.
    hints: BTreeMap<u64, u64>,
    /// Chunk offsets already decoded or found damaged.
    tried: BTreeSet<u64>,
    /// Verify: CRC of the data section so far (dropped at the first damage).
    crc: Option<crc32fast::Hasher>,
    open_chunk: Option<OpenChunk>,
    summary: Option<SummaryRead>,
    /// The walk has passed a Data End record: what follows is the summary section.
    after_data_end: bool,
}

impl Scanner<'_> {
    fn strict(&self) -> bool {
        self.mode == ScanMode::Strict
    }

    fn soft(&mut self, issue: ScanIssue) {
        self.out.damage.push(issue);
    }

    fn add_schema(&mut self, trust: Trust, s: SchemaRec) {
        let better = self.out.schemas.get(&s.id).is_none_or(|(t, _)| trust < *t);
        if better {
            self.out.schemas.insert(s.id, (trust, s));
        }
    }

    fn add_channel(&mut self, trust: Trust, c: ChannelRec) {
        let better = self.out.channels.get(&c.id).is_none_or(|(t, _)| trust < *t);
        if better {
            self.out.channels.insert(c.id, (trust, c));
        }
    }

    fn hash_record(&mut self, opcode: u8, len: u64, body: &[u8]) {
        if let Some(h) = &mut self.crc {
            h.update(&[opcode]);
            h.update(&len.to_le_bytes());
            h.update(body);
        }
    }

    /// Feeds `[from, to)` of the file to the data CRC in bounded reads (records not loaded).
    fn hash_range(&mut self, from: u64, to: u64) -> Result<(), BagError> {
        const STEP: u64 = 4 << 20;
        let mut at = from;
        while at < to {
            let n = (to - at).min(STEP);
            let b = self.f.read_at(at, n)?;
            if let Some(h) = &mut self.crc {
                h.update(&b);
            }
            at += n;
        }
        Ok(())
    }

    // ---- summary (located from the end of the file) ---------------------------------------

    /// Reads the Footer at the end and the summary it points at, tolerating damage: the chunk
    /// index becomes resync hints (each chunk is checked when used), the Schema and Channel
    /// records are used when the summary's CRC matched (or none was stored).
    fn read_summary(&mut self) -> Result<(), BagError> {
        let size = self.f.size;
        let magic_len = MAGIC.len() as u64;
        let Some(footer_at) = size.checked_sub(FOOTER_RECORD_LEN + magic_len).filter(|&a| a >= magic_len)
        else {
            return Ok(());
        };
        let tail = self.f.read_at(footer_at, FOOTER_RECORD_LEN)?;
        if tail[0] != op::FOOTER || tail[1..9] != format::FOOTER_LEN.to_le_bytes() {
            // No Footer where it belongs: the walk says why (truncated, or damaged).
            return Ok(());
        }
        let footer = format::parse_footer(&tail[9..], footer_at + RECORD_PREFIX_LEN)?;
        if footer.summary_start == 0 {
            return Ok(());
        }
        if footer.summary_start < magic_len || footer.summary_start > footer_at {
            self.out.summary = SummaryState::Damaged;
            self.soft(ScanIssue::new(
                footer_at,
                DamageKind::Malformed,
                format!("the Footer's summary_start {} lies outside the file body", footer.summary_start),
            ));
            return Ok(());
        }
        let len = footer_at - footer.summary_start;
        if len > MAX_SMALL_RECORD_BYTES.max(self.f.max_chunk_bytes) {
            self.out.summary = SummaryState::Damaged;
            self.soft(ScanIssue::new(
                footer.summary_start,
                DamageKind::CorruptLength,
                format!(
                    "the Footer's summary_start makes a summary section of {len} bytes, implausibly large"
                ),
            ));
            return Ok(());
        }
        let summary = self.f.read_at(footer.summary_start, len)?;
        let crc_ok = (footer.summary_crc != 0).then(|| {
            let mut h = crc32fast::Hasher::new();
            h.update(&summary);
            h.update(&tail[..FOOTER_RECORD_LEN as usize - 4]);
            let computed = h.finalize();
            if computed != footer.summary_crc {
                let e = BagError::CrcMismatch {
                    offset: footer.summary_start,
                    what: "summary",
                    stored: footer.summary_crc,
                    computed,
                };
                self.soft(ScanIssue::new(footer.summary_start, DamageKind::CrcMismatch, e.detail()));
            }
            computed == footer.summary_crc
        });
        self.out.summary = match crc_ok {
            Some(true) => SummaryState::Intact,
            None => SummaryState::NoCrc,
            Some(false) => SummaryState::Damaged,
        };
        let trust = match crc_ok {
            Some(true) => Some(Trust::CrcChecked),
            None => Some(Trust::Parsed),
            Some(false) => None,
        };
        let mut read =
            SummaryRead { start: footer.summary_start, crc_ok, statistics: None, chunk_indexes: Vec::new() };
        let base = footer.summary_start;
        for rec in RecordIter::new(&summary, base, "summary section") {
            let rec = match rec {
                Ok(r) => r,
                Err(e) => {
                    if let Some(i) = ScanIssue::from_error(&e, base) {
                        self.soft(i);
                    }
                    break;
                }
            };
            let body = &summary[rec.content.clone()];
            let at = base + rec.content.start as u64;
            let parsed = match rec.opcode {
                op::SCHEMA => format::parse_schema(body, at).map(|s| {
                    if let Some(t) = trust {
                        self.add_schema(t, s);
                    }
                }),
                op::CHANNEL => format::parse_channel(body, at).map(|c| {
                    if let Some(t) = trust {
                        self.add_channel(t, c);
                    }
                }),
                op::CHUNK_INDEX => format::parse_chunk_index(body, at).map(|ci| {
                    let end = ci.chunk_start_offset.checked_add(ci.chunk_length);
                    if ci.chunk_start_offset >= magic_len
                        && ci.chunk_length >= RECORD_PREFIX_LEN
                        && end.is_some_and(|e| e <= footer.summary_start)
                    {
                        self.hints.insert(ci.chunk_start_offset, ci.chunk_length);
                    }
                    read.chunk_indexes.push((base + rec.start as u64, ci));
                }),
                op::STATISTICS => format::parse_statistics(body, at).map(|s| read.statistics = Some(s)),
                _ => Ok(()),
            };
            if let Err(e) = parsed
                && let Some(i) = ScanIssue::from_error(&e, at)
            {
                self.soft(i);
            }
        }
        self.summary = Some(read);
        Ok(())
    }

    // ---- the walk ---------------------------------------------------------------------------

    fn walk(&mut self) -> Result<(), BagError> {
        let size = self.f.size;
        let magic_len = MAGIC.len() as u64;
        let head = self.f.read_at(0, size.min(magic_len))?;
        self.out.magic_ok = head == MAGIC;
        if !self.out.magic_ok {
            let reason = if size < magic_len {
                format!("file of {size} bytes is shorter than the MCAP magic")
            } else {
                format!("not an MCAP file: starts with {head:02x?}, not the MCAP magic")
            };
            if self.strict() {
                return Err(BagError::corrupt(0, reason));
            }
            self.soft(ScanIssue::new(0, DamageKind::BadMagic, reason));
        }
        if let Some(h) = &mut self.crc {
            h.update(&head);
        }
        let mut pos = size.min(magic_len);
        self.out.valid_bytes = if self.out.magic_ok { magic_len } else { 0 };
        let mut first = true;
        loop {
            if pos >= size {
                let e = BagError::Truncated {
                    offset: pos,
                    reason: "file ends without a Footer record".into(),
                    file_size_bytes: size,
                };
                if self.strict() {
                    return Err(e);
                }
                self.out.stop = ScanIssue::from_error(&e, pos);
                break;
            }
            let r = if first { self.header_step(pos) } else { self.step(pos) };
            first = false;
            match r {
                Ok(Step::Next(end)) => {
                    self.out.valid_bytes = end;
                    pos = end;
                }
                Ok(Step::End(end)) => {
                    self.out.valid_bytes = end;
                    break;
                }
                Err(e) => {
                    let Some(mut issue) = ScanIssue::from_error(&e, pos) else {
                        return Err(e);
                    };
                    if self.strict() {
                        return Err(e);
                    }
                    self.crc = None;
                    self.close_open_chunk();
                    match self.resync(pos + 1)? {
                        Some(next) => {
                            if issue.kind == DamageKind::Truncated {
                                // Valid records follow: the file was not cut short here, the
                                // length that ran past its end is what is wrong.
                                issue.kind = DamageKind::CorruptLength;
                                issue.reason = format!(
                                    "corrupt length field ({}), yet the file goes on with valid records",
                                    issue.reason
                                );
                            }
                            issue.resumed_at = Some(next);
                            self.out.bytes_skipped += next - pos;
                            self.soft(issue);
                            pos = next;
                        }
                        None => {
                            self.out.bytes_skipped += size - pos;
                            self.out.stop = Some(issue);
                            break;
                        }
                    }
                }
            }
        }
        self.close_open_chunk();
        Ok(())
    }

    fn header_step(&mut self, pos: u64) -> Result<Step, BagError> {
        let (opcode, len) = self.f.read_prefix_raw(pos)?;
        if opcode != op::HEADER {
            return Err(BagError::BadOpcode {
                offset: pos,
                opcode,
                reason: "expected the Header record (0x01) after the magic".into(),
            });
        }
        self.f.check_fits(pos, opcode, len)?;
        if len > MAX_SMALL_RECORD_BYTES {
            return Err(BagError::corrupt_length(pos, opcode, len, "too large for a Header record"));
        }
        let body = self.f.read_at(pos + RECORD_PREFIX_LEN, len)?;
        self.out.header = Some(format::parse_header(&body, pos + RECORD_PREFIX_LEN)?);
        self.hash_record(opcode, len, &body);
        Ok(Step::Next(pos + RECORD_PREFIX_LEN + len))
    }

    fn step(&mut self, pos: u64) -> Result<Step, BagError> {
        let (opcode, len) = self.f.read_prefix_raw(pos)?;
        match opcode {
            0x00 | 0x10..=0x7f | op::HEADER => {
                let reason =
                    if opcode == op::HEADER { "a second Header record" } else { "not an MCAP record opcode" };
                let e = BagError::BadOpcode { offset: pos, opcode, reason: reason.into() };
                if self.hints.contains_key(&pos) {
                    self.failed_chunk(pos, len, &e);
                }
                return Err(e);
            }
            _ => {}
        }
        let r = self.record(pos, opcode, len);
        if (opcode == op::CHUNK || self.hints.contains_key(&pos))
            && let Err(e) = &r
        {
            self.failed_chunk(pos, len, e);
        }
        r
    }

    /// Records a chunk (or what the summary's index calls one) at `pos` as damaged.
    fn failed_chunk(&mut self, pos: u64, len: u64, e: &BagError) {
        let Some(problem) = ScanIssue::from_error(e, pos) else { return };
        self.tried.insert(pos);
        let length_bytes = self.hints.get(&pos).copied().unwrap_or(len.saturating_add(RECORD_PREFIX_LEN));
        self.out.checks.push(ChunkCheck {
            offset: pos,
            length_bytes,
            compression: None,
            messages: 0,
            crc_checked: false,
            problem: Some(problem),
        });
    }

    /// A record with a valid opcode at `pos`.
    fn record(&mut self, pos: u64, opcode: u8, len: u64) -> Result<Step, BagError> {
        self.f.check_fits(pos, opcode, len)?;
        let limit = self.f.record_limit(opcode);
        if len > limit {
            return Err(BagError::corrupt_length(
                pos,
                opcode,
                len,
                format!("above the reader limit of {limit} bytes for this record"),
            ));
        }
        match opcode {
            op::DATA_END if len < format::DATA_END_LEN => {
                return Err(BagError::corrupt_length(pos, opcode, len, "a Data End record holds at least 4"));
            }
            op::FOOTER if len != format::FOOTER_LEN => {
                return Err(BagError::corrupt_length(pos, opcode, len, "a Footer record holds exactly 20"));
            }
            _ => {}
        }
        let content_at = pos + RECORD_PREFIX_LEN;
        let end = content_at + len;
        if opcode != op::MESSAGE_INDEX {
            self.close_open_chunk();
        }
        if matches!(opcode, op::ATTACHMENT | op::METADATA | 0x80..=0xff) {
            // Not needed for messages; stepped over by length (hashed when verifying).
            if self.crc.is_some() {
                self.hash_range(pos, end)?;
            }
            return Ok(Step::Next(end));
        }
        let body = self.f.read_at(content_at, len)?;
        if opcode != op::DATA_END {
            self.hash_record(opcode, len, &body);
        }
        match opcode {
            op::CHUNK => self.chunk(pos, len, &body)?,
            op::MESSAGE_INDEX => self.message_index(pos, &body)?,
            // After Data End these are the summary's copies: not used when the summary is
            // known to be damaged (a flipped byte in a topic would mislabel every message).
            op::SCHEMA => {
                let s = format::parse_schema(&body, content_at)?;
                if !self.in_damaged_summary() {
                    self.add_schema(Trust::Parsed, s);
                }
            }
            op::CHANNEL => {
                let c = format::parse_channel(&body, content_at)?;
                if !self.in_damaged_summary() {
                    self.add_channel(Trust::Parsed, c);
                }
            }
            op::MESSAGE => {
                let m = format::parse_message(&body, 0..body.len(), content_at)?;
                self.out.loose.push(LooseMsg {
                    offset: pos,
                    length: RECORD_PREFIX_LEN + len,
                    channel_id: m.channel_id,
                    log_ns: m.log_time,
                });
            }
            op::DATA_END => self.data_end(pos, &body)?,
            op::FOOTER => return self.footer(pos, &body),
            op::CHUNK_INDEX => {
                format::parse_chunk_index(&body, content_at)?;
            }
            op::STATISTICS => {
                format::parse_statistics(&body, content_at)?;
            }
            _ => {}
        }
        Ok(Step::Next(end))
    }

    fn chunk(&mut self, pos: u64, len: u64, body: &[u8]) -> Result<(), BagError> {
        self.tried.insert(pos);
        let dc = decode_chunk(self.f, pos, body)?;
        let trust = if dc.crc_checked { Trust::CrcChecked } else { Trust::Parsed };
        for s in dc.schemas {
            self.add_schema(trust, s);
        }
        for c in dc.channels {
            self.add_channel(trust, c);
        }
        let mut stats: BTreeMap<u16, ChannelStats> = BTreeMap::new();
        for &(_, ch, t) in &dc.messages {
            stats.entry(ch).or_default().add(t);
        }
        let index = self.out.chunks.len();
        self.out.checks.push(ChunkCheck {
            offset: pos,
            length_bytes: RECORD_PREFIX_LEN + len,
            compression: Some(dc.chunk.compression.clone()),
            messages: dc.messages.len() as u64,
            crc_checked: dc.crc_checked,
            problem: None,
        });
        if self.mode == ScanMode::Verify {
            self.open_chunk = Some(OpenChunk {
                index,
                messages: dc.messages.iter().map(|&(o, ch, t)| (o, (ch, t))).collect(),
                counts: stats.iter().map(|(k, s)| (*k, s.count)).collect(),
                indexed: BTreeMap::new(),
            });
        }
        self.out.chunks.push(GoodChunk {
            offset: pos,
            length: RECORD_PREFIX_LEN + len,
            compression: dc.chunk.compression,
            header_start_ns: dc.chunk.message_start_time,
            header_end_ns: dc.chunk.message_end_time,
            records_len: dc.chunk.records.len() as u64,
            uncompressed_size: dc.chunk.uncompressed_size,
            stats,
            mi_offsets: BTreeMap::new(),
        });
        Ok(())
    }

    /// A Message Index record: framing always; entries against the chunk when verifying.
    fn message_index(&mut self, pos: u64, body: &[u8]) -> Result<(), BagError> {
        let mi = format::parse_message_index(body, pos + RECORD_PREFIX_LEN)?;
        if self.mode != ScanMode::Verify {
            return Ok(());
        }
        let Some(oc) = self.open_chunk.as_mut() else {
            self.soft(ScanIssue::new(
                pos,
                DamageKind::IndexMismatch,
                format!("Message Index for channel {} follows no intact chunk", mi.channel_id),
            ));
            return Ok(());
        };
        let chunk_at = self.out.chunks[oc.index].offset;
        let mut problem = None;
        if oc.indexed.insert(mi.channel_id, mi.entries.len() as u64).is_some() {
            problem = Some(format!(
                "a second Message Index for channel {} of the chunk at byte {chunk_at}",
                mi.channel_id
            ));
        }
        self.out.chunks[oc.index].mi_offsets.insert(mi.channel_id, pos);
        if problem.is_none() {
            for &(t, o) in &mi.entries {
                if oc.messages.get(&o) != Some(&(mi.channel_id, t)) {
                    problem = Some(format!(
                        "Message Index for channel {} lists a message at byte {o} of the records of the \
                         chunk at byte {chunk_at} (log time {t}) that is not there",
                        mi.channel_id
                    ));
                    break;
                }
            }
        }
        if let Some(p) = problem {
            self.soft(ScanIssue::new(pos, DamageKind::IndexMismatch, p));
        }
        Ok(())
    }

    /// Ends the Message Index run of the last chunk: every channel it holds is fully indexed
    /// (when the writer emitted any index for it at all).
    fn close_open_chunk(&mut self) {
        let Some(oc) = self.open_chunk.take() else { return };
        if oc.indexed.is_empty() {
            return;
        }
        let chunk_at = self.out.chunks[oc.index].offset;
        for (ch, n) in &oc.counts {
            let reason = match oc.indexed.get(ch) {
                Some(k) if k == n => continue,
                Some(k) => {
                    format!("the chunk's Message Index for channel {ch} lists {k} of its {n} messages")
                }
                None => format!("the chunk holds {n} messages on channel {ch} but no Message Index for them"),
            };
            self.soft(ScanIssue::new(chunk_at, DamageKind::IndexMismatch, reason));
        }
    }

    fn in_damaged_summary(&self) -> bool {
        self.after_data_end && self.out.summary == SummaryState::Damaged
    }

    fn data_end(&mut self, pos: u64, body: &[u8]) -> Result<(), BagError> {
        let stored = format::parse_data_end(body, pos + RECORD_PREFIX_LEN)?;
        self.after_data_end = true;
        if self.mode == ScanMode::Verify {
            self.out.data_crc = match self.crc.take() {
                None => CrcCheck::NotChecked,
                Some(_) if stored == 0 => CrcCheck::NotStored,
                Some(h) => {
                    let computed = h.finalize();
                    if computed == stored {
                        CrcCheck::Matched
                    } else {
                        let e = BagError::CrcMismatch { offset: pos, what: "data section", stored, computed };
                        self.soft(ScanIssue::new(pos, DamageKind::CrcMismatch, e.detail()));
                        CrcCheck::Mismatch
                    }
                }
            };
        }
        self.crc = None;
        Ok(())
    }

    fn footer(&mut self, pos: u64, body: &[u8]) -> Result<Step, BagError> {
        format::parse_footer(body, pos + RECORD_PREFIX_LEN)?;
        let size = self.f.size;
        let magic_len = MAGIC.len() as u64;
        let end = pos + FOOTER_RECORD_LEN;
        if end + magic_len > size {
            return Err(BagError::Truncated {
                offset: end,
                reason: "the end magic after the Footer is cut short".into(),
                file_size_bytes: size,
            });
        }
        let magic = self.f.read_at(end, magic_len)?;
        if magic == MAGIC {
            if end + magic_len < size {
                let reason = format!("{} bytes follow the end magic", size - end - magic_len);
                if self.strict() {
                    return Err(BagError::corrupt(end + magic_len, reason));
                }
                self.soft(ScanIssue::new(end + magic_len, DamageKind::Malformed, reason));
            }
            return Ok(Step::End(end + magic_len));
        }
        if end + magic_len == size {
            let reason = format!("the Footer is followed by {magic:02x?}, not the end magic");
            if self.strict() {
                return Err(BagError::corrupt(end, reason));
            }
            self.soft(ScanIssue::new(end, DamageKind::BadMagic, reason));
            return Ok(Step::End(end));
        }
        Err(BagError::corrupt(pos, "a Footer record that is not followed by the end magic"))
    }

    // ---- resynchronisation ------------------------------------------------------------------

    /// The next offset at or after `from` where a record plausibly starts: the nearer of the
    /// next summary chunk-index entry and the next chunk header / Data End / Footer found by
    /// scanning the bytes. `None`: nothing valid follows.
    fn resync(&self, from: u64) -> Result<Option<u64>, BagError> {
        let hint = self.hints.range(from..).next().map(|(o, _)| *o);
        let limit = hint.unwrap_or(self.f.size);
        Ok(self.next_candidate(from, limit)?.or(hint))
    }

    /// Scans `[from, limit)` in bounded windows for a candidate record start.
    fn next_candidate(&self, from: u64, limit: u64) -> Result<Option<u64>, BagError> {
        const WINDOW: u64 = 1 << 20;
        let size = self.f.size;
        let mut start = from;
        while start < limit {
            let cand_end = start.saturating_add(WINDOW).min(limit);
            let read_end = cand_end.saturating_add(CANDIDATE_LOOKAHEAD as u64).min(size);
            let buf = self.f.read_at(start, read_end - start)?;
            for i in 0..(cand_end - start) as usize {
                let b = &buf[i..];
                let at = start + i as u64;
                let hit = match b[0] {
                    op::CHUNK => format::looks_like_chunk(
                        b,
                        size.saturating_sub(at + RECORD_PREFIX_LEN),
                        self.f.max_chunk_bytes,
                    ),
                    op::DATA_END => format::looks_like_data_end(b),
                    op::FOOTER => format::looks_like_footer(b),
                    _ => false,
                };
                if hit {
                    return Ok(Some(at));
                }
            }
            start = cand_end;
        }
        Ok(None)
    }

    /// Chunks in the summary's index that the walk did not reach (it stepped over them
    /// inside a record it took for valid): read directly.
    fn visit_missed_hints(&mut self) -> Result<(), BagError> {
        let hints: Vec<(u64, u64)> = self.hints.iter().map(|(o, l)| (*o, *l)).collect();
        for (off, length) in hints {
            let inside_good = self.out.chunks.iter().any(|c| off >= c.offset && off < c.offset + c.length);
            if self.tried.contains(&off) || inside_good {
                continue;
            }
            self.tried.insert(off);
            let r = self.chunk_at_hint(off, length);
            self.close_open_chunk();
            if let Err(e) = r {
                let Some(issue) = ScanIssue::from_error(&e, off) else {
                    return Err(e);
                };
                self.out.checks.push(ChunkCheck {
                    offset: off,
                    length_bytes: length,
                    compression: None,
                    messages: 0,
                    crc_checked: false,
                    problem: Some(issue.clone()),
                });
                self.soft(issue);
            }
        }
        Ok(())
    }

    fn chunk_at_hint(&mut self, off: u64, length: u64) -> Result<(), BagError> {
        let (opcode, len) = self.f.read_prefix_raw(off)?;
        if opcode != op::CHUNK {
            return Err(BagError::BadOpcode {
                offset: off,
                opcode,
                reason: "the summary's chunk index says a chunk starts here".into(),
            });
        }
        if RECORD_PREFIX_LEN.checked_add(len) != Some(length) {
            return Err(BagError::corrupt_length(
                off,
                opcode,
                len,
                format!("where the summary's chunk index says {}", length - RECORD_PREFIX_LEN),
            ));
        }
        self.f.check_fits(off, opcode, len)?;
        if len > self.f.max_chunk_bytes {
            return Err(BagError::corrupt_length(off, opcode, len, "above the reader's chunk limit"));
        }
        let body = self.f.read_at(off + RECORD_PREFIX_LEN, len)?;
        self.chunk(off, len, &body)
    }

    // ---- verify: the summary against the chunks ----------------------------------------------

    fn check_summary_index(&mut self) {
        let Some(sr) = self.summary.take() else { return };
        if sr.crc_ok == Some(false) {
            return; // reported; a damaged index is not worth comparing field by field
        }
        let by_offset: BTreeMap<u64, usize> =
            self.out.chunks.iter().enumerate().map(|(i, c)| (c.offset, i)).collect();
        let mut issues = Vec::new();
        for (at, ci) in &sr.chunk_indexes {
            let Some(&i) = by_offset.get(&ci.chunk_start_offset) else { continue };
            let c = &self.out.chunks[i];
            let mut diffs = Vec::new();
            let mut cmp = |what: &str, index: String, chunk: String| {
                if index != chunk {
                    diffs.push(format!("{what} {index} in the index, {chunk} in the chunk"));
                }
            };
            cmp("length", ci.chunk_length.to_string(), c.length.to_string());
            cmp("compression", format!("{:?}", ci.compression), format!("{:?}", c.compression));
            cmp("compressed size", ci.compressed_size.to_string(), c.records_len.to_string());
            cmp("uncompressed size", ci.uncompressed_size.to_string(), c.uncompressed_size.to_string());
            cmp("start time", ci.message_start_time.to_string(), c.header_start_ns.to_string());
            cmp("end time", ci.message_end_time.to_string(), c.header_end_ns.to_string());
            if !ci.message_index_offsets.is_empty() {
                cmp(
                    "message index offsets",
                    format!("{:?}", ci.message_index_offsets),
                    format!("{:?}", c.mi_offsets),
                );
            }
            if !diffs.is_empty() {
                issues.push(ScanIssue::new(
                    *at,
                    DamageKind::IndexMismatch,
                    format!(
                        "the summary's Chunk Index for the chunk at byte {} disagrees with it: {}",
                        ci.chunk_start_offset,
                        diffs.join("; ")
                    ),
                ));
            }
        }
        if !sr.chunk_indexes.is_empty() {
            let indexed: BTreeSet<u64> =
                sr.chunk_indexes.iter().map(|(_, ci)| ci.chunk_start_offset).collect();
            for c in &self.out.chunks {
                if !indexed.contains(&c.offset) {
                    issues.push(ScanIssue::new(
                        c.offset,
                        DamageKind::IndexMismatch,
                        "intact chunk missing from the summary's chunk index",
                    ));
                }
            }
        }
        let any_damaged_chunk = self.out.checks.iter().any(|c| c.problem.is_some());
        if let Some(st) = &sr.statistics
            && !any_damaged_chunk
        {
            let mut per_channel: BTreeMap<u16, u64> = BTreeMap::new();
            for c in &self.out.chunks {
                for (k, s) in &c.stats {
                    *per_channel.entry(*k).or_default() += s.count;
                }
            }
            for m in &self.out.loose {
                *per_channel.entry(m.channel_id).or_default() += 1;
            }
            let total: u64 = per_channel.values().sum();
            let stated: BTreeMap<u16, u64> =
                st.channel_message_counts.iter().filter(|(_, n)| **n > 0).map(|(k, n)| (*k, *n)).collect();
            let mut diffs = Vec::new();
            if st.message_count != total {
                diffs.push(format!("{} messages stated, {total} found", st.message_count));
            }
            if u64::from(st.chunk_count) != self.out.chunks.len() as u64 {
                diffs.push(format!("{} chunks stated, {} found", st.chunk_count, self.out.chunks.len()));
            }
            if !stated.is_empty() && stated != per_channel {
                diffs.push(format!("per-channel counts {stated:?} stated, {per_channel:?} found"));
            }
            if !diffs.is_empty() {
                issues.push(ScanIssue::new(
                    sr.start,
                    DamageKind::IndexMismatch,
                    format!("the summary's Statistics disagree with the data: {}", diffs.join("; ")),
                ));
            }
        }
        self.out.damage.extend(issues);
    }
}

/// Decodes a chunk record's content: exact framing, decompression within the reader limit,
/// CRC, and every record inside. Nothing of it counts unless all of it is valid.
fn decode_chunk(f: &BagFile, pos: u64, body: &[u8]) -> Result<DecodedChunk, BagError> {
    let chunk = format::parse_chunk(body, pos + RECORD_PREFIX_LEN)?;
    let records = format::decompress_chunk(&chunk, &body[chunk.records.clone()], pos, f.max_chunk_bytes)?;
    let mut dc = DecodedChunk {
        crc_checked: chunk.uncompressed_crc != 0,
        chunk,
        schemas: Vec::new(),
        channels: Vec::new(),
        messages: Vec::new(),
    };
    let inner = |e: BagError| format::chunk_inner_error(pos, e);
    for rec in RecordIter::new(&records, 0, "chunk records") {
        let rec = rec.map_err(inner)?;
        let b = &records[rec.content.clone()];
        match rec.opcode {
            op::SCHEMA => dc.schemas.push(format::parse_schema(b, 0).map_err(inner)?),
            op::CHANNEL => dc.channels.push(format::parse_channel(b, 0).map_err(inner)?),
            op::MESSAGE => {
                let m = format::parse_message(&records, rec.content.clone(), 0).map_err(inner)?;
                dc.messages.push((rec.start as u64, m.channel_id, m.log_time));
            }
            _ => {}
        }
    }
    Ok(dc)
}
