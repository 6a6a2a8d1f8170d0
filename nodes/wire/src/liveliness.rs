//! rmw_zenoh liveliness tokens (graph discovery, interop.md §1.5) and GIDs.
//!
//! ```text
//! node:   @ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node_name>
//! entity: @ros2_lv/<domain>/<zid>/<nid>/<eid>/<kind>/<enclave>/<namespace>/<node_name>/<topic>/<dds_type>/<type_hash>/<qos>
//! ```
//!
//! Every part goes through `mangle_name` (`/` → `%`), so the namespace `/` becomes `%` and the topic
//! `/coax/points` becomes `%coax%points`. The GID rmw_zenoh reports for an entity is the XXH3-128 of
//! its liveliness key expression, low 64 bits first (`u128::to_le_bytes`); using the same derivation
//! keeps `ros2 topic info -v` GIDs consistent with the attachment's.

use crate::attachment::GID_LEN;
use crate::names::TopicType;
use crate::qos::Qos;

/// Admin-space prefix of every token; `@` makes it a hermetic chunk that `**` never matches.
pub const ADMIN_SPACE: &str = "@ros2_lv";

/// Kind of graph entity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EntityKind {
    /// `NN`
    Node,
    /// `MP`
    Publisher,
    /// `MS`
    Subscription,
}

impl EntityKind {
    /// The two-letter code in the token.
    pub fn code(self) -> &'static str {
        match self {
            Self::Node => "NN",
            Self::Publisher => "MP",
            Self::Subscription => "MS",
        }
    }
}

/// What identifies a node in the graph.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeIdentity {
    /// ROS domain id
    pub domain_id: u32,
    /// zenoh session id (`ZenohId::to_string()`, lowercase hex)
    pub zid: String,
    /// node id within the session (rmw_zenoh: a context-wide counter)
    pub node_id: u32,
    /// security enclave, `/` when unused
    pub enclave: String,
    /// node namespace, `/` or absolute
    pub namespace: String,
    /// node name
    pub name: String,
}

/// `/` → `%` (rmw_zenoh `mangle_name`).
pub fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// `%` → `/` (rmw_zenoh `demangle_name`).
pub fn demangle(name: &str) -> String {
    name.replace('%', "/")
}

fn prefix(node: &NodeIdentity, entity_id: u32, kind: EntityKind) -> String {
    format!(
        "{ADMIN_SPACE}/{}/{}/{}/{entity_id}/{}/{}/{}/{}",
        node.domain_id,
        node.zid,
        node.node_id,
        kind.code(),
        mangle(&node.enclave),
        mangle(&node.namespace),
        mangle(&node.name)
    )
}

/// The node (`NN`) token; its entity id is the node id.
pub fn node_token(node: &NodeIdentity) -> String {
    prefix(node, node.node_id, EntityKind::Node)
}

/// A publisher (`MP`) or subscription (`MS`) token for `topic_fqn`.
pub fn entity_token(
    node: &NodeIdentity,
    entity_id: u32,
    kind: EntityKind,
    topic_fqn: &str,
    ty: &TopicType,
    qos: &Qos,
) -> String {
    format!(
        "{}/{}/{}/{}/{}",
        prefix(node, entity_id, kind),
        mangle(topic_fqn),
        mangle(&ty.dds_name),
        mangle(&ty.type_hash),
        qos.to_keyexpr()
    )
}

/// The entity GID: XXH3-128 of the liveliness key expression, little endian.
pub fn gid_from_token(token: &str) -> [u8; GID_LEN] {
    xxhash_rust::xxh3::xxh3_128(token.as_bytes()).to_le_bytes()
}

/// A publisher or subscription as its liveliness token describes it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GraphEntity {
    /// `MP` or `MS`
    pub kind: EntityKind,
    /// the node's namespace
    pub namespace: String,
    /// the node's name
    pub node: String,
    /// fully qualified topic
    pub topic: String,
    /// DDS type name (`sensor_msgs::msg::dds_::Image_`)
    pub dds_type: String,
    /// RIHS01 hash
    pub type_hash: String,
    /// the QoS part of the token, as written
    pub qos: String,
}

/// Parse an entity token (`…/MP/…` or `…/MS/…`); `None` for node tokens and foreign keys.
pub fn parse_entity_token(key: &str) -> Option<GraphEntity> {
    let parts: Vec<&str> = key.split('/').collect();
    // @ros2_lv / domain / zid / nid / eid / kind / enclave / ns / node / topic / type / hash / qos
    if parts.len() < 13 || parts[0] != ADMIN_SPACE {
        return None;
    }
    let kind = match parts[5] {
        "MP" => EntityKind::Publisher,
        "MS" => EntityKind::Subscription,
        _ => return None,
    };
    Some(GraphEntity {
        kind,
        namespace: demangle(parts[7]),
        node: demangle(parts[8]),
        topic: demangle(parts[9]),
        dds_type: demangle(parts[10]),
        type_hash: demangle(parts[11]),
        qos: parts[12..].join("/"),
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn entity_tokens_parse_back() {
        let node = NodeIdentity {
            domain_id: 3,
            zid: "aac3178e146ba6f1fc6e6a4085e77f21".into(),
            node_id: 0,
            enclave: "/".into(),
            namespace: "/robot".into(),
            name: "subrange_merger".into(),
        };
        let ty = crate::names::TopicType::of::<coax_msgs::sensor_msgs::PointCloud2>();
        let key = entity_token(
            &node,
            4,
            EntityKind::Publisher,
            "/robot/coax/points",
            &ty,
            &crate::Qos::reliable(4),
        );
        let e = parse_entity_token(&key).unwrap();
        assert_eq!(
            (e.kind, e.node.as_str(), e.namespace.as_str(), e.topic.as_str()),
            (EntityKind::Publisher, "subrange_merger", "/robot", "/robot/coax/points")
        );
        assert_eq!(
            (e.dds_type.as_str(), e.type_hash.as_str()),
            (ty.dds_name.as_str(), ty.type_hash.as_str())
        );
        assert!(parse_entity_token(&node_token(&node)).is_none(), "a node token is no entity");
        assert!(parse_entity_token("0/coax/points").is_none());
    }

    const STRING_HASH: &str = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18";

    fn listener() -> NodeIdentity {
        NodeIdentity {
            domain_id: 2,
            zid: "aac3178e146ba6f1fc6e6a4085e77f21".into(),
            node_id: 0,
            enclave: "/".into(),
            namespace: "/".into(),
            name: "listener".into(),
        }
    }

    fn string_type() -> TopicType {
        TopicType::new("std_msgs/msg/String", STRING_HASH).unwrap()
    }

    /// The three examples of rmw_zenoh docs/design.md "Graph Cache".
    #[test]
    fn design_md_examples() {
        assert_eq!(
            node_token(&listener()),
            "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
        );
        assert_eq!(
            entity_token(
                &listener(),
                10,
                EntityKind::Subscription,
                "/chatter",
                &string_type(),
                &Qos::reliable(10)
            ),
            format!(
                "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,"
            )
        );
        let talker = NodeIdentity {
            zid: "8b20917502ee955ac4476e0266340d5c".into(),
            name: "talker".into(),
            ..listener()
        };
        assert_eq!(
            entity_token(&talker, 10, EntityKind::Publisher, "/chatter", &string_type(), &Qos::reliable(7)),
            format!(
                "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,"
            )
        );
    }

    #[test]
    fn namespaces_and_nested_topics_are_mangled() {
        let node = NodeIdentity { namespace: "/robot1/sensors".into(), name: "coax".into(), ..listener() };
        let token = entity_token(
            &node,
            3,
            EntityKind::Publisher,
            "/robot1/sensors/coax/points",
            &string_type(),
            &Qos::sensor_data(),
        );
        assert_eq!(
            token,
            format!(
                "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/3/MP/%/%robot1%sensors/coax/%robot1%sensors%coax%points/std_msgs::msg::dds_::String_/{STRING_HASH}/2::,5:,:,:,,"
            )
        );
        // rmw_zenoh's parser needs exactly 13 non-empty '/'-parts for an entity token
        let parts: Vec<&str> = token.split('/').collect();
        assert_eq!(parts.len(), 13);
        assert!(parts.iter().all(|p| !p.is_empty()));
        assert_eq!(demangle(parts[9]), "/robot1/sensors/coax/points");
    }

    #[test]
    fn gid_is_xxh3_128_little_endian_and_distinct() {
        let token = node_token(&listener());
        let gid = gid_from_token(&token);
        let h = xxhash_rust::xxh3::xxh3_128(token.as_bytes());
        assert_eq!(u64::from_le_bytes(gid[..8].try_into().unwrap()), h as u64, "low64 first");
        assert_eq!(u64::from_le_bytes(gid[8..].try_into().unwrap()), (h >> 64) as u64);
        let other = node_token(&NodeIdentity { name: "talker".into(), ..listener() });
        assert_ne!(gid, gid_from_token(&other));
        // XXH3-128 of the empty input, from the xxHash reference test vectors (seed 0)
        assert_eq!(xxhash_rust::xxh3::xxh3_128(b""), 0x99aa06d3014798d86001c324468d497f);
    }
}
