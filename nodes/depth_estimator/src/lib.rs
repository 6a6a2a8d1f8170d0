//! Coax depth estimation: calibration from flat-target captures and per-frame depth from the
//! contrast ratio of two orthogonal gratings of an astigmatic projected pattern (DESIGN.md §1).
//!
//! Node logic only: no zenoh, no clock. The depth_estimator node, `coax calibrate`, `coax depth`
//! and `coax bench` all drive this same code.
// `unsafe` only to call the AVX2 copies of kernels after checking the CPU has AVX2.
#![deny(unsafe_code)]
// `!(x >= lo)` is deliberate throughout: a NaN must fail every range and rejection test.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

/// `return $avx2` (a call of a `#[target_feature(enable = "avx2")]` copy of a hot loop) when the
/// CPU has AVX2; otherwise fall through to the caller's baseline code. The copies compile the
/// same Rust, so the operations and their order are the same: results are identical.
macro_rules! return_if_avx2 {
    ($avx2:expr) => {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above; nothing else is required.
            #[allow(unsafe_code)]
            return unsafe { $avx2 };
        }
    };
}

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
