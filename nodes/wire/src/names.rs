//! ROS 2 names and rmw_zenoh data key expressions (interop.md §1.2).
//!
//! Data key: `<domain>/<fully qualified topic name without the leading '/'>/<dds type>/<type hash>`,
//! e.g. `0/coax/points/sensor_msgs::msg::dds_::PointCloud2_/RIHS01_9198…`. Inner `/` of the topic are
//! kept (not mangled), so a recorder can subscribe to `<domain>/coax/**` and recover topic, type
//! and hash from each sample's key with [`parse_topic_key`]: the last two chunks are type and hash,
//! everything between the domain and them is the topic.
//!
//! Names are validated with the ROS 2 rules (rcl `validate_topic_name`, `validate_node_name`):
//! tokens of `[A-Za-z0-9_]` not starting with a digit. That also guarantees the result is a valid
//! zenoh key expression (no `*`, `$`, `#`, `?`, empty chunks).

use coax_msgs::RosMessage;

use crate::error::WireError;

/// Type identity as it appears on the wire; for topics whose Rust type is not known (bag play).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct TopicType {
    /// `sensor_msgs/msg/PointCloud2`
    pub ros_name: String,
    /// `sensor_msgs::msg::dds_::PointCloud2_`
    pub dds_name: String,
    /// `RIHS01_<64 hex>`
    pub type_hash: String,
}

impl TopicType {
    /// The identity of a Rust message type.
    pub fn of<M: RosMessage>() -> Self {
        let info = M::type_info();
        Self {
            ros_name: info.ros_name.to_owned(),
            dds_name: info.dds_name.clone(),
            type_hash: info.type_hash.clone(),
        }
    }

    /// Build from a ROS type name and hash, deriving the DDS name; both are validated.
    pub fn new(ros_name: &str, type_hash: &str) -> Result<Self, WireError> {
        let dds_name = dds_name_from_ros(ros_name)?;
        validate_type_hash(type_hash)?;
        Ok(Self { ros_name: ros_name.to_owned(), dds_name, type_hash: type_hash.to_owned() })
    }

    /// Check that the three strings are well formed and agree with each other.
    pub fn validate(&self) -> Result<(), WireError> {
        let expected = dds_name_from_ros(&self.ros_name)?;
        if expected != self.dds_name {
            return Err(WireError::InvalidName {
                what: "DDS type name",
                name: self.dds_name.clone(),
                reason: "does not match the ROS type name",
            });
        }
        validate_type_hash(&self.type_hash)
    }
}

/// A parsed data key expression.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct TopicKey {
    /// ROS domain id
    pub domain_id: u32,
    /// fully qualified topic name, with its leading `/`
    pub topic: String,
    /// the type found in the key
    pub topic_type: TopicType,
}

impl TopicKey {
    /// The key expression string.
    pub fn key_expr(&self) -> String {
        topic_key(self.domain_id, &self.topic, &self.topic_type)
    }
}

fn is_token_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

fn validate_tokens(what: &'static str, name: &str, body: &str) -> Result<(), WireError> {
    let err = |reason| WireError::InvalidName { what, name: name.to_owned(), reason };
    for token in body.split('/') {
        if token.is_empty() {
            return Err(err("contains an empty token ('//' or a trailing '/')"));
        }
        if !token.chars().all(is_token_char) {
            return Err(err("tokens may only contain [A-Za-z0-9_]"));
        }
        if token.starts_with(|c: char| c.is_ascii_digit()) {
            return Err(err("a token may not start with a digit"));
        }
    }
    Ok(())
}

/// Validate a node name (`[A-Za-z_][A-Za-z0-9_]*`, at most 255 characters).
pub fn validate_node_name(name: &str) -> Result<(), WireError> {
    let err = |reason| WireError::InvalidName { what: "node name", name: name.to_owned(), reason };
    if name.is_empty() {
        return Err(err("is empty"));
    }
    if name.len() > 255 {
        return Err(err("is longer than 255 characters"));
    }
    if name.contains('/') {
        return Err(err("may not contain '/'"));
    }
    validate_tokens("node name", name, name)
}

/// Validate a node namespace: `/` or an absolute name like `/robot1/sensors`.
pub fn validate_namespace(ns: &str) -> Result<(), WireError> {
    if ns == "/" {
        return Ok(());
    }
    let Some(body) = ns.strip_prefix('/') else {
        return Err(WireError::InvalidName {
            what: "namespace",
            name: ns.to_owned(),
            reason: "must start with '/'",
        });
    };
    validate_tokens("namespace", ns, body)
}

/// Fully qualified topic name: absolute names stay, relative names are put under `namespace`.
/// `~` (private) and `{}` substitutions are not supported.
pub fn fully_qualified_topic(namespace: &str, topic: &str) -> Result<String, WireError> {
    validate_namespace(namespace)?;
    let fqn = if topic.starts_with('/') {
        topic.to_owned()
    } else if namespace == "/" {
        format!("/{topic}")
    } else {
        format!("{namespace}/{topic}")
    };
    let body = &fqn[1..];
    if body.is_empty() {
        return Err(WireError::InvalidName {
            what: "topic name",
            name: topic.to_owned(),
            reason: "is empty",
        });
    }
    validate_tokens("topic name", topic, body)?;
    Ok(fqn)
}

/// `sensor_msgs/msg/Image` → `sensor_msgs::msg::dds_::Image_` (rosidl `_create_type_name`).
pub fn dds_name_from_ros(ros_name: &str) -> Result<String, WireError> {
    let err = |reason| WireError::InvalidName { what: "ROS type name", name: ros_name.to_owned(), reason };
    let parts: Vec<&str> = ros_name.split('/').collect();
    let [pkg, kind, name] = parts.as_slice() else {
        return Err(err("expected <package>/<msg|srv>/<Name>"));
    };
    if !matches!(*kind, "msg" | "srv") {
        return Err(err("middle part must be msg or srv"));
    }
    if pkg.is_empty()
        || name.is_empty()
        || !pkg.chars().all(is_token_char)
        || !name.chars().all(is_token_char)
    {
        return Err(err("package and name must be non-empty [A-Za-z0-9_]"));
    }
    Ok(format!("{pkg}::{kind}::dds_::{name}_"))
}

/// `sensor_msgs::msg::dds_::Image_` → `sensor_msgs/msg/Image`.
pub fn ros_name_from_dds(dds_name: &str) -> Result<String, WireError> {
    let err = |reason| WireError::InvalidName { what: "DDS type name", name: dds_name.to_owned(), reason };
    let parts: Vec<&str> = dds_name.split("::").collect();
    let [pkg, kind, "dds_", name] = parts.as_slice() else {
        return Err(err("expected <package>::<msg|srv>::dds_::<Name>_"));
    };
    let Some(name) = name.strip_suffix('_') else {
        return Err(err("type name must end with '_'"));
    };
    let ros = format!("{pkg}/{kind}/{name}");
    // re-derive to apply the same character rules in both directions
    dds_name_from_ros(&ros).map_err(|_| err("package or name has invalid characters"))?;
    Ok(ros)
}

/// Accept `RIHS01_` + 64 lowercase hex digits (REP-2011).
pub fn validate_type_hash(hash: &str) -> Result<(), WireError> {
    let ok = hash.strip_prefix("RIHS01_").is_some_and(|hex| {
        hex.len() == 64 && hex.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
    });
    if ok {
        Ok(())
    } else {
        Err(WireError::InvalidName {
            what: "type hash",
            name: hash.to_owned(),
            reason: "expected RIHS01_ + 64 lowercase hex digits",
        })
    }
}

/// The data key expression of `topic_fqn` (which must be fully qualified, see
/// [`fully_qualified_topic`]).
pub fn topic_key(domain_id: u32, topic_fqn: &str, ty: &TopicType) -> String {
    let name = topic_fqn.trim_start_matches('/').trim_end_matches('/');
    format!("{domain_id}/{name}/{}/{}", ty.dds_name, ty.type_hash)
}

/// Parse a data key expression back into domain, topic and type.
pub fn parse_topic_key(key: &str) -> Result<TopicKey, WireError> {
    let bad = |reason| WireError::BadTopicKey { key: key.to_owned(), reason };
    let parts: Vec<&str> = key.split('/').collect();
    if parts.len() < 4 {
        return Err(bad("fewer than 4 '/'-separated chunks"));
    }
    let domain_id = parts[0].parse::<u32>().map_err(|_| bad("first chunk is not a domain id"))?;
    let type_hash = parts[parts.len() - 1];
    let dds_name = parts[parts.len() - 2];
    let topic = format!("/{}", parts[1..parts.len() - 2].join("/"));
    validate_tokens("topic name", &topic, &topic[1..])
        .map_err(|_| bad("topic part is not a valid ROS topic name"))?;
    let ros_name =
        ros_name_from_dds(dds_name).map_err(|_| bad("second-to-last chunk is not a DDS type name"))?;
    validate_type_hash(type_hash).map_err(|_| bad("last chunk is not an RIHS01 type hash"))?;
    Ok(TopicKey {
        domain_id,
        topic,
        topic_type: TopicType { ros_name, dds_name: dds_name.to_owned(), type_hash: type_hash.to_owned() },
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use coax_msgs::sensor_msgs::PointCloud2;

    const STRING_HASH: &str = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18";
    const ADD_TWO_INTS_HASH: &str = "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a";
    const POINTCLOUD2_HASH: &str = "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5";

    fn string_type() -> TopicType {
        TopicType::new("std_msgs/msg/String", STRING_HASH).unwrap()
    }

    #[test]
    fn design_md_key_examples() {
        assert_eq!(
            topic_key(0, &fully_qualified_topic("/", "chatter").unwrap(), &string_type()),
            format!("0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}")
        );
        assert_eq!(
            topic_key(0, &fully_qualified_topic("/robot1", "chatter").unwrap(), &string_type()),
            format!("0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}")
        );
        let srv = TopicType::new("example_interfaces/srv/AddTwoInts", ADD_TWO_INTS_HASH).unwrap();
        assert_eq!(
            topic_key(2, "/add_two_ints", &srv),
            format!("2/add_two_ints/example_interfaces::srv::dds_::AddTwoInts_/{ADD_TWO_INTS_HASH}")
        );
    }

    #[test]
    fn coax_points_key_and_round_trip() {
        let ty = TopicType::of::<PointCloud2>();
        assert_eq!(ty.type_hash, POINTCLOUD2_HASH);
        let key = topic_key(0, coax_msgs::topics::POINTS, &ty);
        assert_eq!(key, format!("0/coax/points/sensor_msgs::msg::dds_::PointCloud2_/{POINTCLOUD2_HASH}"));
        let parsed = parse_topic_key(&key).unwrap();
        assert_eq!(parsed, TopicKey { domain_id: 0, topic: "/coax/points".into(), topic_type: ty });
        assert_eq!(parsed.key_expr(), key);
    }

    #[test]
    fn fqn_rules() {
        assert_eq!(fully_qualified_topic("/", "/coax/points").unwrap(), "/coax/points");
        assert_eq!(fully_qualified_topic("/robot1", "/coax/points").unwrap(), "/coax/points");
        assert_eq!(fully_qualified_topic("/robot1", "coax/points").unwrap(), "/robot1/coax/points");
        for bad in ["", "/", "a//b", "a/", "1abc", "a/2b", "~/x", "a*", "a b", "{node}/x"] {
            assert!(fully_qualified_topic("/", bad).is_err(), "{bad:?}");
        }
        for bad_ns in ["", "robot", "/robot/", "//", "/ro bot"] {
            assert!(fully_qualified_topic(bad_ns, "x").is_err(), "{bad_ns:?}");
        }
    }

    #[test]
    fn node_name_rules() {
        validate_node_name("lens_controller").unwrap();
        validate_node_name("_private2").unwrap();
        for bad in ["", "2d", "a/b", "a-b", "a.b", &"x".repeat(256)] {
            assert!(validate_node_name(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn dds_names_both_ways() {
        assert_eq!(dds_name_from_ros("sensor_msgs/msg/Image").unwrap(), "sensor_msgs::msg::dds_::Image_");
        assert_eq!(
            ros_name_from_dds("coax_msgs::msg::dds_::LensCommand_").unwrap(),
            "coax_msgs/msg/LensCommand"
        );
        for bad in ["sensor_msgs/Image", "a/b/c/d", "a/typ/B", "/msg/B", "a/msg/"] {
            assert!(dds_name_from_ros(bad).is_err(), "{bad:?}");
        }
        for bad in [
            "sensor_msgs::msg::Image_",
            "a::msg::dds_::B",
            "a::msg::dds_::_",
            "a::msg::x_::B_",
            "a*::msg::dds_::B_",
        ] {
            assert!(ros_name_from_dds(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn topic_type_validation() {
        string_type().validate().unwrap();
        let mut ty = string_type();
        ty.dds_name = "std_msgs::msg::dds_::Int32_".into();
        assert!(ty.validate().is_err());
        assert!(TopicType::new("std_msgs/msg/String", "RIHS01_DF66").is_err());
        assert!(TopicType::new("std_msgs/msg/String", "TypeHashNotSupported").is_err());
        assert!(TopicType::new("std_msgs/msg/String", &STRING_HASH.to_uppercase()).is_err());
    }

    #[test]
    fn parse_rejects_malformed_keys() {
        let good_tail = format!("std_msgs::msg::dds_::String_/{STRING_HASH}");
        for bad in [
            String::new(),
            "0/chatter".to_owned(),
            format!("x/chatter/{good_tail}"),
            format!("-1/chatter/{good_tail}"),
            format!("0/{good_tail}"),
            format!("0/cha*ter/{good_tail}"),
            format!("0/chatter/std_msgs::msg::String_/{STRING_HASH}"),
            "0/chatter/std_msgs::msg::dds_::String_/TypeHashNotSupported".to_owned(),
            "@ros2_lv/0/abc/0/0/NN/%/%/listener".to_owned(),
        ] {
            assert!(matches!(parse_topic_key(&bad), Err(WireError::BadTopicKey { .. })), "{bad:?}");
        }
    }
}
