//! Coax depth estimation: calibration from flat-target captures and per-frame depth from the
//! contrast ratio of two orthogonal gratings of an astigmatic projected pattern (DESIGN.md §1).
//!
//! Node logic only: no zenoh, no clock. [`DepthEstimatorNode`] is the depth_estimator node's
//! logic; the node's `main`, `coax calibrate`, `coax depth`, `coax bench` and an in-process
//! launch all drive this same code.
// `unsafe` only to call the AVX2 copies of kernels after checking the CPU has AVX2.
#![deny(unsafe_code)]
// `!(x >= lo)` is deliberate throughout: a NaN must fail every range and rejection test.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

/// Declare `$name` and its AVX2 copy `$avx2`, both running the `#[inline(always)]` body `$any`
/// with the signature given once: `$name` calls the AVX2 copy when the CPU has AVX2, the
/// baseline one otherwise. Both compile the same Rust, so the operations and their order are
/// the same and so are the results.
macro_rules! avx2_twin {
    (@call $avx2:expr, $any:expr) => {{
        #[cfg(target_arch = "x86_64")]
        if $crate::vector_dispatch() && std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above; nothing else is required.
            #[allow(unsafe_code)]
            return unsafe { $avx2 };
        }
        $any
    }};
    ($(#[$m:meta])* $vis:vis fn $name:ident, $avx2:ident => $any:ident(&mut self $(, $a:ident: $t:ty)*)) => {
        $(#[$m])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name(&mut self $(, $a: $t)*) {
            avx2_twin!(@call self.$avx2($($a),*), self.$any($($a),*))
        }
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        #[allow(clippy::too_many_arguments)]
        fn $avx2(&mut self $(, $a: $t)*) {
            self.$any($($a),*)
        }
    };
    ($(#[$m:meta])* $vis:vis fn $name:ident, $avx2:ident => $any:ident(&self $(, $a:ident: $t:ty)*)) => {
        $(#[$m])*
        $vis fn $name(&self $(, $a: $t)*) {
            avx2_twin!(@call self.$avx2($($a),*), self.$any($($a),*))
        }
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        fn $avx2(&self $(, $a: $t)*) {
            self.$any($($a),*)
        }
    };
    ($(#[$m:meta])* $vis:vis fn $name:ident, $avx2:ident => $any:ident($($a:ident: $t:ty),*)) => {
        $(#[$m])*
        $vis fn $name($($a: $t),*) {
            avx2_twin!(@call $avx2($($a),*), $any($($a),*))
        }
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        fn $avx2($($a: $t),*) {
            $any($($a),*)
        }
    };
}

static VECTOR_DISPATCH: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(true);

/// Whether the kernels with AVX2 copies run them on a CPU that has AVX2 (the default).
pub fn vector_dispatch() -> bool {
    VECTOR_DISPATCH.load(std::sync::atomic::Ordering::Relaxed)
}

/// Run the baseline copies of the kernels (`false`) or, where the CPU has AVX2, their AVX2
/// copies (`true`, the default), for the whole process. The two give the same results bit for
/// bit (a test runs whole estimates both ways); this is for that test and for diagnosis.
pub fn set_vector_dispatch(enabled: bool) {
    VECTOR_DISPATCH.store(enabled, std::sync::atomic::Ordering::Relaxed);
}

pub mod calib;
pub mod calibrate;
mod clip;
pub mod curve;
pub mod error;
pub mod estimate;
pub mod kernel;
pub mod linalg;
pub mod node;
#[cfg(feature = "node")]
pub mod run;
/// The contract-v1 mosaic view the estimator reads frames through (defined in `coax_msgs`).
pub use coax_msgs::mosaic;
mod multishot;
pub mod phase;
mod rowfit;
pub mod scatter;
pub mod window;

pub use calib::{Calibration, PixelGain};
pub use calibrate::{
    CalibrationBuilder, CalibrationConfig, CalibrationReport, CurveReport, FieldReport, NoiseFitReport,
    PixelGainReport,
};
pub use error::DepthError;
pub use estimate::{Estimator, EstimatorConfig, FitBasis, RejectCounts};
pub use node::{DepthEstimatorNode, EstimatorStats, EstimatorStep, Mode, SubrangeEstimate};
pub use rowfit::CellFit;
pub use window::Precision;
