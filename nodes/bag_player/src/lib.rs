//! The bag_player node: republishes a bag's messages with their recorded relative timing.
//! [`plan`] is its clock-free engine (rate, loop, topic and time windows as an iterator of
//! delays); [`run`] is the node's main, shared by the `bag_player` binary and `coax bag play`.
#![forbid(unsafe_code)]

mod player;
pub mod run;

pub use player::{PlayEvent, PlayOptions, PlayPlan, plan};
