//! The foxglove_bridge node: the live sensor in the tools people already use. One TCP port
//! (default 8765) speaks the Foxglove WebSocket protocol (`foxglove.websocket.v1`: the
//! Foxglove app's "Open connection") and serves a self-contained viewer page (cloud in 3D,
//! depth with a colour bar in metres, σ, RGB, rates and node status; "Enter AR" where the
//! browser has WebXR) that speaks the same protocol.
//!
//! - [`protocol`]: the wire messages, no I/O (also built without the node runtime, for fuzzing).
//! - [`http`]: request heads and the viewer's files, no I/O.
//! - [`bridge`]: the engine — channels, subscriptions, latest-frame-wins outboxes.
//! - [`run`]: the node's main (zenoh, graph discovery, the TCP/TLS listener).
#![forbid(unsafe_code)]

pub mod bridge;
pub mod config;
pub mod http;
pub mod protocol;
#[cfg(feature = "node")]
pub mod run;
#[cfg(feature = "node")]
mod tls;

pub use bridge::{Bridge, ClientCounters, ClientId, Effect, TopicSpec};
pub use config::BridgeConfig;
