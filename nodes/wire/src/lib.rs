//! coax-wire: the thin adapter between Coax node logic and zenoh, speaking rmw_zenoh's wire
//! conventions so ROS 2 tools see Coax topics (DESIGN.md §4, interop.md §1).
//!
//! - [`names`]: ROS names and data key expressions `<domain>/<topic>/<dds type>/<RIHS01 hash>`.
//! - [`attachment`]: the 33-byte per-sample attachment (sequence, source timestamp, GID).
//! - [`liveliness`]: `NN`/`MP`/`MS` graph tokens and GID derivation.
//! - [`qos`]: QoS profiles and their compact token form.
//! - [`args`]: [`CommonArgs`], the command-line arguments every binary flattens in.
//! - [`node`]: [`Node`], [`Publisher`], [`Subscriber`], and raw variants for bags.
//! - [`diag`]: rate meters, latency statistics and the `/diagnostics` status of a node.
//! - [`drops`]: what the session's zenoh runtime dropped (access control, congestion).
//! - [`params`]: node parameters from TOML with `-p` overrides, checked at load.
//! - [`process`]: logging, runtime and exit status of node binaries.
//! - [`signals`]: [`StopSignals`], SIGINT/SIGTERM for a clean stop.
//!
//! ```no_run
//! # async fn run() -> Result<(), coax_wire::WireError> {
//! use coax_msgs::{sensor_msgs::PointCloud2, topics};
//! use coax_wire::{CommonArgs, Node, Qos};
//! let node = Node::open("subrange_merger", &CommonArgs::default()).await?;
//! let points = node.publisher::<PointCloud2>(topics::POINTS, Qos::reliable(10)).await?;
//! # let cloud = PointCloud2 { header: Default::default(), height: 0, width: 0, fields: vec![],
//! #     is_bigendian: false, point_step: 0, row_step: 0, data: vec![], is_dense: true };
//! if points.is_matched() {
//!     points.publish(&cloud).await?;
//! }
//! # Ok(()) }
//! ```
#![deny(unsafe_code)]
#![deny(missing_docs)]

pub mod args;
pub mod attachment;
pub mod diag;
pub mod drops;
mod error;
pub mod gate;
pub mod liveliness;
pub mod names;
pub mod node;
pub mod params;
pub mod process;
pub mod qos;
pub mod signals;

pub use args::CommonArgs;
pub use attachment::{Attachment, AttachmentError};
pub use error::{NodeStartError, WireError};
pub use gate::{CountersHandle, SubscriberCounters};
pub use names::{TopicKey, TopicType};
pub use node::{
    Node, NodeArgs, Publisher, RawPublisher, RawSample, RawSubscriber, Received, Subscriber, Undecoded,
    start_node, system_time_ns,
};
pub use params::{ParamArgs, ParamError, Params};
pub use qos::{Durability, History, Liveliness, Qos, Reliability};
pub use signals::{Shutdown, ShutdownTrigger, StopSignals};
