//! Errors of calibration and depth estimation.

use thiserror::Error;

/// What went wrong, with enough context to fix the input.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum DepthError {
    /// The mosaic string is not a 2×2 layout of R, G, B and N.
    #[error("mosaic {mosaic:?} is not a 2x2 layout of the letters R, G, B and N (contract v1 uses \"RGBN\")")]
    BadMosaic {
        /// the mosaic text
        mosaic: String,
    },
    /// A raw frame's image breaks the contract.
    #[error("raw frame {sequence}: {reason}")]
    BadImage {
        /// camera sequence number
        sequence: u64,
        /// what is wrong
        reason: String,
    },
    /// A frame does not match the geometry of the calibration (another sensor or mode).
    #[error("raw frame {sequence} is {found}, but the calibration is for {expected}")]
    GeometryMismatch {
        /// camera sequence number
        sequence: u64,
        /// frame geometry
        found: String,
        /// calibration geometry
        expected: String,
    },
    /// No calibration exists for the frame's sub-range / pattern / shift.
    #[error(
        "raw frame {sequence}: no calibration for sub-range {subrange}, pattern {pattern_id}, shift {pattern_shift} (calibrated: {calibrated})"
    )]
    NotCalibrated {
        /// camera sequence number
        sequence: u64,
        /// sub-range index
        subrange: u8,
        /// pattern id
        pattern_id: u16,
        /// shift
        pattern_shift: u8,
        /// what the calibration holds
        calibrated: String,
    },
    /// The tunable lens was moving during the exposure, or sat at another power than calibrated.
    #[error("raw frame {sequence}: {reason}")]
    LensState {
        /// camera sequence number
        sequence: u64,
        /// what is wrong
        reason: String,
    },
    /// The captures cannot support a calibration.
    #[error("calibration refused: {0}")]
    Calibration(String),
    /// The calibration file is unreadable or of another version.
    #[error("calibration file {path}: {reason}")]
    CalibrationFile {
        /// path
        path: String,
        /// what is wrong
        reason: String,
    },
    /// A configuration value is out of range.
    #[error("estimator config: {field} = {value}: {reason}")]
    Config {
        /// field name
        field: &'static str,
        /// value given
        value: String,
        /// allowed range
        reason: &'static str,
    },
    /// I/O on a calibration or report file.
    #[error("{path}: {source}")]
    Io {
        /// path
        path: String,
        /// cause
        source: std::io::Error,
    },
}

impl From<coax_msgs::mosaic::MosaicError> for DepthError {
    fn from(e: coax_msgs::mosaic::MosaicError) -> Self {
        use coax_msgs::mosaic::MosaicError;
        match e {
            MosaicError::BadLayout { mosaic } => Self::BadMosaic { mosaic },
            MosaicError::BadImage { sequence, reason } => Self::BadImage { sequence, reason },
        }
    }
}
