//! Standard ROS 2 message types Coax publishes or consumes, field-for-field as in
//! `ros2/common_interfaces` and `ros2/rcl_interfaces` (Jazzy–Lyrical: identical fields and hashes).

/// `builtin_interfaces/msg/*`
pub mod builtin_interfaces {
    crate::ros_message! {
        /// Time since the UNIX epoch (or the clock's epoch), split as ROS does.
        pub struct Time = "builtin_interfaces/msg/Time", definition = "int32 sec\nuint32 nanosec\n", {
            /// whole seconds
            pub sec: i32,
            /// nanoseconds within the second, 0..1e9
            pub nanosec: u32,
        }
    }

    impl Time {
        /// From nanoseconds since the epoch (saturating at the i32 seconds range).
        pub fn from_nanos(ns: u64) -> Self {
            let sec = (ns / 1_000_000_000).min(i32::MAX as u64) as i32;
            Self { sec, nanosec: (ns % 1_000_000_000) as u32 }
        }
        /// Nanoseconds since the epoch (negative seconds clamp to 0).
        pub fn as_nanos(&self) -> u64 {
            (self.sec.max(0) as u64) * 1_000_000_000 + u64::from(self.nanosec)
        }
    }
}

/// `std_msgs/msg/*`
pub mod std_msgs {
    use super::builtin_interfaces::Time;
    crate::ros_message! {
        /// Standard metadata for stamped data.
        pub struct Header = "std_msgs/msg/Header",
            definition = "builtin_interfaces/Time stamp\nstring frame_id\n", {
            /// acquisition time
            pub stamp: Time,
            /// coordinate frame the data is expressed in
            pub frame_id: String,
        }
    }
    impl Header {
        /// A header stamped at `ns` nanoseconds in `frame_id`.
        pub fn new(ns: u64, frame_id: &str) -> Self {
            Self { stamp: Time::from_nanos(ns), frame_id: frame_id.to_owned() }
        }
    }
}

/// `sensor_msgs/msg/*`
pub mod sensor_msgs {
    use super::std_msgs::Header;

    crate::ros_message! {
        /// A compressed image (`format`: "png", "jpeg", or image_transport's "16UC1; compressedDepth png").
        pub struct CompressedImage = "sensor_msgs/msg/CompressedImage", definition = "std_msgs/Header header\nstring format\nuint8[] data\n", {
            /// stamp and optical frame
            pub header: Header,
            /// codec and pixel format
            pub format: String,
            /// the compressed bytes
            pub data: Vec<u8>,
        }
    }

    crate::ros_message! {
        /// An uncompressed image.
        pub struct Image = "sensor_msgs/msg/Image", definition = "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n", {
            /// stamp and optical frame
            pub header: Header,
            /// rows
            pub height: u32,
            /// columns
            pub width: u32,
            /// `mono16`, `rgb8`, `32FC1`, …
            pub encoding: String,
            /// 1 if multi-byte samples are big endian
            pub is_bigendian: u8,
            /// bytes per row
            pub step: u32,
            /// `step * height` bytes
            pub data: Vec<u8>,
        }
    }

    crate::ros_message! {
        /// One field of a point in a PointCloud2.
        pub struct PointField = "sensor_msgs/msg/PointField", definition = "uint8 INT8    = 1\nuint8 UINT8   = 2\nuint8 INT16   = 3\nuint8 UINT16  = 4\nuint8 INT32   = 5\nuint8 UINT32  = 6\nuint8 FLOAT32 = 7\nuint8 FLOAT64 = 8\nstring name\nuint32 offset\nuint8  datatype\nuint32 count\n", {
            /// field name (`x`, `rgb`, …)
            pub name: String,
            /// byte offset inside the point
            pub offset: u32,
            /// one of the datatype constants
            pub datatype: u8,
            /// elements in the field
            pub count: u32,
        }
    }

    impl PointField {
        /// `FLOAT32` datatype constant.
        pub const FLOAT32: u8 = 7;
        /// `FLOAT64` datatype constant.
        pub const FLOAT64: u8 = 8;
        /// `UINT32` datatype constant.
        pub const UINT32: u8 = 6;
        /// `UINT16` datatype constant.
        pub const UINT16: u8 = 4;
        /// `UINT8` datatype constant.
        pub const UINT8: u8 = 2;
    }

    crate::ros_message! {
        /// A point cloud with arbitrary per-point fields.
        pub struct PointCloud2 = "sensor_msgs/msg/PointCloud2", definition = "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\nbool    is_bigendian\nuint32  point_step\nuint32  row_step\nuint8[] data\nbool is_dense\n", {
            /// stamp and frame
            pub header: Header,
            /// rows (1 for unorganized clouds)
            pub height: u32,
            /// points per row
            pub width: u32,
            /// layout of one point
            pub fields: Vec<PointField>,
            /// byte order of `data`
            pub is_bigendian: bool,
            /// bytes per point
            pub point_step: u32,
            /// bytes per row
            pub row_step: u32,
            /// `row_step * height` bytes
            pub data: Vec<u8>,
            /// true if no point is invalid (NaN)
            pub is_dense: bool,
        }
    }

    crate::ros_message! {
        /// A rectangular region of an image.
        pub struct RegionOfInterest = "sensor_msgs/msg/RegionOfInterest", definition = "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n", {
            /// leftmost column
            pub x_offset: u32,
            /// top row
            pub y_offset: u32,
            /// rows
            pub height: u32,
            /// columns
            pub width: u32,
            /// whether the ROI should be rectified
            pub do_rectify: bool,
        }
    }

    crate::ros_message! {
        /// Intrinsic calibration of a pinhole camera.
        pub struct CameraInfo = "sensor_msgs/msg/CameraInfo", definition = "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\nfloat64[9]  k\nfloat64[9]  r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nRegionOfInterest roi\n", {
            /// stamp and optical frame
            pub header: Header,
            /// image rows
            pub height: u32,
            /// image columns
            pub width: u32,
            /// `plumb_bob`, …
            pub distortion_model: String,
            /// distortion coefficients
            pub d: Vec<f64>,
            /// intrinsic matrix, row-major
            pub k: [f64; 9],
            /// rectification rotation, row-major
            pub r: [f64; 9],
            /// projection matrix, row-major 3x4
            pub p: [f64; 12],
            /// horizontal binning
            pub binning_x: u32,
            /// vertical binning
            pub binning_y: u32,
            /// region of interest
            pub roi: RegionOfInterest,
        }
    }
}

/// `geometry_msgs/msg/*` (what a transform needs)
pub mod geometry_msgs {
    use super::std_msgs::Header;

    crate::ros_message! {
        /// A 3-vector.
        pub struct Vector3 = "geometry_msgs/msg/Vector3", definition = "float64 x\nfloat64 y\nfloat64 z\n", {
            /// x
            pub x: f64,
            /// y
            pub y: f64,
            /// z
            pub z: f64,
        }
    }

    crate::ros_message! {
        /// A rotation as a unit quaternion.
        pub struct Quaternion = "geometry_msgs/msg/Quaternion", definition = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n", {
            /// x
            pub x: f64,
            /// y
            pub y: f64,
            /// z
            pub z: f64,
            /// w
            pub w: f64,
        }
    }

    crate::ros_message! {
        /// A rigid transform: translation, then rotation.
        pub struct Transform = "geometry_msgs/msg/Transform", definition = "Vector3 translation\nQuaternion rotation\n", {
            /// metres
            pub translation: Vector3,
            /// unit quaternion
            pub rotation: Quaternion,
        }
    }

    crate::ros_message! {
        /// The transform from `header.frame_id` to `child_frame_id`.
        pub struct TransformStamped = "geometry_msgs/msg/TransformStamped", definition = "std_msgs/Header header\nstring child_frame_id\nTransform transform\n", {
            /// stamp and parent frame
            pub header: Header,
            /// child frame
            pub child_frame_id: String,
            /// child pose in the parent frame
            pub transform: Transform,
        }
    }
}

/// `tf2_msgs/msg/*`
pub mod tf2_msgs {
    use super::geometry_msgs::TransformStamped;

    crate::ros_message! {
        /// Transforms on `/tf` and `/tf_static`.
        pub struct TFMessage = "tf2_msgs/msg/TFMessage", definition = "geometry_msgs/TransformStamped[] transforms\n", {
            /// the transforms
            pub transforms: Vec<TransformStamped>,
        }
    }
}

/// `diagnostic_msgs/msg/*`
pub mod diagnostic_msgs {
    use super::std_msgs::Header;
    use crate::field::Octet;

    crate::ros_message! {
        /// A key/value pair of a diagnostic status.
        pub struct KeyValue = "diagnostic_msgs/msg/KeyValue", definition = "string key\nstring value\n", {
            /// what
            pub key: String,
            /// its value, as text
            pub value: String,
        }
    }

    crate::ros_message! {
        /// Status of one component.
        pub struct DiagnosticStatus = "diagnostic_msgs/msg/DiagnosticStatus", definition = "byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\nbyte level\nstring name\nstring message\nstring hardware_id\nKeyValue[] values\n", {
            /// OK / WARN / ERROR / STALE
            pub level: Octet,
            /// component name (`coax: camera_grabber`)
            pub name: String,
            /// human-readable summary
            pub message: String,
            /// device identifier
            pub hardware_id: String,
            /// details
            pub values: Vec<KeyValue>,
        }
    }

    impl DiagnosticStatus {
        /// level OK
        pub const OK: Octet = Octet(0);
        /// level WARN
        pub const WARN: Octet = Octet(1);
        /// level ERROR
        pub const ERROR: Octet = Octet(2);
        /// level STALE
        pub const STALE: Octet = Octet(3);
    }

    crate::ros_message! {
        /// Statuses published together on `/diagnostics`.
        pub struct DiagnosticArray = "diagnostic_msgs/msg/DiagnosticArray", definition = "std_msgs/Header header\nDiagnosticStatus[] status\n", {
            /// stamp
            pub header: Header,
            /// statuses
            pub status: Vec<DiagnosticStatus>,
        }
    }
}
