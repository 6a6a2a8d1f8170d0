//! Coax sub-range merger: fuses the latest depth map of each sub-range (tunable-lens state) into
//! one extended-range map with σ, reports which sub-ranges the scene occupies, and builds the
//! organized XYZRGB point cloud. Node logic only ([`SubrangeMergerNode`]): no zenoh, time comes in
//! with the inputs.
#![forbid(unsafe_code)]

pub mod cloud;
pub mod coverage;
pub mod fuse;
pub mod node;
pub mod preview;
pub mod run;

pub use cloud::{PinholeModel, points_from_depth, points_from_fused, points_from_fused_decimated};
pub use coverage::Coverage;
pub use fuse::{CellLayout, EdgeTest, FusedDepth, MergeError, Merger, MergerConfig, reject_mixed_cells};
pub use node::{
    MergedCycle, MergerInput, MergerNodeConfig, MergerStats, ScheduleConfig, SubrangeMergerNode, Wants,
};
