//! `BagWriter`: ros2-profile MCAP files (rosbag2-compatible) on top of the `mcap` crate.
//!
//! Invariants and why:
//! - Header profile `ros2`, library `coax <version>`; schemas `ros2msg`; channels `cdr` with
//!   `offered_qos_profiles` and (when known) `topic_type_hash` metadata: this is what the ros2
//!   profile and rosbag2 (Jazzy+) require and read back (`reference/interop.md` §4.2).
//! - Chunk boundaries are ours, not the crate's: a chunk is closed and pushed to the OS once it
//!   holds `chunk_size_bytes`, or once its first message is `max_chunk_age_ns` older than the
//!   newest (or than the clock passed to [`BagWriter::flush_if_older`]). A closed chunk is a
//!   complete, CRC-checked record in the file, so `kill -9` loses at most the open chunk
//!   (issue 2, "Bags": interrupted recordings stay readable). The crate's own size check only
//!   runs when the *next* message arrives, which would keep the last 4.5 MB frame in limbo.
//! - Payloads are written as given (the received CDR bytes, encapsulation header included).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

use crate::BagError;
use crate::qos::{QosProfile, offered_qos_profiles_yaml};

/// Library string written into the MCAP header.
pub const LIBRARY: &str = concat!("coax ", env!("CARGO_PKG_VERSION"));
/// MCAP profile for ROS 2 bags.
pub const PROFILE: &str = "ros2";
/// Schema encoding for `.msg`-style definitions.
pub const SCHEMA_ENCODING: &str = "ros2msg";
/// Message encoding of ROS 2 CDR payloads.
pub const MESSAGE_ENCODING: &str = "cdr";
/// Channel metadata key holding the QoS YAML.
pub const META_QOS: &str = "offered_qos_profiles";
/// Channel metadata key holding the RIHS01 type hash.
pub const META_TYPE_HASH: &str = "topic_type_hash";

/// MCAP record overhead of one Message: opcode + length + channel, sequence, two times.
const MESSAGE_RECORD_OVERHEAD_BYTES: u64 = 9 + 2 + 4 + 8 + 8;

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    /// Chunks stored as-is: the fastest option, for when zstd cannot keep up with the camera.
    None,
    /// zstd at `level` (negative = fast modes, 0 = zstd default 3, up to 22), using
    /// `threads` worker threads (0 = compress in the writing thread).
    Zstd { level: i32, threads: u32 },
}

impl Default for Compression {
    /// zstd level 1 with 2 workers (`benches/record.rs` on the 2-core dev box, 4.5 MB noisy
    /// 10-bit frames: ~200 MiB/s; level 3 ~55 MiB/s; fast level -3 ~270 MiB/s; the ratio on
    /// such data is only ~1.5). None of them keeps up with the camera's full rate: record raw
    /// frames with [`Compression::None`], which runs at ~90% of the disk's speed.
    fn default() -> Self {
        Compression::Zstd { level: 1, threads: 2 }
    }
}

/// Writer tuning.
#[derive(Debug, Clone)]
pub struct WriterOptions {
    /// Close the chunk once it holds this many uncompressed bytes.
    pub chunk_size_bytes: u64,
    /// Close the chunk once its oldest message is this much older than the newest (log time):
    /// bounds how much a killed recording can lose.
    pub max_chunk_age_ns: u64,
    pub compression: Compression,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            chunk_size_bytes: 4 * 1024 * 1024,
            max_chunk_age_ns: 1_000_000_000,
            compression: Compression::default(),
        }
    }
}

/// What a channel carries.
#[derive(Debug, Clone)]
pub struct ChannelSpec {
    /// ROS topic name, e.g. `/coax/points`.
    pub topic: String,
    /// ROS type name, e.g. `sensor_msgs/msg/PointCloud2` (becomes the schema name).
    pub type_name: String,
    /// Full `ros2msg` text (root definition + `MSG:` dependencies).
    pub schema_text: String,
    /// `RIHS01_…` hash, if known.
    pub type_hash: Option<String>,
    /// QoS offered by the publisher(s) of the topic.
    pub qos: Vec<QosProfile>,
}

/// Handle returned by [`BagWriter::add_channel`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ChannelId(pub u16);

/// Counters of what has been written so far.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct WriteStats {
    pub message_count: u64,
    pub payload_bytes: u64,
    pub chunks_closed: u64,
}

/// Streaming ros2-profile MCAP writer. Call [`BagWriter::finish`] to write the summary; a
/// writer dropped without it still leaves all closed chunks readable in recovery mode.
pub struct BagWriter<W: Write + Seek> {
    inner: mcap::Writer<W>,
    path: PathBuf,
    opts: WriterOptions,
    channels: BTreeMap<u16, ()>,
    chunk_bytes: u64,
    chunk_first_log_ns: Option<u64>,
    stats: WriteStats,
}

impl BagWriter<BufWriter<File>> {
    /// Creates (truncates) `path` and writes the MCAP header.
    pub fn create(path: impl AsRef<Path>, opts: WriterOptions) -> Result<Self, BagError> {
        let path = path.as_ref().to_path_buf();
        let file = File::create(&path).map_err(|source| BagError::Io { path: path.clone(), source })?;
        // 1 MiB buffer: small messages are batched into few syscalls, and large frames bypass
        // the buffer (BufWriter writes through anything bigger than its capacity).
        Self::new(BufWriter::with_capacity(1 << 20, file), path, opts)
    }
}

impl<W: Write + Seek> BagWriter<W> {
    /// Wraps any seekable sink; `path` is only used in error messages.
    pub fn new(sink: W, path: impl Into<PathBuf>, opts: WriterOptions) -> Result<Self, BagError> {
        if opts.chunk_size_bytes == 0 {
            return Err(BagError::InvalidOption { name: "chunk_size_bytes", reason: "must be > 0".into() });
        }
        let mut w = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(LIBRARY)
            // We close chunks ourselves (see module docs).
            .chunk_size(None)
            .use_chunks(true);
        w = match opts.compression {
            Compression::None => w.compression(None),
            Compression::Zstd { level, threads } => w
                .compression(Some(mcap::Compression::Zstd))
                // The crate takes u32 and casts back to i32 for zstd, so negative (fast)
                // levels survive the round trip through two's complement.
                .compression_level(level as u32)
                .compression_threads(threads),
        };
        let inner = w.create(sink)?;
        Ok(Self {
            inner,
            path: path.into(),
            opts,
            channels: BTreeMap::new(),
            chunk_bytes: 0,
            chunk_first_log_ns: None,
            stats: WriteStats::default(),
        })
    }

    /// Register the channel of a Coax message type on `topic` (its ros2msg schema, RIHS01 hash
    /// and the default QoS).
    pub fn add_typed<M: coax_msgs::RosMessage>(&mut self, topic: &str) -> Result<ChannelId, BagError> {
        let ti = M::type_info();
        self.add_channel(&ChannelSpec {
            topic: topic.to_owned(),
            type_name: ti.ros_name.to_owned(),
            schema_text: ti.schema_text.clone(),
            type_hash: Some(ti.type_hash.clone()),
            qos: vec![crate::qos::QosProfile::default()],
        })
    }

    /// Adds a schema (deduplicated by content) and a channel for `spec`.
    pub fn add_channel(&mut self, spec: &ChannelSpec) -> Result<ChannelId, BagError> {
        let schema_id =
            self.inner.add_schema(&spec.type_name, SCHEMA_ENCODING, spec.schema_text.as_bytes())?;
        let mut meta = BTreeMap::new();
        meta.insert(META_QOS.to_string(), offered_qos_profiles_yaml(&spec.qos));
        if let Some(h) = spec.type_hash.as_ref().filter(|h| !h.is_empty()) {
            meta.insert(META_TYPE_HASH.to_string(), h.clone());
        }
        let id = self.inner.add_channel(schema_id, &spec.topic, MESSAGE_ENCODING, &meta)?;
        self.channels.insert(id, ());
        Ok(ChannelId(id))
    }

    /// Appends one message. `log_time_ns` is the receive time, `publish_time_ns` the source
    /// timestamp (rosbag2 convention). Messages should arrive in roughly log-time order; the
    /// reader sorts, but chunk age is judged on log time.
    pub fn write(
        &mut self,
        channel: ChannelId,
        sequence: u32,
        log_time_ns: u64,
        publish_time_ns: u64,
        payload: &[u8],
    ) -> Result<(), BagError> {
        if !self.channels.contains_key(&channel.0) {
            return Err(BagError::UnknownChannel { channel_id: channel.0 });
        }
        if let Some(first) = self.chunk_first_log_ns
            && log_time_ns.saturating_sub(first) >= self.opts.max_chunk_age_ns
        {
            self.close_chunk()?;
        }
        self.inner.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel.0,
                sequence,
                log_time: log_time_ns,
                publish_time: publish_time_ns,
            },
            payload,
        )?;
        self.chunk_bytes += MESSAGE_RECORD_OVERHEAD_BYTES + payload.len() as u64;
        self.chunk_first_log_ns.get_or_insert(log_time_ns);
        self.stats.message_count += 1;
        self.stats.payload_bytes += payload.len() as u64;
        if self.chunk_bytes >= self.opts.chunk_size_bytes {
            self.close_chunk()?;
        }
        Ok(())
    }

    /// Closes the open chunk if its first message is at least `max_chunk_age_ns` older than
    /// `now_ns` (same clock as log times). The recorder calls this from a timer so quiet
    /// topics do not leave data unsaved. Returns whether a chunk was closed.
    pub fn flush_if_older(&mut self, now_ns: u64) -> Result<bool, BagError> {
        match self.chunk_first_log_ns {
            Some(first) if now_ns.saturating_sub(first) >= self.opts.max_chunk_age_ns => {
                self.close_chunk()?;
                Ok(true)
            }
            _ => Ok(false),
        }
    }

    /// Closes the open chunk (if any) and hands all bytes to the OS.
    pub fn flush(&mut self) -> Result<(), BagError> {
        self.close_chunk()
    }

    fn close_chunk(&mut self) -> Result<(), BagError> {
        if self.chunk_first_log_ns.is_some() {
            self.stats.chunks_closed += 1;
        }
        // mcap's flush finishes the chunk (writes its header, message indexes) and flushes
        // the BufWriter, i.e. the bytes reach the page cache and survive a killed process.
        self.inner.flush()?;
        self.chunk_bytes = 0;
        self.chunk_first_log_ns = None;
        Ok(())
    }

    pub fn stats(&self) -> &WriteStats {
        &self.stats
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes an MCAP Metadata record (`name` → string map): what a recording says about
    /// itself, e.g. the messages it is missing. Closes the open chunk first (MCAP keeps metadata
    /// outside chunks); readers find it through the summary's metadata index.
    pub fn write_metadata(&mut self, name: &str, entries: BTreeMap<String, String>) -> Result<(), BagError> {
        self.close_chunk()?;
        self.inner.write_metadata(&mcap::records::Metadata { name: name.to_owned(), metadata: entries })?;
        Ok(())
    }

    /// Writes the summary section and footer, flushes, and returns the sink.
    pub fn finish(mut self) -> Result<W, BagError> {
        if self.chunk_first_log_ns.is_some() {
            self.stats.chunks_closed += 1;
        }
        self.inner.finish()?;
        let mut sink = self.inner.into_inner();
        sink.flush().map_err(|source| BagError::Io { path: self.path.clone(), source })?;
        Ok(sink)
    }
}
