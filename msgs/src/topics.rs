//! Topic names of the sensor (DESIGN.md §3) and the optical frames (REP-103/105).

/// Lens state, `coax_msgs/msg/LensState`.
pub const LENS_STATE: &str = "/coax/lens/state";
/// Lens commands, `coax_msgs/msg/LensCommand`.
pub const LENS_COMMAND: &str = "/coax/lens/command";
/// Projector state, `coax_msgs/msg/PatternState`.
pub const PROJECTOR_STATE: &str = "/coax/projector/state";
/// Raw mosaic frames, `coax_msgs/msg/RawFrame`.
pub const CAMERA_RAW: &str = "/coax/camera/raw";
/// NIR channel, `sensor_msgs/msg/Image` mono16.
pub const CAMERA_NIR: &str = "/coax/camera/nir/image_raw";
/// RGB channel, `sensor_msgs/msg/Image` rgb8.
pub const CAMERA_COLOR: &str = "/coax/camera/color/image_raw";
/// RGB channel as JPEG, `sensor_msgs/msg/CompressedImage` (`rgb8; jpeg compressed bgr8`), only
/// while subscribed.
pub const CAMERA_COLOR_COMPRESSED: &str = "/coax/camera/color/image_raw/compressed";
/// Pinhole model of the NIR/RGB grid, `sensor_msgs/msg/CameraInfo`.
pub const CAMERA_INFO: &str = "/coax/camera/color/camera_info";
/// Calibration target markers, `coax_msgs/msg/CalibrationTarget`.
pub const CALIBRATION_TARGET: &str = "/coax/calibration/target";
/// Per-sub-range depth, `coax_msgs/msg/SubrangeDepth`.
pub const DEPTH_SUBRANGE: &str = "/coax/depth/subrange";
/// Merged depth, `sensor_msgs/msg/Image` 32FC1 metres.
pub const DEPTH_IMAGE: &str = "/coax/depth/image";
/// Merged depth in compressed_depth_image_transport's format, `sensor_msgs/msg/CompressedImage`
/// (`16UC1; compressedDepth png|rvl`: millimetres in 16 bits, 0 = none), only while subscribed.
pub const DEPTH_COMPRESSED_DEPTH: &str = "/coax/depth/image/compressedDepth";
/// Merged depth as a 16-bit grayscale PNG of millimetres, `sensor_msgs/msg/CompressedImage`
/// (`16UC1; png compressed`, what Foxglove's image panel decodes), only while subscribed.
pub const DEPTH_COMPRESSED: &str = "/coax/depth/image/compressed";
/// Merged depth uncertainty, `sensor_msgs/msg/Image` 32FC1 metres.
pub const DEPTH_SIGMA: &str = "/coax/depth/sigma";
/// Coloured organized cloud, `sensor_msgs/msg/PointCloud2`.
pub const POINTS: &str = "/coax/points";
/// Every n-th point of the cloud in both directions (organized), `sensor_msgs/msg/PointCloud2`,
/// only while subscribed.
pub const POINTS_DECIMATED: &str = "/coax/points/decimated";
/// Sub-range schedule, `coax_msgs/msg/SubrangeSchedule`.
pub const SCHEDULE: &str = "/coax/schedule";
/// Static transforms (`coax_link` → `coax_optical_frame`), `tf2_msgs/msg/TFMessage`.
pub const TF_STATIC: &str = "/tf_static";
/// Diagnostics, `diagnostic_msgs/msg/DiagnosticArray`.
pub const DIAGNOSTICS: &str = "/diagnostics";

/// Body frame, x forward (REP-103).
pub const FRAME_LINK: &str = "coax_link";
/// Optical frame, z forward, x right, y down, origin at the stop (REP-103).
pub const FRAME_OPTICAL: &str = "coax_optical_frame";

/// Every topic the sensor publishes, with its ROS type name (what `coax bag record` takes by default).
pub const ALL: &[(&str, &str)] = &[
    (LENS_STATE, "coax_msgs/msg/LensState"),
    (LENS_COMMAND, "coax_msgs/msg/LensCommand"),
    (PROJECTOR_STATE, "coax_msgs/msg/PatternState"),
    (CAMERA_RAW, "coax_msgs/msg/RawFrame"),
    (CAMERA_NIR, "sensor_msgs/msg/Image"),
    (CAMERA_COLOR, "sensor_msgs/msg/Image"),
    (CAMERA_COLOR_COMPRESSED, "sensor_msgs/msg/CompressedImage"),
    (CAMERA_INFO, "sensor_msgs/msg/CameraInfo"),
    (CALIBRATION_TARGET, "coax_msgs/msg/CalibrationTarget"),
    (DEPTH_SUBRANGE, "coax_msgs/msg/SubrangeDepth"),
    (DEPTH_IMAGE, "sensor_msgs/msg/Image"),
    (DEPTH_COMPRESSED_DEPTH, "sensor_msgs/msg/CompressedImage"),
    (DEPTH_COMPRESSED, "sensor_msgs/msg/CompressedImage"),
    (DEPTH_SIGMA, "sensor_msgs/msg/Image"),
    (POINTS, "sensor_msgs/msg/PointCloud2"),
    (POINTS_DECIMATED, "sensor_msgs/msg/PointCloud2"),
    (SCHEDULE, "coax_msgs/msg/SubrangeSchedule"),
    (TF_STATIC, "tf2_msgs/msg/TFMessage"),
    (DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray"),
];
