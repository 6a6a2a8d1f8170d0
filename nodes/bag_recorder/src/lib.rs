//! The bag_recorder node: everything on the bus (or the topics asked for) into a ros2-profile
//! MCAP bag. [`Recorder`] is its transport-free engine (channels on first sight, chunk ageing,
//! per-topic counters); [`run`] is the node's main, shared by the `bag_recorder` binary and
//! `coax bag record`.
#![forbid(unsafe_code)]

pub mod direct;
mod recorder;
pub mod run;
pub mod throttle;

pub use recorder::{LOSS_METADATA, Recorder, Sample, TopicCounters};
