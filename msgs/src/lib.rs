//! Coax message types: ROS 2-compatible Rust structs, their XCDR1 codec, type names, RIHS01
//! hashes, `ros2msg` schema texts and the topic names of the sensor.
//!
//! ```
//! use coax_msgs::{decode, encode, RosMessage, sensor_msgs::Image, std_msgs::Header};
//! let img = Image { header: Header::new(1_500_000_000, "coax_optical_frame"), height: 1, width: 2,
//!     encoding: "mono8".into(), is_bigendian: 0, step: 2, data: vec![7, 9] };
//! let bytes = encode(&img);
//! assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
//! assert_eq!(decode::<Image>(&bytes).unwrap(), img);
//! assert_eq!(Image::type_info().dds_name, "sensor_msgs::msg::dds_::Image_");
//! ```
#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod cdr;
pub mod coax;
pub mod field;
pub mod image;
pub mod mosaic;
pub mod ros;
pub mod topics;
pub mod types;

pub use cdr::CdrError;
pub use coax as coax_msgs;
pub use field::Octet;
pub use ros::{builtin_interfaces, diagnostic_msgs, geometry_msgs, sensor_msgs, std_msgs, tf2_msgs};
pub use types::{RosMessage, TypeInfo, decode, decode_leading, encode, encode_with_capacity};

/// Version of the capture contract (DESIGN.md §5) these types implement.
pub const CAPTURE_CONTRACT_VERSION: u16 = 1;
