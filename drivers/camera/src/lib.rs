//! Coax cameras: the [`Camera`] trait the camera_grabber node captures through, and its sources
//! here — the simulated RGB-NIR camera ([`SimCamera`], `drivers/sim` rendered as contract-v1
//! RawFrames) and the bag source ([`BagSource`], RawFrames from an MCAP file) — plus the
//! contract-v1 bag writer `coax sim` records with ([`ContractBagWriter`]).
//!
//! A camera that exposes on request ([`Triggering::OnCapture`]: the simulator, a software
//! trigger) is asked for one exposure at a time, with the lens and projector state the grabber
//! received for it, and answers with the RawFrame, or `None` when a finite source has ended. A
//! camera on the projector's trigger line ([`Triggering::Line`]) hands its frames over as they
//! come, unlabelled, with its own counter and clock ([`TriggeredFrame`]); the grabber ties them to
//! the projector's states by time ([`sync::FrameSync`]). [`sim_line`] is the simulated line.
#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod bag_source;
pub mod contract_bag;
mod error;
pub mod frames;
pub mod sim_camera;
pub mod sim_line;
pub mod sync;

pub use bag_source::BagSource;
pub use contract_bag::{BagSummary, ContractBagWriter};
pub use error::CameraError;
pub use sim_camera::SimCamera;

use coax_msgs::coax_msgs::RawFrame;
use coax_msgs::mosaic::ColorScale;

/// The state one exposure is taken under, as the grabber knows it (from the lens and projector
/// nodes): what the RawFrame will be stamped with.
#[derive(Debug, Clone, PartialEq)]
pub struct Exposure {
    /// camera frame counter
    pub sequence: u64,
    /// mid-exposure stamp, ns
    pub stamp_ns: u64,
    /// sensor time of mid-exposure, seconds since the run started (the simulator's clock)
    pub time_s: f64,
    /// sub-range index
    pub subrange: u8,
    /// tunable-lens power during the exposure as the lens node reported it, diopters; `None`:
    /// the camera knows it itself (the simulator's own lens model, a bag's recorded value)
    pub lens_power_dpt: Option<f64>,
    /// whether the lens reported itself settled (with `lens_power_dpt`)
    pub lens_settled: bool,
    /// projected pattern (65535 = dark)
    pub pattern_id: u16,
    /// phase-shift step
    pub pattern_shift: u8,
}

/// How a camera's exposures start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Triggering {
    /// each [`Camera::capture`] exposes (software trigger, the simulator rendering on request):
    /// the frame is the exposure asked for
    OnCapture,
    /// a hardware line (the projector's TRIG_OUT) starts each exposure: the grabber reads the
    /// frames with [`Camera::next_triggered`] and ties them to the projector's states by time
    /// ([`sync::FrameSync`])
    Line,
}

/// A frame a line trigger started, not yet tied to an exposure: its labels (sub-range,
/// pattern, lens) are unset until the sync gives it its trigger's.
#[derive(Debug, Clone)]
pub struct TriggeredFrame {
    /// the samples (labels unset)
    pub raw: RawFrame,
    /// the camera's counter and clock for it
    pub stamp: sync::FrameStamp,
}

/// A source of RawFrames.
pub trait Camera: Send {
    /// How this camera's exposures start.
    fn triggering(&self) -> Triggering {
        Triggering::OnCapture
    }
    /// The projector's edge for `exposure` reached the camera's trigger line. A real camera is
    /// wired to the projector and ignores this; the simulated one exposes now.
    fn line_edge(&mut self, exposure: &Exposure) -> Result<(), CameraError> {
        let _ = exposure;
        Ok(())
    }
    /// The next frame a line trigger started, waiting up to `timeout`; `Ok(None)`: none yet.
    fn next_triggered(
        &mut self,
        timeout: std::time::Duration,
    ) -> Result<Option<TriggeredFrame>, CameraError> {
        let _ = timeout;
        Err(CameraError::Request(format!("{} is not line-triggered", self.hardware_id())))
    }
    /// Take one exposure. `Ok(None)`: a finite source (a bag) has ended.
    fn capture(&mut self, exposure: &Exposure) -> Result<Option<RawFrame>, CameraError>;
    /// How this camera's R, G, B samples of `frame` become viewable colour.
    fn color_scale(&self, frame: &RawFrame) -> ColorScale {
        ColorScale::full_range(frame.bit_depth)
    }
    /// Pinhole model of the NIR/RGB grid: (fx, fy, cx, cy) in pixels, contract v1 convention
    /// (pixel centres at u + 0.5), and the NIR size; `None` when the camera does not know it.
    fn intrinsics(&self) -> Option<Intrinsics>;
    /// What the camera is, for diagnostics ("sim", a bag path, a serial number).
    fn hardware_id(&self) -> String;
    /// Counters of the camera's link since it opened, for diagnostics (a GigE Vision camera);
    /// `None` for a camera without a streaming link.
    fn link_counters(&self) -> Option<LinkCounters> {
        None
    }
    /// Counters of the camera's own work since it opened, by name, for diagnostics (the
    /// simulated camera's noiseless-frame cache); empty for a camera without any.
    fn device_counters(&self) -> Vec<(&'static str, u64)> {
        Vec::new()
    }
}

/// Frames and packets of a streaming camera link since it opened.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkCounters {
    /// frames that arrived whole
    pub complete_frames: u64,
    /// frames that arrived with packets missing
    pub incomplete_frames: u64,
    /// frame ids skipped (frames that never arrived)
    pub missing_frames: u64,
    /// frames that arrived after a later one
    pub out_of_order_frames: u64,
    /// packets that did not arrive
    pub missing_packets: u64,
    /// payload bytes that did not arrive
    pub missing_bytes: u64,
}

impl LinkCounters {
    /// The counters with their names, for diagnostics.
    pub fn by_name(&self) -> [(&'static str, u64); 6] {
        [
            ("complete_frames", self.complete_frames),
            ("incomplete_frames", self.incomplete_frames),
            ("missing_frames", self.missing_frames),
            ("out_of_order_frames", self.out_of_order_frames),
            ("missing_packets", self.missing_packets),
            ("missing_bytes", self.missing_bytes),
        ]
    }
}

/// Pinhole intrinsics of the NIR/RGB grid (contract v1 convention: pixel centres at u + 0.5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// focal lengths, pixels
    pub focal_px: (f64, f64),
    /// principal point, pixels
    pub principal_px: (f64, f64),
    /// NIR grid size, pixels
    pub size_px: (u32, u32),
}

impl Intrinsics {
    /// As a ROS CameraInfo.
    pub fn camera_info(&self, header: coax_msgs::std_msgs::Header) -> coax_msgs::sensor_msgs::CameraInfo {
        coax_msgs::image::pinhole_camera_info(
            header,
            self.size_px.0,
            self.size_px.1,
            self.focal_px,
            self.principal_px,
        )
    }
}
