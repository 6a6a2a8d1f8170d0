//! Errors of the wire layer. Every variant carries the offending value so a log line is enough
//! to find the cause; zenoh's own errors are boxed `dyn Error`s and are kept as `source`.

use std::path::PathBuf;

use thiserror::Error;

use crate::attachment::AttachmentError;

/// Why a wire operation failed.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum WireError {
    /// A node name, namespace or topic name breaks the ROS 2 naming rules.
    #[error("invalid {what} {name:?}: {reason}")]
    InvalidName {
        /// `node name`, `namespace`, `topic name`, `type name`, `type hash`
        what: &'static str,
        /// the rejected text
        name: String,
        /// which rule it breaks
        reason: &'static str,
    },
    /// A key expression is not `<domain>/<topic>/<dds type>/<type hash>`.
    #[error("key expression {key:?} is not an rmw_zenoh topic key: {reason}")]
    BadTopicKey {
        /// the key expression
        key: String,
        /// what is wrong with it
        reason: &'static str,
    },
    /// A QoS string from a liveliness token does not follow `qos_to_keyexpr`.
    #[error("QoS string {text:?} is malformed: {reason}")]
    BadQosString {
        /// the QoS part of the token
        text: String,
        /// what is wrong with it
        reason: &'static str,
    },
    /// The requested QoS cannot be honoured by this implementation.
    #[error("QoS for {topic} is not supported: {reason}")]
    UnsupportedQos {
        /// fully qualified topic name
        topic: String,
        /// why
        reason: &'static str,
    },
    /// An attachment could not be parsed.
    #[error(transparent)]
    Attachment(#[from] AttachmentError),
    /// `ROS_DOMAIN_ID` is set to something that is not a domain id.
    #[error("ROS_DOMAIN_ID={value:?} is not a non-negative integer domain id")]
    BadDomainId {
        /// the environment value
        value: String,
    },
    /// The zenoh config file could not be read or parsed.
    #[error("zenoh config file {path}: {source}")]
    ConfigFile {
        /// the `--zenoh-config` path
        path: PathBuf,
        /// zenoh's error
        #[source]
        source: zenoh::Error,
    },
    /// A zenoh config key could not be set (bad endpoint syntax, …).
    #[error("zenoh config {key} = {value}: {source}")]
    Config {
        /// config path, e.g. `connect/endpoints`
        key: &'static str,
        /// the json5 value that was rejected
        value: String,
        /// zenoh's error
        #[source]
        source: zenoh::Error,
    },
    /// A zenoh operation failed.
    #[error("zenoh {op} on {key:?}: {source}")]
    Zenoh {
        /// `open`, `declare_publisher`, `put`, …
        op: &'static str,
        /// the key expression (or endpoint list for `open`)
        key: String,
        /// zenoh's error
        #[source]
        source: zenoh::Error,
    },
    /// The subscriber was undeclared or its session closed; no more samples will come.
    #[error("subscriber on {key:?} is closed")]
    Closed {
        /// the subscribed key expression
        key: String,
    },
}

impl WireError {
    pub(crate) fn zenoh(op: &'static str, key: impl Into<String>, source: zenoh::Error) -> Self {
        Self::Zenoh { op, key: key.into(), source }
    }
}

/// Why a node could not start.
#[derive(Debug, Error)]
pub enum NodeStartError {
    /// Its parameters are unreadable or out of range.
    #[error(transparent)]
    Params(#[from] crate::params::ParamsError),
    /// SIGINT/SIGTERM could not be taken over.
    #[error("cannot handle SIGINT/SIGTERM: {0}")]
    Signals(std::io::Error),
    /// zenoh refused (session, names, remaps).
    #[error("cannot open the zenoh session: {0}")]
    Wire(#[from] WireError),
}
