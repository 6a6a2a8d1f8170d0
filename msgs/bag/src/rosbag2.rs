//! The rosbag2 directory layout: `metadata.yaml` (`rosbag2_bagfile_information`, version 9)
//! beside the `.mcap` file, which is what `ros2 bag info DIR` / `ros2 bag play DIR` and the
//! `rosbags` directory reader open.
//!
//! The YAML is written by hand (no YAML library): every key is fixed, the values are numbers and
//! ROS names, and strings are double-quoted with the escapes YAML defines, so nothing a topic
//! name holds can break the document. Field set and layout follow rosbag2's `yaml.hpp` for
//! version 9: QoS profiles as a list of mappings with lower-case policy names (versions ≤ 8 put
//! them in a YAML string), `type_description_hash` per topic, `ros_distro`, `custom_data` as a
//! mapping (`{}`: rosbag2 decodes it into a map, which a YAML null would not convert to).
//!
//! The same text, without the top-level key, goes into the MCAP's `rosbag2` Metadata record
//! (`serialized_metadata`), which rosbag2's MCAP plugin reads when it opens the file alone.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::BagError;
use crate::qos::QosProfile;

/// File name of the metadata beside the bag file.
pub const METADATA_FILE: &str = "metadata.yaml";
/// `rosbag2_bagfile_information.version` written (Jazzy and later).
pub const VERSION: u32 = 9;
/// MCAP Metadata record rosbag2 writes: its name and key.
pub const MCAP_METADATA_NAME: &str = "rosbag2";
/// Key of the metadata YAML in the [`MCAP_METADATA_NAME`] record.
pub const MCAP_METADATA_KEY: &str = "serialized_metadata";
/// `ros_distro` value: the tool that wrote the bag, as `rosbags` writes `rosbags`.
pub const ROS_DISTRO: &str = "coax";

/// One topic (one channel) of the bag.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicSummary {
    /// ROS topic name, e.g. `/coax/points`.
    pub name: String,
    /// ROS type name, e.g. `sensor_msgs/msg/PointCloud2`.
    pub type_name: String,
    /// `RIHS01_…` hash, empty when unknown.
    pub type_hash: String,
    /// QoS offered by the publisher(s).
    pub qos: Vec<QosProfile>,
    /// Messages of this topic in the bag.
    pub message_count: u64,
}

/// What `metadata.yaml` says about a one-file bag.
#[derive(Debug, Clone, PartialEq)]
pub struct Rosbag2Metadata {
    /// Bag file name, relative to the directory (e.g. `run_0.mcap`).
    pub file_name: String,
    /// Earliest log (receive) time, ns since the epoch; 0 for an empty bag.
    pub starting_time_ns: u64,
    /// Latest minus earliest log time, ns.
    pub duration_ns: u64,
    /// Messages in the bag.
    pub message_count: u64,
    /// Topics with their counts, in channel order.
    pub topics: Vec<TopicSummary>,
}

/// A double-quoted YAML scalar: `\` and `"` escaped, control characters as `\xNN`/`\n`.
fn quoted(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            c if (c as u32) < 0x20 || c as u32 == 0x7f => {
                let _ = write!(out, "\\x{:02x}", c as u32);
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

impl Rosbag2Metadata {
    /// The `rosbag2_bagfile_information` mapping's body, each line indented by `indent`.
    fn body(&self, indent: &str) -> String {
        let mut y = String::new();
        let mut line = |depth: usize, text: &str| {
            y.push_str(indent);
            for _ in 0..depth {
                y.push_str("  ");
            }
            y.push_str(text);
            y.push('\n');
        };
        line(0, &format!("version: {VERSION}"));
        line(0, "storage_identifier: mcap");
        line(0, "duration:");
        line(1, &format!("nanoseconds: {}", self.duration_ns));
        line(0, "starting_time:");
        line(1, &format!("nanoseconds_since_epoch: {}", self.starting_time_ns));
        line(0, &format!("message_count: {}", self.message_count));
        if self.topics.is_empty() {
            line(0, "topics_with_message_count: []");
        } else {
            line(0, "topics_with_message_count:");
        }
        for t in &self.topics {
            line(1, "- topic_metadata:");
            line(3, &format!("name: {}", quoted(&t.name)));
            line(3, &format!("type: {}", quoted(&t.type_name)));
            line(3, "serialization_format: cdr");
            if t.qos.is_empty() {
                line(3, "offered_qos_profiles: []");
            } else {
                line(3, "offered_qos_profiles:");
                for q in &t.qos {
                    // the MCAP channel's YAML entry, re-indented under the key
                    for l in q.to_rosbag2_yaml_entry().lines() {
                        line(4, l);
                    }
                }
            }
            line(3, &format!("type_description_hash: {}", quoted(&t.type_hash)));
            line(2, &format!("message_count: {}", t.message_count));
        }
        line(0, "compression_format: \"\"");
        line(0, "compression_mode: \"\"");
        line(0, "relative_file_paths:");
        line(1, &format!("- {}", quoted(&self.file_name)));
        line(0, "files:");
        line(1, &format!("- path: {}", quoted(&self.file_name)));
        line(2, "starting_time:");
        line(3, &format!("nanoseconds_since_epoch: {}", self.starting_time_ns));
        line(2, "duration:");
        line(3, &format!("nanoseconds: {}", self.duration_ns));
        line(2, &format!("message_count: {}", self.message_count));
        line(0, "custom_data: {}");
        line(0, &format!("ros_distro: {}", quoted(ROS_DISTRO)));
        y
    }

    /// The whole `metadata.yaml` document.
    pub fn to_yaml(&self) -> String {
        format!("rosbag2_bagfile_information:\n{}", self.body("  "))
    }

    /// The MCAP `rosbag2` record's `serialized_metadata` value (the mapping without its key).
    pub fn serialized_metadata(&self) -> String {
        self.body("")
    }

    /// Writes `dir/metadata.yaml` through a temporary file renamed into place, so a reader never
    /// sees half a file.
    pub fn write_to_dir(&self, dir: &Path) -> Result<PathBuf, BagError> {
        let path = dir.join(METADATA_FILE);
        let tmp = dir.join(format!(".{METADATA_FILE}.tmp"));
        std::fs::write(&tmp, self.to_yaml()).map_err(|source| BagError::Io { path: tmp.clone(), source })?;
        std::fs::rename(&tmp, &path).map_err(|source| BagError::Io { path: path.clone(), source })?;
        Ok(path)
    }
}

/// The bag file name rosbag2 gives the first file of directory `dir`: `<dir name>_0.mcap`.
pub fn bag_file_name(dir: &Path) -> String {
    let stem = dir.file_name().and_then(|n| n.to_str()).filter(|s| !s.is_empty()).unwrap_or("rosbag2");
    format!("{stem}_0.mcap")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Rosbag2Metadata {
        Rosbag2Metadata {
            file_name: "run_0.mcap".into(),
            starting_time_ns: 1_700_000_000_000_000_000,
            duration_ns: 2_500_000_000,
            message_count: 7,
            topics: vec![TopicSummary {
                name: "/coax/points".into(),
                type_name: "sensor_msgs/msg/PointCloud2".into(),
                type_hash: "RIHS01_ab".into(),
                qos: vec![QosProfile::default()],
                message_count: 7,
            }],
        }
    }

    #[test]
    fn document_layout_is_rosbag2_version_9() {
        let y = sample().to_yaml();
        let expected = "rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 2500000000
  starting_time:
    nanoseconds_since_epoch: 1700000000000000000
  message_count: 7
  topics_with_message_count:
    - topic_metadata:
        name: \"/coax/points\"
        type: \"sensor_msgs/msg/PointCloud2\"
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 10
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: \"RIHS01_ab\"
      message_count: 7
  compression_format: \"\"
  compression_mode: \"\"
  relative_file_paths:
    - \"run_0.mcap\"
  files:
    - path: \"run_0.mcap\"
      starting_time:
        nanoseconds_since_epoch: 1700000000000000000
      duration:
        nanoseconds: 2500000000
      message_count: 7
  custom_data: {}
  ros_distro: \"coax\"
";
        assert_eq!(y, expected);
    }

    #[test]
    fn strings_are_escaped_and_names_derive_from_the_directory() {
        assert_eq!(quoted("a\"b\\c\nd\u{1}"), "\"a\\\"b\\\\c\\nd\\x01\"");
        assert_eq!(bag_file_name(Path::new("/tmp/run")), "run_0.mcap");
        assert_eq!(bag_file_name(Path::new("/")), "rosbag2_0.mcap");
        let empty = Rosbag2Metadata { topics: vec![], message_count: 0, ..sample() };
        assert!(empty.to_yaml().contains("  topics_with_message_count: []\n"));
        assert!(sample().serialized_metadata().starts_with("version: 9\nstorage_identifier: mcap\n"));
    }
}
