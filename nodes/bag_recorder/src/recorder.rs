//! `Recorder`: the transport-agnostic half of `coax bag record`.
//!
//! The CLI subscribes (zenoh, rmw_zenoh key expressions) and hands every received sample to
//! [`Recorder::record`] as raw wire bytes plus what the key expression and attachment told it.
//! Channels are created on first sight of a (topic, type, hash) triple, so a topic whose
//! publisher changes type mid-recording gets a second channel instead of mislabelled data.
//! The CLI also calls [`Recorder::tick`] from a timer so a chunk on a quiet topic still
//! reaches the disk within `max_chunk_age_ns`.

use std::collections::{BTreeMap, HashMap};

use std::io::{Seek, Write};

use coax_bag::BagError;
use coax_bag::QosProfile;
use coax_bag::{BagWriter, ChannelId, ChannelSpec, Rosbag2Metadata, TopicSummary, WriteStats};
use coax_wire::diag::GapCounter;

/// One received sample, borrowed from the transport's buffers.
#[derive(Debug, Clone, Copy)]
pub struct Sample<'a> {
    pub topic: &'a str,
    /// ROS type name, e.g. `sensor_msgs/msg/Image`.
    pub type_name: &'a str,
    /// RIHS01 hash from the key expression, if any.
    pub type_hash: Option<&'a str>,
    /// `ros2msg` text of the type (the recorder knows coax_msgs/sensor_msgs types).
    pub schema_text: &'a str,
    /// CDR bytes exactly as received, encapsulation header included.
    pub payload: &'a [u8],
    /// Receive time, ns since the epoch (becomes MCAP log_time).
    pub recv_time_ns: u64,
    /// Source timestamp from the attachment, ns (becomes publish_time).
    pub source_time_ns: u64,
    /// Publisher sequence number from the attachment (rmw_zenoh counts from 1).
    pub sequence: i64,
    /// GID of the publisher (from the attachment): sequence gaps are counted per publisher.
    pub publisher_gid: [u8; 16],
}

/// Per-topic counters.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TopicCounters {
    pub messages: u64,
    pub payload_bytes: u64,
    /// messages the bag does not hold: gaps in the publishers' sequence numbers, whether the
    /// transport lost them or the recorder's queue dropped them
    pub missing: u64,
    /// messages that arrived out of order or repeated
    pub out_of_order: u64,
    /// publishers seen
    pub publishers: u64,
}

/// Name of the MCAP Metadata record in which a recording states what it is missing: keys
/// `<topic>/messages`, `<topic>/missing`, `<topic>/out_of_order`, `<topic>/publishers`, plus
/// whatever the caller adds (the recorder adds its subscriptions' drop counters).
pub const LOSS_METADATA: &str = "coax_recording_loss";

/// Writes samples into a bag, creating channels lazily.
pub struct Recorder<W: Write + Seek> {
    writer: BagWriter<W>,
    /// (topic, type, hash) → channel. A Vec: a sensor has ~15 topics, and a linear probe with
    /// borrowed comparisons beats hashing an owned tuple key per message.
    channels: Vec<(String, String, String, ChannelId)>,
    /// per channel (same order): the QoS recorded and the messages written
    channel_info: Vec<(QosProfile, u64)>,
    /// earliest and latest log time written (rosbag2's starting_time and duration)
    log_time_range_ns: Option<(u64, u64)>,
    qos: HashMap<String, QosProfile>,
    default_qos: QosProfile,
    counters: HashMap<String, TopicCounters>,
    gaps: HashMap<String, GapCounter>,
}

impl<W: Write + Seek> Recorder<W> {
    pub fn new(writer: BagWriter<W>) -> Self {
        Self {
            writer,
            channels: Vec::new(),
            channel_info: Vec::new(),
            log_time_range_ns: None,
            qos: HashMap::new(),
            default_qos: QosProfile::default(),
            counters: HashMap::new(),
            gaps: HashMap::new(),
        }
    }

    /// QoS recorded for topics without an explicit entry (what the publishers offered, as far
    /// as the CLI knows from liveliness tokens).
    pub fn set_default_qos(&mut self, qos: QosProfile) {
        self.default_qos = qos;
    }

    /// QoS recorded for `topic`; takes effect for channels created after the call.
    pub fn set_topic_qos(&mut self, topic: &str, qos: QosProfile) {
        self.qos.insert(topic.to_string(), qos);
    }

    pub fn record(&mut self, s: &Sample<'_>) -> Result<(), BagError> {
        let hash = s.type_hash.unwrap_or("");
        let index = match self
            .channels
            .iter()
            .position(|(t, ty, h, _)| t == s.topic && ty == s.type_name && h == hash)
        {
            Some(i) => i,
            None => {
                let qos = self.qos.get(s.topic).cloned().unwrap_or_else(|| self.default_qos.clone());
                let id = self.writer.add_channel(&ChannelSpec {
                    topic: s.topic.to_string(),
                    type_name: s.type_name.to_string(),
                    schema_text: s.schema_text.to_string(),
                    type_hash: s.type_hash.map(str::to_string),
                    qos: vec![qos.clone()],
                })?;
                self.channels.push((s.topic.to_string(), s.type_name.to_string(), hash.to_string(), id));
                self.channel_info.push((qos, 0));
                self.channels.len() - 1
            }
        };
        let id = self.channels[index].3;
        // MCAP sequence is u32; rmw sequence numbers are i64 from 1. Keep the low 32 bits so
        // gaps stay visible (a wrap after 4e9 messages is harmless).
        let sequence = s.sequence as u32;
        self.writer.write(id, sequence, s.recv_time_ns, s.source_time_ns, s.payload)?;
        self.channel_info[index].1 += 1;
        let t = s.recv_time_ns;
        let range = self.log_time_range_ns.get_or_insert((t, t));
        *range = (range.0.min(t), range.1.max(t));
        let c = match self.counters.get_mut(s.topic) {
            Some(c) => c,
            None => self.counters.entry(s.topic.to_string()).or_default(),
        };
        c.messages += 1;
        c.payload_bytes += s.payload.len() as u64;
        let g = match self.gaps.get_mut(s.topic) {
            Some(g) => g,
            None => self.gaps.entry(s.topic.to_string()).or_default(),
        };
        g.observe(s.publisher_gid, s.sequence);
        (c.missing, c.out_of_order, c.publishers) = (g.lost(), g.reordered(), g.publishers() as u64);
        Ok(())
    }

    /// Call periodically with the receive clock; closes a chunk older than the max age.
    pub fn tick(&mut self, now_ns: u64) -> Result<bool, BagError> {
        self.writer.flush_if_older(now_ns)
    }

    pub fn counters(&self) -> &HashMap<String, TopicCounters> {
        &self.counters
    }

    pub fn write_stats(&self) -> &WriteStats {
        self.writer.stats()
    }

    /// What rosbag2's `metadata.yaml` says about the bag so far, for bag file `file_name`.
    pub fn rosbag2_metadata(&self, file_name: &str) -> Rosbag2Metadata {
        let (start, end) = self.log_time_range_ns.unwrap_or((0, 0));
        let topics: Vec<TopicSummary> = self
            .channels
            .iter()
            .zip(&self.channel_info)
            .map(|((topic, ty, hash, _), (qos, n))| TopicSummary {
                name: topic.clone(),
                type_name: ty.clone(),
                type_hash: hash.clone(),
                qos: vec![qos.clone()],
                message_count: *n,
            })
            .collect();
        Rosbag2Metadata {
            file_name: file_name.to_owned(),
            starting_time_ns: start,
            duration_ns: end - start,
            message_count: topics.iter().map(|t| t.message_count).sum(),
            topics,
        }
    }

    /// Writes the summary, with the MCAP `rosbag2` Metadata record rosbag2's MCAP plugin reads
    /// first; returns the metadata (for `metadata.yaml`), the sink and the final counters.
    pub fn finish_rosbag2(
        mut self,
        file_name: &str,
        extra: BTreeMap<String, String>,
    ) -> Result<(Rosbag2Metadata, W, HashMap<String, TopicCounters>), BagError> {
        let meta = self.rosbag2_metadata(file_name);
        let entries = [(coax_bag::rosbag2::MCAP_METADATA_KEY.to_owned(), meta.serialized_metadata())];
        self.writer.write_metadata(coax_bag::rosbag2::MCAP_METADATA_NAME, entries.into_iter().collect())?;
        let (w, counters) = self.finish(extra)?;
        Ok((meta, w, counters))
    }

    /// Writes the [`LOSS_METADATA`] record (per-topic counts and `extra`), then the summary;
    /// returns the sink and the final counters.
    pub fn finish(
        mut self,
        extra: BTreeMap<String, String>,
    ) -> Result<(W, HashMap<String, TopicCounters>), BagError> {
        let mut entries = extra;
        for (topic, c) in &self.counters {
            entries.insert(format!("{topic}/messages"), c.messages.to_string());
            entries.insert(format!("{topic}/missing"), c.missing.to_string());
            entries.insert(format!("{topic}/out_of_order"), c.out_of_order.to_string());
            entries.insert(format!("{topic}/publishers"), c.publishers.to_string());
        }
        self.writer.write_metadata(LOSS_METADATA, entries)?;
        let w = self.writer.finish()?;
        Ok((w, self.counters))
    }
}
