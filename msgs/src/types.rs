//! Type identity of a message: ROS and DDS names, REP-2011 RIHS01 hash, `ros2msg` schema text.
//!
//! The hash follows `rosidl_generator_type_description`: the type description (fields only, no
//! constants, no default values) of the type and of every type it references, serialized as
//! Python's `json.dumps(..., separators=(', ', ': '))` would, then SHA-256.

use crate::cdr::{CdrError, CdrReader, CdrWriter};
use crate::field::CdrField;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// rosidl `FieldType` (the parts that enter the hash).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldType {
    /// rosidl type id, including the array/sequence offset
    pub type_id: u8,
    /// array size or sequence bound, 0 when unbounded
    pub capacity: u64,
    /// string bound, 0 when unbounded
    pub string_capacity: u64,
    /// `pkg/msg/Name` for nested types, empty otherwise
    pub nested_type_name: String,
}

/// One field of a type description.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldDescription {
    /// field name
    pub name: &'static str,
    /// its type
    pub field_type: FieldType,
    /// how the type is spelled in a `.msg` file
    pub msg_type: String,
}

/// rosidl `IndividualTypeDescription`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IndividualTypeDescription {
    /// `pkg/msg/Name`
    pub type_name: &'static str,
    /// fields in declaration order
    pub fields: Vec<FieldDescription>,
}

/// Everything the wire and bag layers need to know about a message type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TypeInfo {
    /// `sensor_msgs/msg/Image`
    pub ros_name: &'static str,
    /// `sensor_msgs::msg::dds_::Image_`
    pub dds_name: String,
    /// `RIHS01_<64 hex>`
    pub type_hash: String,
    /// full `ros2msg` schema text (root definition + `MSG:` sections of dependencies)
    pub schema_text: String,
}

/// A ROS 2 message type with a CDR codec and a type identity.
pub trait RosMessage: CdrField + Clone + std::fmt::Debug + PartialEq + Send + Sync + 'static {
    /// `pkg/msg/Name`
    const ROS_NAME: &'static str;
    /// The `.msg` definition text of this type alone (comments and constants included).
    const MSG_DEFINITION: &'static str;
    /// Fields in declaration order.
    fn fields() -> Vec<FieldDescription>;
    /// Cached type identity.
    fn type_info() -> &'static TypeInfo;
    /// Nested message types used directly by this type's fields.
    #[doc(hidden)]
    fn field_dependencies(out: &mut Vec<&'static str>);
}

/// Serialize a message into a ROS 2 CDR payload (encapsulation header included).
pub fn encode<M: RosMessage>(msg: &M) -> Vec<u8> {
    let mut w = CdrWriter::with_capacity(256);
    msg.write(&mut w);
    w.into_bytes()
}

/// Serialize into a writer with a capacity hint (large images avoid regrowth).
pub fn encode_with_capacity<M: RosMessage>(msg: &M, capacity: usize) -> Vec<u8> {
    let mut w = CdrWriter::with_capacity(capacity);
    msg.write(&mut w);
    w.into_bytes()
}

/// Decode a whole ROS 2 CDR payload; trailing bytes are an error.
pub fn decode<M: RosMessage>(payload: &[u8]) -> Result<M, CdrError> {
    let mut r = CdrReader::new(payload)?;
    let msg = M::read(&mut r, M::ROS_NAME)?;
    // FastCDR readers tolerate up to 3 bytes of end padding some writers add; nothing else.
    if r.remaining() > 0 && r.remaining() < 4 && payload[r.offset()..].iter().all(|b| *b == 0) {
        return Ok(msg);
    }
    r.finish()?;
    Ok(msg)
}

/// Decode the message `M` a payload begins with and ignore the rest: the `std_msgs/Header` that
/// opens an Image or a PointCloud2, read without touching the megabytes of data behind it. CDR
/// aligns relative to the body, so a message's first field reads the same alone as inside it.
pub fn decode_leading<M: RosMessage>(payload: &[u8]) -> Result<M, CdrError> {
    let mut r = CdrReader::new(payload)?;
    M::read(&mut r, M::ROS_NAME)
}

/// `sensor_msgs/msg/Image` → `sensor_msgs::msg::dds_::Image_`.
pub fn dds_name(ros_name: &str) -> String {
    let mut parts: Vec<&str> = ros_name.split('/').collect();
    let name = parts.pop().unwrap_or_default();
    format!("{}::dds_::{}_", parts.join("::"), name)
}

/// `sensor_msgs/msg/Image` → `sensor_msgs/Image` (how `.msg` files and `MSG:` lines name it).
pub fn short_name(ros_name: &str) -> String {
    ros_name.replacen("/msg/", "/", 1)
}

/// The individual description of `M` (fields only).
pub fn individual_description<M: RosMessage>() -> IndividualTypeDescription {
    IndividualTypeDescription { type_name: M::ROS_NAME, fields: M::fields() }
}

fn json_string(out: &mut String, s: &str) {
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            c if (c as u32) < 0x20 || (c as u32) > 0x7e => {
                let mut buf = [0u16; 2];
                for unit in c.encode_utf16(&mut buf) {
                    let _ = write!(out, "\\u{unit:04x}");
                }
            }
            c => out.push(c),
        }
    }
    out.push('"');
}

fn json_description(out: &mut String, d: &IndividualTypeDescription) {
    out.push_str("{\"type_name\": ");
    json_string(out, d.type_name);
    out.push_str(", \"fields\": [");
    for (i, f) in d.fields.iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        out.push_str("{\"name\": ");
        json_string(out, f.name);
        let _ = write!(
            out,
            ", \"type\": {{\"type_id\": {}, \"capacity\": {}, \"string_capacity\": {}, \"nested_type_name\": ",
            f.field_type.type_id, f.field_type.capacity, f.field_type.string_capacity
        );
        json_string(out, &f.field_type.nested_type_name);
        out.push_str("}}");
    }
    out.push_str("]}");
}

/// The JSON text whose SHA-256 is the RIHS01 hash (exposed for tests and debugging).
pub fn type_description_json<M: RosMessage>() -> String {
    let mut refs = BTreeMap::new();
    M::collect_referenced(&mut refs);
    refs.remove(M::ROS_NAME);
    let mut out = String::from("{\"type_description\": ");
    json_description(&mut out, &individual_description::<M>());
    out.push_str(", \"referenced_type_descriptions\": [");
    for (i, d) in refs.values().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        json_description(&mut out, d);
    }
    out.push_str("]}");
    out
}

/// RIHS01 hash of `M`.
pub fn rihs01<M: RosMessage>() -> String {
    let digest = Sha256::digest(type_description_json::<M>().as_bytes());
    let mut s = String::from("RIHS01_");
    for b in digest {
        let _ = write!(s, "{b:02x}");
    }
    s
}

/// Definition texts of every type reachable from `M`, keyed by ROS name.
pub type DefinitionMap = BTreeMap<&'static str, (&'static str, Vec<&'static str>)>;

/// Full `ros2msg` schema as rosbag2 writes it: the root definition, then for each dependency
/// (depth first, each once) a line of 80 `=`, `MSG: pkg/Name`, and its definition.
pub fn ros2msg_schema<M: RosMessage>() -> String {
    let mut defs: DefinitionMap = BTreeMap::new();
    <M as CdrField>::collect_definitions(&mut defs);
    let mut out = String::from(M::MSG_DEFINITION.trim_end_matches('\n'));
    let mut visited = vec![M::ROS_NAME];
    let mut deps = Vec::new();
    M::field_dependencies(&mut deps);
    append_dependencies(&mut out, &defs, &deps, &mut visited);
    out.push('\n');
    out
}

fn append_dependencies(
    out: &mut String,
    defs: &DefinitionMap,
    deps: &[&'static str],
    visited: &mut Vec<&'static str>,
) {
    let mut sorted: Vec<&'static str> = deps.to_vec();
    sorted.sort_by_key(|d| short_name(d));
    sorted.dedup();
    for dep in sorted {
        if visited.contains(&dep) {
            continue;
        }
        visited.push(dep);
        if let Some((text, sub)) = defs.get(dep) {
            out.push('\n');
            out.push_str(&"=".repeat(80));
            out.push('\n');
            let _ = write!(out, "MSG: {}\n{}", short_name(dep), text.trim_end_matches('\n'));
            append_dependencies(out, defs, sub, visited);
        }
    }
}

/// Build the cached [`TypeInfo`] of `M`.
pub fn build_type_info<M: RosMessage>() -> TypeInfo {
    TypeInfo {
        ros_name: M::ROS_NAME,
        dds_name: dds_name(M::ROS_NAME),
        type_hash: rihs01::<M>(),
        schema_text: ros2msg_schema::<M>(),
    }
}

/// Write `msg` into an existing writer (used by nested messages).
#[doc(hidden)]
pub fn write_nested<M: CdrField>(msg: &M, w: &mut CdrWriter) {
    msg.write(w);
}

/// Define a ROS message struct with its codec and type identity.
#[macro_export]
macro_rules! ros_message {
    (
        $(#[$meta:meta])*
        pub struct $name:ident = $ros:literal, definition = $def:expr, {
            $( $(#[$fmeta:meta])* pub $field:ident : $fty:ty ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, PartialEq, Default)]
        pub struct $name {
            $( $(#[$fmeta])* pub $field: $fty ),*
        }

        impl $crate::field::CdrField for $name {
            const MIN_WIRE_BYTES: usize = 0 $( + <$fty as $crate::field::CdrField>::MIN_WIRE_BYTES )*;
            fn write(&self, w: &mut $crate::cdr::CdrWriter) {
                $( $crate::field::CdrField::write(&self.$field, w); )*
            }
            fn read(
                r: &mut $crate::cdr::CdrReader<'_>,
                _what: &'static str,
            ) -> Result<Self, $crate::cdr::CdrError> {
                Ok(Self {
                    $( $field: <$fty as $crate::field::CdrField>::read(
                        r, concat!($ros, ".", stringify!($field)))?, )*
                })
            }
            fn field_type() -> $crate::types::FieldType {
                $crate::types::FieldType {
                    type_id: $crate::field::type_id::NESTED_TYPE,
                    capacity: 0,
                    string_capacity: 0,
                    nested_type_name: $ros.to_owned(),
                }
            }
            fn msg_type() -> String {
                $crate::types::short_name($ros)
            }
            fn collect_referenced(
                out: &mut std::collections::BTreeMap<&'static str, $crate::types::IndividualTypeDescription>,
            ) {
                if out.contains_key($ros) {
                    return;
                }
                out.insert($ros, $crate::types::individual_description::<Self>());
                $( <$fty as $crate::field::CdrField>::collect_referenced(out); )*
            }
            fn direct_dependencies(out: &mut Vec<&'static str>) {
                out.push($ros);
            }
            fn collect_definitions(out: &mut $crate::types::DefinitionMap) {
                if out.contains_key($ros) {
                    return;
                }
                let mut deps = Vec::new();
                <Self as $crate::types::RosMessage>::field_dependencies(&mut deps);
                out.insert($ros, ($def, deps));
                $( <$fty as $crate::field::CdrField>::collect_definitions(out); )*
            }
        }

        impl $crate::types::RosMessage for $name {
            const ROS_NAME: &'static str = $ros;
            const MSG_DEFINITION: &'static str = $def;
            fn fields() -> Vec<$crate::types::FieldDescription> {
                vec![ $( $crate::types::FieldDescription {
                    name: stringify!($field),
                    field_type: <$fty as $crate::field::CdrField>::field_type(),
                    msg_type: <$fty as $crate::field::CdrField>::msg_type(),
                } ),* ]
            }
            fn type_info() -> &'static $crate::types::TypeInfo {
                static INFO: std::sync::OnceLock<$crate::types::TypeInfo> = std::sync::OnceLock::new();
                INFO.get_or_init($crate::types::build_type_info::<Self>)
            }
            fn field_dependencies(out: &mut Vec<&'static str>) {
                $( <$fty as $crate::field::CdrField>::direct_dependencies(out); )*
            }
        }
    };
}

/// Parse a `.msg` definition into (type, name) pairs of its fields, dropping comments and
/// constants; used to check that the `.msg` files and the Rust types agree.
pub fn msg_fields(definition: &str) -> Vec<(String, String)> {
    definition
        .lines()
        .filter_map(|line| {
            let line = line.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                return None;
            }
            let mut parts = line.split_whitespace();
            let ty = parts.next()?.to_owned();
            let rest: String = parts.collect::<Vec<_>>().join(" ");
            // constants: `uint8 INT8 = 1` or `uint8 INT8=1`
            if rest.contains('=') {
                return None;
            }
            let name = rest.split_whitespace().next()?.to_owned();
            Some((ty, name))
        })
        .collect()
}

/// Type identity (names, RIHS01 hash, `ros2msg` schema text) of every message type this crate
/// defines, looked up by ROS name (`sensor_msgs/msg/Image`). `coax bag record` takes schemas
/// from here, and `coax bag play` fills in the hash of bags whose channels lack
/// `topic_type_hash` metadata (rosbags, Python `mcap`). `None` for types outside the crate.
pub fn schema_for(ros_name: &str) -> Option<&'static TypeInfo> {
    use crate::coax::{
        CalibrationTarget, LensCommand, LensState, PatternState, RawFrame, SubrangeDepth, SubrangeSchedule,
    };
    use crate::ros::builtin_interfaces::Time;
    use crate::ros::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
    use crate::ros::geometry_msgs::{Quaternion, Transform, TransformStamped, Vector3};
    use crate::ros::sensor_msgs::{
        CameraInfo, CompressedImage, Image, PointCloud2, PointField, RegionOfInterest,
    };
    use crate::ros::std_msgs::Header;
    use crate::ros::tf2_msgs::TFMessage;
    fn info<M: RosMessage>(ros_name: &str) -> Option<&'static TypeInfo> {
        (ros_name == M::ROS_NAME).then(M::type_info)
    }
    info::<Time>(ros_name)
        .or_else(|| info::<Header>(ros_name))
        .or_else(|| info::<Image>(ros_name))
        .or_else(|| info::<PointField>(ros_name))
        .or_else(|| info::<PointCloud2>(ros_name))
        .or_else(|| info::<RegionOfInterest>(ros_name))
        .or_else(|| info::<CameraInfo>(ros_name))
        .or_else(|| info::<KeyValue>(ros_name))
        .or_else(|| info::<DiagnosticStatus>(ros_name))
        .or_else(|| info::<DiagnosticArray>(ros_name))
        .or_else(|| info::<RawFrame>(ros_name))
        .or_else(|| info::<CalibrationTarget>(ros_name))
        .or_else(|| info::<LensState>(ros_name))
        .or_else(|| info::<LensCommand>(ros_name))
        .or_else(|| info::<PatternState>(ros_name))
        .or_else(|| info::<SubrangeDepth>(ros_name))
        .or_else(|| info::<SubrangeSchedule>(ros_name))
        .or_else(|| info::<CompressedImage>(ros_name))
        .or_else(|| info::<Vector3>(ros_name))
        .or_else(|| info::<Quaternion>(ros_name))
        .or_else(|| info::<Transform>(ros_name))
        .or_else(|| info::<TransformStamped>(ros_name))
        .or_else(|| info::<TFMessage>(ros_name))
}
