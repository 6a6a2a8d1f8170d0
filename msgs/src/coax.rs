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
        /// sub-range preset index; 255 = use `power_dpt`
        pub subrange: u8,
        /// explicit focal power, diopters
        pub power_dpt: f64,
    }
}

impl LensCommand {
    /// `subrange` value that selects the explicit `power_dpt`.
    pub const EXPLICIT_POWER: u8 = 255;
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
        /// grating period along the ordinary-meridian direction, DMD pixels
        pub period_o_px: f32,
        /// grating period along the extraordinary-meridian direction, DMD pixels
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
        /// 32FC1 depth, metres, NaN = none
        pub depth: Image,
        /// 32FC1 one-sigma uncertainty, metres
        pub sigma: Image,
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
