//! Byte identity with ROS 2: the same messages built here and serialized by `rosbags`
//! (`golden/make_golden.py` → `golden/vectors.json`) must give the same bytes, and decode back.
//! Type hashes must equal both the REP-2011 values published for the standard types and what
//! rosbags' `hash_rihs01` computes for coax_msgs.
#![allow(clippy::unwrap_used, clippy::type_complexity)]

use coax_msgs::coax_msgs::*;
use coax_msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use coax_msgs::geometry_msgs::{Quaternion, Transform, TransformStamped, Vector3};
use coax_msgs::sensor_msgs::{CameraInfo, CompressedImage, Image, PointCloud2, PointField, RegionOfInterest};
use coax_msgs::std_msgs::Header;
use coax_msgs::tf2_msgs::TFMessage;
use coax_msgs::{Octet, RosMessage, builtin_interfaces::Time, decode, encode};
use std::collections::BTreeMap;

fn vectors() -> (BTreeMap<String, (String, Vec<u8>)>, BTreeMap<String, String>) {
    let text = include_str!("golden/vectors.json");
    let v: serde_json::Value = serde_json::from_str(text).unwrap();
    let mut out = BTreeMap::new();
    for e in v["vectors"].as_array().unwrap() {
        let hex = e["hex"].as_str().unwrap();
        let bytes =
            (0..hex.len()).step_by(2).map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap()).collect();
        out.insert(e["name"].as_str().unwrap().to_owned(), (e["type"].as_str().unwrap().to_owned(), bytes));
    }
    let hashes = v["hashes"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), v.as_str().unwrap().to_owned()))
        .collect();
    (out, hashes)
}

fn header(sec: i32, nanosec: u32, frame: &str) -> Header {
    Header { stamp: Time { sec, nanosec }, frame_id: frame.into() }
}

fn image(h: u32, w: u32, enc: &str, step: u32, data: Vec<u8>, frame: &str) -> Image {
    Image {
        header: header(1, 2, frame),
        height: h,
        width: w,
        encoding: enc.into(),
        is_bigendian: 0,
        step,
        data,
    }
}

fn f32le(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn pf(name: &str, offset: u32) -> PointField {
    PointField { name: name.into(), offset, datatype: PointField::FLOAT32, count: 1 }
}

/// Compare our bytes with the golden ones and decode the golden bytes back.
fn check<M: RosMessage>(name: &str, msg: M, golden: &BTreeMap<String, (String, Vec<u8>)>) {
    let (ty, bytes) = golden.get(name).unwrap_or_else(|| panic!("no golden vector {name}"));
    assert_eq!(ty, M::ROS_NAME, "{name}: type");
    let ours = encode(&msg);
    assert_eq!(hex(&ours), hex(bytes), "{name}: encoded bytes differ from rosbags");
    let back: M = decode(bytes).unwrap();
    // NaN != NaN, so compare re-encoded bytes rather than values.
    assert_eq!(encode(&back), *bytes, "{name}: decode(golden) does not re-encode identically");
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

#[test]
fn cdr_bytes_match_rosbags() {
    let (g, _) = vectors();
    check("time", Time { sec: -3, nanosec: 999_999_999 }, &g);
    check("header_empty_frame", header(0, 0, ""), &g);
    check("header_odd_frame", header(1, 2, "abcde"), &g);
    check("image_rgb8_2x1", image(1, 2, "rgb8", 6, vec![1, 2, 3, 4, 5, 6], "cam"), &g);
    check("image_empty", image(0, 0, "mono16", 0, vec![], "x"), &g);
    check(
        "pointcloud_xyz_1",
        PointCloud2 {
            header: header(1, 2, "map"),
            height: 1,
            width: 1,
            fields: vec![pf("x", 0), pf("y", 4), pf("z", 8)],
            is_bigendian: false,
            point_step: 12,
            row_step: 12,
            data: f32le(&[1.0, 2.0, 3.0]),
            is_dense: true,
        },
        &g,
    );
    check(
        "pointcloud_xyzrgb_2x1_nan",
        PointCloud2 {
            header: header(1_700_000_000, 123_456_789, "coax_optical_frame"),
            height: 2,
            width: 1,
            fields: vec![pf("x", 0), pf("y", 4), pf("z", 8), pf("rgb", 12)],
            is_bigendian: false,
            point_step: 16,
            row_step: 16,
            data: f32le(&[0.5, -0.25, 1.5, 1.0e-38, f32::NAN, f32::NAN, f32::NAN, 0.0]),
            is_dense: false,
        },
        &g,
    );
    check("pointcloud_empty", PointCloud2 { is_dense: true, ..Default::default() }, &g);
    let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    check(
        "camera_info_plumb_bob",
        CameraInfo {
            header: header(5, 6, "cam"),
            height: 480,
            width: 640,
            distortion_model: "plumb_bob".into(),
            d: vec![0.1, -0.2, 0.001, 0.002, 0.0],
            k: [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0],
            r: identity,
            p: [500.0, 0.0, 320.0, 0.0, 0.0, 500.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            binning_x: 0,
            binning_y: 0,
            roi: RegionOfInterest::default(),
        },
        &g,
    );
    check(
        "camera_info_no_distortion",
        CameraInfo {
            header: header(7, 8, "coax_optical_frame"),
            height: 544,
            width: 1024,
            distortion_model: String::new(),
            d: vec![],
            k: [1762.5, 0.0, 512.0, 0.0, 1762.5, 272.0, 0.0, 0.0, 1.0],
            r: identity,
            p: [1762.5, 0.0, 512.0, 0.0, 0.0, 1762.5, 272.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            binning_x: 1,
            binning_y: 2,
            roi: RegionOfInterest { x_offset: 3, y_offset: 4, height: 5, width: 6, do_rectify: true },
        },
        &g,
    );
    check(
        "diagnostic_array",
        DiagnosticArray {
            header: header(9, 10, ""),
            status: vec![
                DiagnosticStatus {
                    level: DiagnosticStatus::OK,
                    name: "coax: camera".into(),
                    message: "ok".into(),
                    hardware_id: "sim".into(),
                    values: vec![KeyValue { key: "fps".into(), value: "170.0".into() }],
                },
                DiagnosticStatus { level: Octet(2), name: "coax: lens".into(), ..Default::default() },
            ],
        },
        &g,
    );
    let mono: Vec<u8> =
        [0u16, 1, 4095, 17, 256, 2048, 3, 65535].iter().flat_map(|x| x.to_le_bytes()).collect();
    let mut raw_image = image(2, 4, "mono16", 8, mono, "coax_optical_frame");
    raw_image.header = header(11, 12, "coax_optical_frame");
    check(
        "raw_frame_4x2",
        RawFrame {
            header: header(11, 12, "coax_optical_frame"),
            sequence: 1_234_567_890_123,
            subrange: 2,
            lens_power_dpt: -0.35,
            lens_settled: true,
            pattern_id: RawFrame::PATTERN_DARK,
            pattern_shift: 3,
            exposure_us: 2500.0,
            mosaic: "RGBN".into(),
            bit_depth: 12,
            image: raw_image,
        },
        &g,
    );
    check(
        "calibration_target",
        CalibrationTarget {
            header: header(13, 14, "coax_optical_frame"),
            distance_m: 0.345,
            reflectance: 0.8,
        },
        &g,
    );
    check(
        "lens_state",
        LensState {
            header: header(15, 16, "coax_link"),
            subrange: 1,
            commanded_power_dpt: 0.5,
            power_dpt: 0.4999,
            settled: false,
            settle_time_s: 0.0,
            temperature_c: 31.5,
            mode: LensState::MODE_FOCAL_POWER,
            hardware_id: "EL-16-40-TC sim".into(),
        },
        &g,
    );
    check(
        "lens_command",
        LensCommand {
            header: header(17, 18, ""),
            action: LensCommand::ACTION_SET_POWER,
            subrange: 0,
            power_dpt: 1.25,
        },
        &g,
    );
    check(
        "pattern_state",
        PatternState {
            header: header(19, 20, "coax_optical_frame"),
            pattern_id: 7,
            pattern_shift: 1,
            shift_count: 4,
            period_o_px: 21.5,
            period_e_px: 24.0,
            exposure_us: 5000.0,
            name: "crossed_sine_near".into(),
        },
        &g,
    );
    check(
        "subrange_depth",
        SubrangeDepth {
            header: header(21, 22, "coax_optical_frame"),
            subrange: 0,
            lens_power_dpt: 0.5,
            first_sequence: 40,
            last_sequence: 43,
            min_depth_m: 0.34,
            max_depth_m: 0.55,
            valid_pixels: 2,
            signal_pixels: 3,
            shot_count: 5,
            image_width: 7,
            image_height: 3,
            cell_px: 4,
            depth: image(1, 2, "32FC1", 8, f32le(&[0.4, f32::NAN]), "coax_optical_frame"),
            sigma: image(1, 2, "32FC1", 8, f32le(&[0.002, f32::NAN]), "coax_optical_frame"),
        },
        &g,
    );
    check(
        "subrange_schedule",
        SubrangeSchedule {
            header: header(23, 24, ""),
            subranges: vec![0, 2, 0, 1],
            occupancy: vec![0.5, 0.0, 0.25],
            signal_without_depth: vec![],
            reason: "coverage".into(),
        },
        &g,
    );
    check(
        "tf_static",
        TFMessage {
            transforms: vec![TransformStamped {
                header: header(25, 26, "coax_link"),
                child_frame_id: "coax_optical_frame".into(),
                transform: Transform {
                    translation: Vector3 { x: 0.0, y: 0.0, z: 0.0 },
                    rotation: Quaternion { x: -0.5, y: 0.5, z: -0.5, w: 0.5 },
                },
            }],
        },
        &g,
    );
    check(
        "compressed_image",
        CompressedImage {
            header: header(27, 28, "coax_optical_frame"),
            format: "png".into(),
            data: vec![137, 80, 78, 71],
        },
        &g,
    );
    assert_eq!(g.len(), 20, "every golden vector is checked above");
}

/// The header of a rosbags-serialized Image or PointCloud2 reads alone from the payload's first
/// bytes, whatever follows it (what a consumer that only needs stamps relies on).
#[test]
fn a_leading_header_reads_from_the_payloads_start() {
    let (g, _) = vectors();
    for (name, want) in [
        ("image_rgb8_2x1", header(1, 2, "cam")),
        ("pointcloud_xyz_1", header(1, 2, "map")),
        ("pointcloud_xyzrgb_2x1_nan", header(1_700_000_000, 123_456_789, "coax_optical_frame")),
    ] {
        let bytes = &g[name].1;
        assert_eq!(coax_msgs::decode_leading::<Header>(bytes).unwrap(), want, "{name}");
        // 4 (encapsulation) + 8 (stamp) + 4 (length) + the frame id and its NUL end the header
        let end = 4 + 8 + 4 + want.frame_id.len() + 1;
        assert_eq!(
            coax_msgs::decode_leading::<Header>(&bytes[..end]).unwrap(),
            want,
            "{name}, header bytes only"
        );
        assert!(coax_msgs::decode_leading::<Header>(&bytes[..end - 1]).is_err(), "{name}, one byte short");
    }
}

/// REP-2011 hashes of the standard types as published (interop.md §2.1), independent of rosbags.
#[test]
fn standard_type_hashes_match_published_values() {
    let published = [
        (Time::type_info(), "b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197"),
        (Header::type_info(), "f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01"),
        (Image::type_info(), "d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"),
        (PointCloud2::type_info(), "9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5"),
        (PointField::type_info(), "5c6a4750728c2bcfbbf7037225b20b02d4429634732146b742dee1726637ef01"),
        (CameraInfo::type_info(), "b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275"),
        (RegionOfInterest::type_info(), "ad16bcba5f9131dcdba6fbded19f726f5440e3c513b4fb586dd3027eeed8abb1"),
        (CompressedImage::type_info(), "15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a"),
    ];
    for (info, hash) in published {
        assert_eq!(info.type_hash, format!("RIHS01_{hash}"), "{}", info.ros_name);
    }
}

/// Every type's hash equals rosbags' `hash_rihs01` (coax_msgs registered from the .msg files).
#[test]
fn all_hashes_match_rosbags() {
    let (_, hashes) = vectors();
    let ours = [
        Time::type_info(),
        Header::type_info(),
        Image::type_info(),
        PointField::type_info(),
        PointCloud2::type_info(),
        RegionOfInterest::type_info(),
        CameraInfo::type_info(),
        KeyValue::type_info(),
        DiagnosticStatus::type_info(),
        DiagnosticArray::type_info(),
        RawFrame::type_info(),
        CalibrationTarget::type_info(),
        LensState::type_info(),
        LensCommand::type_info(),
        PatternState::type_info(),
        SubrangeDepth::type_info(),
        SubrangeSchedule::type_info(),
        CompressedImage::type_info(),
        Vector3::type_info(),
        Quaternion::type_info(),
        Transform::type_info(),
        TransformStamped::type_info(),
        TFMessage::type_info(),
    ];
    assert_eq!(ours.len(), hashes.len());
    for info in ours {
        assert_eq!(Some(&info.type_hash), hashes.get(info.ros_name), "{}", info.ros_name);
    }
}
