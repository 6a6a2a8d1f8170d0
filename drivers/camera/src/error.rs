//! The one error type of the camera crate.

use std::path::PathBuf;

/// Why a camera could not deliver.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CameraError {
    /// The simulator refused (bad request or config).
    #[error("simulated camera: {0}")]
    Sim(#[from] coax_sim::SimError),
    /// A bag could not be read or written.
    #[error("{path}: {source}")]
    Bag {
        /// the bag
        path: PathBuf,
        /// what the bag library said
        source: coax_bag::BagError,
    },
    /// A message in a bag did not decode.
    #[error("{path}: message at log time {log_time_ns} ns on {topic} does not decode: {source}")]
    Decode {
        /// the bag
        path: PathBuf,
        /// topic
        topic: String,
        /// log time of the message
        log_time_ns: u64,
        /// the decoder's error
        source: coax_msgs::CdrError,
    },
    /// A frame breaks the mosaic contract.
    #[error(transparent)]
    Mosaic(#[from] coax_msgs::mosaic::MosaicError),
    /// A request the camera cannot serve.
    #[error("camera request: {0}")]
    Request(String),
    /// A real camera failed (link lost, frame lost or incomplete); the grabber reports it and
    /// keeps running, the driver reconnects on the next capture.
    #[error("camera {id}: {message}")]
    Device {
        /// which camera (its hardware id)
        id: String,
        /// what went wrong
        message: String,
    },
}
