//! `coax_msgs/msg/*`: the sensor's own messages. Their `.msg` files under `msgs/ros2/coax_msgs/msg`
//! are the text a ROS 2 user builds; a test checks they and these structs list the same fields.

use crate::ros::sensor_msgs::Image;
use crate::ros::std_msgs::Header;

crate::ros_message! {
    /// One exposure of the RGB-NIR mosaic sensor with the state it was taken under (contract v1).
    pub struct RawFrame = "coax_msgs/msg/RawFrame", definition = include_str!("../ros2/coax_msgs/msg/RawFrame.msg"), {
        /// stamp: mid-exposure; frame_id: the sensor's optical frame
        pub header: Header,
        /// camera frame counter, +1 per exposure
        pub sequence: u64,
        /// sub-range (tunable-lens state) index in the sensor config
        pub subrange: u8,
        /// tunable-lens power during the exposure, diopters
        pub lens_power_dpt: f64,
        /// false if the lens was still moving during the exposure
        pub lens_settled: bool,
        /// projected pattern (index into the projector config), 65535 = dark
        pub pattern_id: u16,
        /// phase-shift step of that pattern (0 = unshifted)
        pub pattern_shift: u8,
        /// exposure time, microseconds
        pub exposure_us: f32,
        /// 2x2 mosaic layout, row-major, e.g. "RGBN"
        pub mosaic: String,
        /// significant (low) bits in each 16-bit sample
        pub bit_depth: u8,
        /// the raw mosaic, `mono16`, full sensor resolution
        pub image: Image,
    }
}

impl RawFrame {
    /// `pattern_id` of a frame taken with the projector dark.
    pub const PATTERN_DARK: u16 = 65535;
}

crate::ros_message! {
    /// A flat calibration target perpendicular to the optical axis (contract v1).
    pub struct CalibrationTarget = "coax_msgs/msg/CalibrationTarget", definition = include_str!("../ros2/coax_msgs/msg/CalibrationTarget.msg"), {
        /// stamp
        pub header: Header,
        /// distance from the stop along the optical axis, metres
        pub distance_m: f64,
        /// nominal NIR reflectance 0..1, 0 = unknown
        pub reflectance: f32,
    }
}

crate::ros_message! {
    /// State of the focus-tunable lens.
    pub struct LensState = "coax_msgs/msg/LensState", definition = include_str!("../ros2/coax_msgs/msg/LensState.msg"), {
        /// stamp: when the state was read
        pub header: Header,
        /// sub-range index the lens is set for (255 = manual)
        pub subrange: u8,
        /// focal power last commanded, diopters
        pub commanded_power_dpt: f64,
        /// focal power reported by the driver, diopters
        pub power_dpt: f64,
        /// reached the commanded power
        pub settled: bool,
        /// command-to-settled time, seconds
        pub settle_time_s: f64,
        /// lens temperature, degrees Celsius
        pub temperature_c: f32,
        /// `MODE_*`
        pub mode: u8,
        /// driver serial number or "sim"
        pub hardware_id: String,
    }
}

impl LensState {
    /// lens driver off
    pub const MODE_OFF: u8 = 0;
    /// closed-loop focal-power mode
    pub const MODE_FOCAL_POWER: u8 = 1;
    /// open-loop current mode
    pub const MODE_CURRENT: u8 = 2;
}

crate::ros_message! {
    /// Request to the lens controller.
    pub struct LensCommand = "coax_msgs/msg/LensCommand", definition = include_str!("../ros2/coax_msgs/msg/LensCommand.msg"), {
        /// stamp
        pub header: Header,
        /// one of `ACTION_*`
        pub action: u8,
        /// sub-range preset index (`ACTION_HOLD_SUBRANGE`)
        pub subrange: u8,
        /// focal power, diopters (`ACTION_SET_POWER`)
        pub power_dpt: f64,
    }
}

impl LensCommand {
    /// Cycle through the sub-ranges (the merger's schedule, else all of them).
    pub const ACTION_RUN_SEQUENCE: u8 = 0;
    /// Go to the preset of `subrange` and stay there.
    pub const ACTION_HOLD_SUBRANGE: u8 = 1;
    /// Go to `power_dpt` and stay there.
    pub const ACTION_SET_POWER: u8 = 2;
    /// Stop the sequence; the lens stays where it is.
    pub const ACTION_STOP: u8 = 3;
}

crate::ros_message! {
    /// The pattern the projector is showing.
    pub struct PatternState = "coax_msgs/msg/PatternState", definition = include_str!("../ros2/coax_msgs/msg/PatternState.msg"), {
        /// stamp: when the pattern became visible
        pub header: Header,
        /// index into the projector config, or `PATTERN_DARK`
        pub pattern_id: u16,
        /// phase-shift step
        pub pattern_shift: u8,
        /// number of phase-shift steps of this pattern
        pub shift_count: u8,
        /// grating period along the ordinary-meridian direction as the sensor sees it, NIR pixels
        pub period_o_px: f32,
        /// grating period along the extraordinary-meridian direction as the sensor sees it, NIR pixels
        pub period_e_px: f32,
        /// illumination time per frame, microseconds
        pub exposure_us: f32,
        /// pattern name from the config
        pub name: String,
    }
}

impl PatternState {
    /// projector dark
    pub const PATTERN_DARK: u16 = 65535;
}

crate::ros_message! {
    /// Depth from one sub-range before merging.
    pub struct SubrangeDepth = "coax_msgs/msg/SubrangeDepth", definition = include_str!("../ros2/coax_msgs/msg/SubrangeDepth.msg"), {
        /// stamp of the last raw frame used
        pub header: Header,
        /// sub-range index
        pub subrange: u8,
        /// tunable-lens power of the frames used, diopters
        pub lens_power_dpt: f64,
        /// camera sequence of the first raw frame used
        pub first_sequence: u64,
        /// camera sequence of the last raw frame used
        pub last_sequence: u64,
        /// calibrated depth interval, metres
        pub min_depth_m: f32,
        /// calibrated depth interval, metres
        pub max_depth_m: f32,
        /// pixels with a depth value
        pub valid_pixels: u32,
        /// pixels with pattern signal
        pub signal_pixels: u32,
        /// raw frames combined: 1 = single-shot, K = a K-step phase-shift set
        pub shot_count: u8,
        /// NIR grid the cells cover, pixels
        pub image_width: u32,
        /// NIR grid the cells cover, pixels
        pub image_height: u32,
        /// side of one output cell, NIR pixels
        pub cell_px: u16,
        /// 32FC1 depth per cell, metres, NaN = none
        pub depth: Image,
        /// 32FC1 one-sigma uncertainty per cell, metres
        pub sigma: Image,
    }
}

/// A `SubrangeDepth` whose cell images do not match its declared geometry.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("SubrangeDepth of sub-range {subrange}: {reason}")]
pub struct SubrangeDepthError {
    /// sub-range index of the message
    pub subrange: u8,
    /// what is wrong
    pub reason: String,
}

/// Cell geometry and access of the estimator → merger contract: `depth` and `sigma` hold one
/// little-endian f32 per output cell, `cols() × rows()` of them, cell (i, j) covering NIR pixels
/// `i·cell_px .. (i+1)·cell_px` × `j·cell_px .. (j+1)·cell_px` (clipped at the image edge).
impl SubrangeDepth {
    /// A message over an `image_width × image_height` NIR grid in `cell_px` cells from its cell
    /// values (row-major, `cols() × rows()` each); the other fields are zero or empty for the
    /// caller to fill. Both images carry `header`.
    pub fn from_cells(
        header: Header,
        subrange: u8,
        (image_width, image_height, cell_px): (u32, u32, u16),
        depth_m: &[f32],
        sigma_m: &[f32],
    ) -> Self {
        let c = u32::from(cell_px.max(1));
        let (cols, rows) = (image_width.div_ceil(c), image_height.div_ceil(c));
        Self {
            depth: crate::image::float32(header.clone(), cols, rows, depth_m),
            sigma: crate::image::float32(header.clone(), cols, rows, sigma_m),
            header,
            subrange,
            image_width,
            image_height,
            cell_px,
            shot_count: 1,
            ..Self::default()
        }
    }

    /// Output cells per row.
    pub fn cols(&self) -> usize {
        (self.image_width as usize).div_ceil(usize::from(self.cell_px).max(1))
    }
    /// Output cell rows.
    pub fn rows(&self) -> usize {
        (self.image_height as usize).div_ceil(usize::from(self.cell_px).max(1))
    }
    /// Index of the cell holding NIR pixel (u, v).
    pub fn cell_of(&self, u: usize, v: usize) -> usize {
        let c = usize::from(self.cell_px).max(1);
        (v / c) * self.cols() + u / c
    }
    /// Stamp of the last raw frame used, ns.
    pub fn stamp_ns(&self) -> u64 {
        self.header.stamp.as_nanos()
    }
    /// The depth cells, metres (NaN = none).
    pub fn depth_cells(&self) -> Vec<f32> {
        crate::image::f32_le_values(&self.depth.data)
    }
    /// The σ cells, metres (NaN = none).
    pub fn sigma_cells(&self) -> Vec<f32> {
        crate::image::f32_le_values(&self.sigma.data)
    }
    /// Check that both images are 32FC1 `cols() × rows()` with a non-zero cell size.
    pub fn validate(&self) -> Result<(), SubrangeDepthError> {
        let bad = |reason: String| SubrangeDepthError { subrange: self.subrange, reason };
        if self.cell_px == 0 || self.image_width == 0 || self.image_height == 0 {
            return Err(bad(format!(
                "cell_px {} over a {}x{} image: all must be > 0",
                self.cell_px, self.image_width, self.image_height
            )));
        }
        let (cols, rows) = (self.cols(), self.rows());
        for (name, img) in [("depth", &self.depth), ("sigma", &self.sigma)] {
            if img.encoding != "32FC1"
                || img.width as usize != cols
                || img.height as usize != rows
                || img.step as usize != cols * 4
                || img.data.len() != cols * rows * 4
                || img.is_bigendian != 0
            {
                return Err(bad(format!(
                    "{name} is {:?} {}x{} step {} with {} bytes, expected 32FC1 little-endian {cols}x{rows} \
                     ({}x{} pixels in {} px cells)",
                    img.encoding,
                    img.width,
                    img.height,
                    img.step,
                    img.data.len(),
                    self.image_width,
                    self.image_height,
                    self.cell_px
                )));
            }
        }
        Ok(())
    }
}

crate::ros_message! {
    /// Which sub-ranges to visit next.
    pub struct SubrangeSchedule = "coax_msgs/msg/SubrangeSchedule", definition = include_str!("../ros2/coax_msgs/msg/SubrangeSchedule.msg"), {
        /// stamp
        pub header: Header,
        /// sub-range indices to visit, in order, for one cycle
        pub subranges: Vec<u8>,
        /// per sub-range: fraction of pixels with valid depth there
        pub occupancy: Vec<f32>,
        /// per sub-range: fraction of pixels with signal but no depth
        pub signal_without_depth: Vec<f32>,
        /// why this schedule
        pub reason: String,
    }
}
