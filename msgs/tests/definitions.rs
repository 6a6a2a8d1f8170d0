//! The `.msg` files a ROS 2 user builds (msgs/ros2/coax_msgs/msg) and the Rust structs must not
//! drift: same fields, same types, same order; and every schema text names its dependencies the
//! way rosbag2 does.
#![allow(clippy::unwrap_used)]

use coax_msgs::coax_msgs::*;
use coax_msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use coax_msgs::sensor_msgs::{CameraInfo, Image, PointCloud2, PointField, RegionOfInterest};
use coax_msgs::std_msgs::Header;
use coax_msgs::types::{msg_fields, short_name};
use coax_msgs::{RosMessage, builtin_interfaces::Time};
use std::path::Path;

fn same_fields<M: RosMessage>(definition: &str) {
    let pkg = M::ROS_NAME.split('/').next().unwrap();
    let from_msg: Vec<(String, String)> = msg_fields(definition)
        .into_iter()
        .map(|(ty, name)| {
            // A bare `Foo` refers to the same package; `byte`/`char` are spelled as-is.
            let base = ty.split('[').next().unwrap();
            let primitive = matches!(
                base,
                "bool"
                    | "byte"
                    | "char"
                    | "int8"
                    | "uint8"
                    | "int16"
                    | "uint16"
                    | "int32"
                    | "uint32"
                    | "int64"
                    | "uint64"
                    | "float32"
                    | "float64"
                    | "string"
                    | "wstring"
            );
            let ty = if !primitive && !base.contains('/') { format!("{pkg}/{ty}") } else { ty };
            (ty, name)
        })
        .collect();
    let from_rust: Vec<(String, String)> =
        M::fields().into_iter().map(|f| (f.msg_type, f.name.to_owned())).collect();
    assert_eq!(from_msg, from_rust, "{}: .msg fields and Rust fields differ", M::ROS_NAME);
}

#[test]
fn coax_msg_files_match_rust_types() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("ros2/coax_msgs/msg");
    let read = |name: &str| std::fs::read_to_string(dir.join(format!("{name}.msg"))).unwrap();
    same_fields::<RawFrame>(&read("RawFrame"));
    same_fields::<CalibrationTarget>(&read("CalibrationTarget"));
    same_fields::<LensState>(&read("LensState"));
    same_fields::<LensCommand>(&read("LensCommand"));
    same_fields::<PatternState>(&read("PatternState"));
    same_fields::<SubrangeDepth>(&read("SubrangeDepth"));
    same_fields::<SubrangeSchedule>(&read("SubrangeSchedule"));
    let files = std::fs::read_dir(&dir).unwrap().count();
    assert_eq!(files, 7, "every .msg file is checked above");
    let cmake = std::fs::read_to_string(dir.parent().unwrap().join("CMakeLists.txt")).unwrap();
    for entry in std::fs::read_dir(&dir).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        assert!(cmake.contains(&format!("\"msg/{name}\"")), "CMakeLists.txt misses {name}");
    }
}

#[test]
fn standard_definitions_match_rust_types() {
    same_fields::<Time>(Time::MSG_DEFINITION);
    same_fields::<Header>(Header::MSG_DEFINITION);
    same_fields::<Image>(Image::MSG_DEFINITION);
    same_fields::<PointField>(PointField::MSG_DEFINITION);
    same_fields::<PointCloud2>(PointCloud2::MSG_DEFINITION);
    same_fields::<RegionOfInterest>(RegionOfInterest::MSG_DEFINITION);
    same_fields::<CameraInfo>(CameraInfo::MSG_DEFINITION);
    same_fields::<KeyValue>(KeyValue::MSG_DEFINITION);
    same_fields::<DiagnosticStatus>(DiagnosticStatus::MSG_DEFINITION);
    same_fields::<DiagnosticArray>(DiagnosticArray::MSG_DEFINITION);
}

#[test]
fn schema_text_lists_dependencies_like_rosbag2() {
    let text = &PointCloud2::type_info().schema_text;
    let sections: Vec<&str> = text.lines().filter(|l| l.starts_with("MSG: ")).collect();
    assert_eq!(
        sections,
        ["MSG: sensor_msgs/PointField", "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]
    );
    let sep = "=".repeat(80);
    assert_eq!(text.lines().filter(|l| *l == sep).count(), 3);
    assert!(text.starts_with("std_msgs/Header header\n"));
    let raw = &RawFrame::type_info().schema_text;
    assert!(raw.starts_with("# One exposure of the RGB-NIR mosaic sensor"));
    let deps: Vec<&str> = raw.lines().filter(|l| l.starts_with("MSG: ")).collect();
    assert_eq!(deps, ["MSG: sensor_msgs/Image", "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]);
    assert_eq!(short_name("coax_msgs/msg/RawFrame"), "coax_msgs/RawFrame");
    assert_eq!(RawFrame::type_info().dds_name, "coax_msgs::msg::dds_::RawFrame_");
}
