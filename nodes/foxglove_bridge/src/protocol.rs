//! The Foxglove WebSocket protocol (`foxglove.websocket.v1`), server side, without I/O: the
//! JSON text messages the server sends, the binary `messageData` frame, and a parser for what
//! a client sends.
//!
//! Only what a subscribe-only live source needs is implemented: `serverInfo`, `advertise`,
//! `unadvertise`, `status` and `messageData` out; `subscribe` and `unsubscribe` in. The server
//! announces no capabilities, so a client that tries to publish, call services or set
//! parameters is answered with a `status` error naming the operation (never ignored silently).

use serde::{Deserialize, Serialize};

/// The WebSocket subprotocol a client must offer.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";

/// Binary opcode of a server `messageData` frame.
pub const OPCODE_MESSAGE_DATA: u8 = 0x01;

/// Bytes before the payload in a `messageData` frame: opcode, subscription id, log time.
pub const MESSAGE_DATA_HEADER_LEN: usize = 1 + 4 + 8;

/// Largest text message a client may send, bytes (a subscribe for every channel fits easily).
pub const MAX_CLIENT_TEXT_LEN: usize = 1 << 20;

/// Channel id the server assigns to a topic.
pub type ChannelId = u32;
/// Subscription id the client chooses.
pub type SubscriptionId = u32;

/// A channel as `advertise` describes it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Channel {
    /// server-assigned id
    pub id: ChannelId,
    /// ROS topic, e.g. `/coax/points`
    pub topic: String,
    /// message encoding: always `cdr` here
    pub encoding: String,
    /// ROS type, e.g. `sensor_msgs/msg/PointCloud2`
    pub schema_name: String,
    /// the `ros2msg` definition text (root type and its `MSG:` dependencies)
    pub schema: String,
    /// `ros2msg`
    pub schema_encoding: String,
}

/// Severity of a `status` message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StatusLevel {
    /// 0
    Info,
    /// 1
    Warning,
    /// 2
    Error,
}

impl StatusLevel {
    fn code(self) -> u8 {
        match self {
            StatusLevel::Info => 0,
            StatusLevel::Warning => 1,
            StatusLevel::Error => 2,
        }
    }
}

#[derive(Serialize)]
#[serde(tag = "op", rename_all = "camelCase")]
enum ServerText<'a> {
    #[serde(rename_all = "camelCase")]
    ServerInfo {
        name: &'a str,
        capabilities: [&'a str; 0],
        supported_encodings: [&'a str; 1],
        metadata: &'a std::collections::BTreeMap<String, String>,
        session_id: &'a str,
    },
    Advertise {
        channels: &'a [Channel],
    },
    #[serde(rename_all = "camelCase")]
    Unadvertise {
        channel_ids: &'a [ChannelId],
    },
    Status {
        level: u8,
        message: &'a str,
    },
}

fn to_json(m: &ServerText<'_>) -> String {
    // Serializing these plain structs into a String cannot fail (no maps with non-string keys,
    // no custom serializers); an empty object would still be valid JSON for the client.
    serde_json::to_string(m).unwrap_or_else(|_| "{}".to_owned())
}

/// `serverInfo`, the first message on every connection.
pub fn server_info(
    name: &str,
    session_id: &str,
    metadata: &std::collections::BTreeMap<String, String>,
) -> String {
    to_json(&ServerText::ServerInfo {
        name,
        capabilities: [],
        supported_encodings: ["cdr"],
        metadata,
        session_id,
    })
}

/// `advertise` for `channels`.
pub fn advertise(channels: &[Channel]) -> String {
    to_json(&ServerText::Advertise { channels })
}

/// `unadvertise` for `channel_ids`.
pub fn unadvertise(channel_ids: &[ChannelId]) -> String {
    to_json(&ServerText::Unadvertise { channel_ids })
}

/// `status` with a human-readable message.
pub fn status(level: StatusLevel, message: &str) -> String {
    to_json(&ServerText::Status { level: level.code(), message })
}

/// The header of a binary `messageData` frame; the payload (CDR, encapsulation header
/// included) follows it.
pub fn message_data_header(
    subscription_id: SubscriptionId,
    log_time_ns: u64,
) -> [u8; MESSAGE_DATA_HEADER_LEN] {
    let mut h = [0u8; MESSAGE_DATA_HEADER_LEN];
    h[0] = OPCODE_MESSAGE_DATA;
    h[1..5].copy_from_slice(&subscription_id.to_le_bytes());
    h[5..13].copy_from_slice(&log_time_ns.to_le_bytes());
    h
}

/// A whole `messageData` frame.
pub fn message_data(subscription_id: SubscriptionId, log_time_ns: u64, payload: &[u8]) -> Vec<u8> {
    let mut v = Vec::with_capacity(MESSAGE_DATA_HEADER_LEN + payload.len());
    v.extend_from_slice(&message_data_header(subscription_id, log_time_ns));
    v.extend_from_slice(payload);
    v
}

/// One entry of a client's `subscribe`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "camelCase", deny_unknown_fields)]
pub struct Subscription {
    /// client-chosen id, echoed in every `messageData`
    pub id: SubscriptionId,
    /// the advertised channel
    pub channel_id: ChannelId,
}

/// What a client asked for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ClientMessage {
    /// `subscribe`
    Subscribe(Vec<Subscription>),
    /// `unsubscribe`
    Unsubscribe(Vec<SubscriptionId>),
    /// a known protocol operation this server does not offer (it advertises no capability for
    /// it): answered with a status error
    Unsupported {
        /// the `op` field
        op: String,
    },
}

/// Why a client message was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ProtocolError {
    /// longer than [`MAX_CLIENT_TEXT_LEN`]
    #[error("client message of {len} bytes exceeds the {max}-byte limit")]
    TooLong {
        /// its length
        len: usize,
        /// the limit
        max: usize,
    },
    /// not JSON, or not the shape the operation needs
    #[error("malformed client message: {0}")]
    Malformed(String),
    /// an `op` the protocol does not define
    #[error("unknown operation {0:?}")]
    UnknownOp(String),
    /// a binary frame: clients may only send those with the clientPublish or services
    /// capability, which this server does not offer
    #[error(
        "binary client message (opcode {opcode:#04x}) refused: this server offers no clientPublish or services capability"
    )]
    Binary {
        /// the first byte
        opcode: u8,
    },
    /// a binary frame without even an opcode
    #[error("empty binary client message")]
    EmptyBinary,
}

#[derive(Deserialize)]
#[serde(rename_all = "camelCase")]
struct SubscribeBody {
    subscriptions: Vec<Subscription>,
}

#[derive(Deserialize)]
#[serde(rename_all = "camelCase")]
struct UnsubscribeBody {
    subscription_ids: Vec<SubscriptionId>,
}

/// Operations of `foxglove.websocket.v1` a client may send that need a capability.
const CAPABILITY_OPS: &[&str] = &[
    "advertise",
    "unadvertise",
    "getParameters",
    "setParameters",
    "subscribeParameterUpdates",
    "unsubscribeParameterUpdates",
    "subscribeConnectionGraph",
    "unsubscribeConnectionGraph",
    "fetchAsset",
];

/// Parse a client text message.
pub fn parse_client_text(text: &str) -> Result<ClientMessage, ProtocolError> {
    if text.len() > MAX_CLIENT_TEXT_LEN {
        return Err(ProtocolError::TooLong { len: text.len(), max: MAX_CLIENT_TEXT_LEN });
    }
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| ProtocolError::Malformed(e.to_string()))?;
    let op = value
        .get("op")
        .and_then(|o| o.as_str())
        .ok_or_else(|| ProtocolError::Malformed("no string field \"op\"".into()))?
        .to_owned();
    let body = |what: &str| -> ProtocolError { ProtocolError::Malformed(format!("{op}: {what}")) };
    match op.as_str() {
        "subscribe" => {
            let b: SubscribeBody = serde_json::from_value(value).map_err(|e| body(&e.to_string()))?;
            Ok(ClientMessage::Subscribe(b.subscriptions))
        }
        "unsubscribe" => {
            let b: UnsubscribeBody = serde_json::from_value(value).map_err(|e| body(&e.to_string()))?;
            Ok(ClientMessage::Unsubscribe(b.subscription_ids))
        }
        o if CAPABILITY_OPS.contains(&o) => Ok(ClientMessage::Unsupported { op }),
        _ => Err(ProtocolError::UnknownOp(op)),
    }
}

/// Check a client binary message: always refused (see [`ProtocolError::Binary`]).
pub fn parse_client_binary(data: &[u8]) -> Result<ClientMessage, ProtocolError> {
    match data.first() {
        None => Err(ProtocolError::EmptyBinary),
        Some(&opcode) => Err(ProtocolError::Binary { opcode }),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn message_data_is_opcode_then_little_endian_ids() {
        // spec: opcode 0x01, uint32 subscription id, uint64 receive timestamp (ns), payload
        let f = message_data(0x0102_0304, 0x1122_3344_5566_7788, &[0xAA, 0xBB]);
        assert_eq!(
            f,
            [0x01, 0x04, 0x03, 0x02, 0x01, 0x88, 0x77, 0x66, 0x55, 0x44, 0x33, 0x22, 0x11, 0xAA, 0xBB]
        );
    }

    #[test]
    fn server_messages_have_the_spec_field_names() {
        let ch = Channel {
            id: 3,
            topic: "/coax/points".into(),
            encoding: "cdr".into(),
            schema_name: "sensor_msgs/msg/PointCloud2".into(),
            schema: "uint32 height".into(),
            schema_encoding: "ros2msg".into(),
        };
        assert_eq!(
            advertise(std::slice::from_ref(&ch)),
            r#"{"op":"advertise","channels":[{"id":3,"topic":"/coax/points","encoding":"cdr","schemaName":"sensor_msgs/msg/PointCloud2","schema":"uint32 height","schemaEncoding":"ros2msg"}]}"#
        );
        assert_eq!(unadvertise(&[3, 4]), r#"{"op":"unadvertise","channelIds":[3,4]}"#);
        assert_eq!(status(StatusLevel::Error, "no"), r#"{"op":"status","level":2,"message":"no"}"#);
        let meta = [("sensor".to_owned(), "coax".to_owned())].into_iter().collect();
        assert_eq!(
            server_info("coax", "s1", &meta),
            r#"{"op":"serverInfo","name":"coax","capabilities":[],"supportedEncodings":["cdr"],"metadata":{"sensor":"coax"},"sessionId":"s1"}"#
        );
    }

    #[test]
    fn client_messages_parse_and_bad_ones_say_why() {
        assert_eq!(
            parse_client_text(r#"{"op":"subscribe","subscriptions":[{"id":0,"channelId":7}]}"#).unwrap(),
            ClientMessage::Subscribe(vec![Subscription { id: 0, channel_id: 7 }])
        );
        assert_eq!(
            parse_client_text(r#"{"op":"unsubscribe","subscriptionIds":[0,1]}"#).unwrap(),
            ClientMessage::Unsubscribe(vec![0, 1])
        );
        assert_eq!(
            parse_client_text(r#"{"op":"setParameters","parameters":[]}"#).unwrap(),
            ClientMessage::Unsupported { op: "setParameters".into() }
        );
        assert!(matches!(parse_client_text("{"), Err(ProtocolError::Malformed(_))));
        assert!(matches!(parse_client_text(r#"{"op":"dance"}"#), Err(ProtocolError::UnknownOp(_))));
        let e = parse_client_text(r#"{"op":"subscribe","subscriptions":[{"id":-1,"channelId":7}]}"#);
        assert!(matches!(e, Err(ProtocolError::Malformed(m)) if m.starts_with("subscribe:")));
        assert!(matches!(parse_client_binary(&[1, 0]), Err(ProtocolError::Binary { opcode: 1 })));
        let long = format!(r#"{{"op":"x","pad":"{}"}}"#, "a".repeat(MAX_CLIENT_TEXT_LEN));
        assert!(matches!(parse_client_text(&long), Err(ProtocolError::TooLong { .. })));
    }
}
