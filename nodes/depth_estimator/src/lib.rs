//! Coax depth estimation: calibration from flat-target captures and per-frame depth from the
//! contrast ratio of two orthogonal gratings of an astigmatic projected pattern (DESIGN.md §1).
//!
//! Node logic only: no zenoh, no clock. The depth_estimator node, `coax calibrate`, `coax depth`
//! and `coax bench` all drive this same code.
#![forbid(unsafe_code)]
// `!(x >= lo)` is deliberate throughout: a NaN must fail every range and rejection test.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod calib;
pub mod calibrate;
pub mod curve;
pub mod error;
pub mod estimate;
pub mod kernel;
pub mod linalg;
pub mod mosaic;
pub mod phase;
mod rowfit;
pub mod window;

pub use calib::Calibration;
pub use calibrate::{CalibrationBuilder, CalibrationConfig, CalibrationReport, CurveReport};
pub use error::DepthError;
pub use estimate::{Estimator, EstimatorConfig, FitBasis, SubrangeResult};
pub use window::Precision;
