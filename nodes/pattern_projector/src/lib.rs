//! The pattern_projector node: owns the projector through the [`Projector`] trait and is the
//! sensor's timing master. For each settled sub-range visit of the lens it shows the projector-dark
//! frame (where configured) and every phase shift of that sub-range's pattern, one per frame slot,
//! and publishes `PatternState` for each: the trigger the camera exposes on, as the DLPC350's
//! trigger output is on the real rig.
//!
//! [`PatternProjectorNode`] is the logic; [`run`] is the node's main as a library function.
#![forbid(unsafe_code)]

pub mod dlpc350;
pub mod logic;
pub mod params;
pub mod projector;
pub mod run;

pub use dlpc350::{Dlpc350Params, Dlpc350Projector};
pub use logic::{PatternProjectorNode, ProjectorInput, ProjectorStats, SubrangePatterns};
pub use params::ProjectorParams;
pub use projector::{Projector, ProjectorError, SimProjector};
