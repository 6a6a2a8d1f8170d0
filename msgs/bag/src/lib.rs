//! Coax bags: MCAP files with the `ros2` profile that rosbag2, Foxglove and the Python
//! `mcap`/`rosbags` readers open (DESIGN.md §4).
//!
//! - [`BagWriter`] writes ros2-profile MCAP with `ros2msg` schemas, `cdr` channels,
//!   `offered_qos_profiles`/`topic_type_hash` metadata and zstd (or uncompressed) chunks that
//!   are closed by size and by age, so a killed recording keeps its complete chunks.
//! - [`BagReader`] reads via the summary, or scans linearly and recovers every intact chunk
//!   ([`OpenMode::Recover`]: past damage, resynchronising on the next valid chunk); damage is a
//!   [`BagError`] naming the byte offset and saying what is wrong.
//! - [`verify`] reads the whole file and checks every chunk's CRC and every record's framing,
//!   reporting each chunk's state ([`VerifyReport`]).
//!
//! - [`rosbag2`] writes the `metadata.yaml` of the rosbag2 directory layout.
//!
//! No zenoh here: the crate works on payload bytes and channel descriptions. The recorder and
//! player that sit on the bus are nodes (`nodes/bag_recorder`, `nodes/bag_player`).
//!
//! ```
//! use coax_bag::{BagReader, BagWriter, ChannelSpec, MessageFilter, QosProfile, WriterOptions};
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("x.mcap");
//! let mut w = BagWriter::create(&path, WriterOptions::default()).unwrap();
//! let ch = w.add_channel(&ChannelSpec {
//!     topic: "/chatter".into(), type_name: "std_msgs/msg/String".into(),
//!     schema_text: "string data".into(), type_hash: None, qos: vec![QosProfile::default()],
//! }).unwrap();
//! w.write(ch, 1, 10, 10, &[0, 1, 0, 0, 3, 0, 0, 0, b'h', b'i', 0]).unwrap();
//! w.finish().unwrap();
//! let r = BagReader::open(&path).unwrap();
//! assert_eq!(r.info().message_count, 1);
//! let m = r.messages(&MessageFilter::default()).next().unwrap().unwrap();
//! assert_eq!(m.channel.topic, "/chatter");
//! ```
#![forbid(unsafe_code)]

mod error;
pub mod format;
pub mod qos;
pub mod reader;
pub mod rosbag2;
mod scan;
pub mod writer;

pub use error::{BagError, DamageKind};
pub use qos::{Durability, History, Liveliness, QosProfile, Reliability, offered_qos_profiles_yaml};
pub use reader::{
    BagInfo, BagMessage, BagReader, ChannelInfo, IndexSource, MessageFilter, Messages, OpenMode, Payload,
    ReadOptions, RecoveryReport, ScanIssue, TopicInfo,
};
pub use rosbag2::{Rosbag2Metadata, TopicSummary};
pub use scan::{ChunkCheck, CrcCheck, SummaryState, VerifyReport, verify};
pub use writer::{BagWriter, ChannelId, ChannelSpec, Compression, WriteStats, WriterOptions};
