#!/usr/bin/env python3
"""Golden CDR vectors and RIHS01 hashes from an independent implementation (rosbags).

Writes msgs/tests/golden/vectors.json. `msgs/tests/golden.rs` builds the same messages in Rust and
requires byte identity; the test script reruns this file and fails if the checked-in vectors
drift from what rosbags produces (so the fixture can never silently go stale).

Usage: make_golden.py [OUTPUT.json]   (default: print to stdout)
"""
import json
import sys
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

HERE = Path(__file__).resolve().parent
MSG_DIR = HERE.parent.parent / "ros2" / "coax_msgs" / "msg"

ts = get_typestore(Stores.ROS2_JAZZY)
coax_types = {}
for path in sorted(MSG_DIR.glob("*.msg")):
    coax_types.update(get_types_from_msg(path.read_text(), f"coax_msgs/msg/{path.stem}"))
ts.register(coax_types)
T = ts.types


def time(sec, nsec):
    return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)


def header(sec, nsec, frame):
    return T["std_msgs/msg/Header"](stamp=time(sec, nsec), frame_id=frame)


def u8(values):
    return np.array(values, dtype=np.uint8)


def image(h, w, enc, step, data, frame="cam", sec=1, nsec=2, big=0):
    return T["sensor_msgs/msg/Image"](header=header(sec, nsec, frame), height=h, width=w, encoding=enc,
                                       is_bigendian=big, step=step, data=u8(data))


def pf(name, offset, datatype, count):
    return T["sensor_msgs/msg/PointField"](name=name, offset=offset, datatype=datatype, count=count)


def f32le(values):
    return list(np.array(values, dtype="<f4").tobytes())


def mono16le(values):
    return list(np.array(values, dtype="<u2").tobytes())


roi = T["sensor_msgs/msg/RegionOfInterest"]
cases = [
    ("time", "builtin_interfaces/msg/Time", time(-3, 999_999_999)),
    ("header_empty_frame", "std_msgs/msg/Header", header(0, 0, "")),
    ("header_odd_frame", "std_msgs/msg/Header", header(1, 2, "abcde")),
    ("image_rgb8_2x1", "sensor_msgs/msg/Image", image(1, 2, "rgb8", 6, [1, 2, 3, 4, 5, 6])),
    ("image_empty", "sensor_msgs/msg/Image", image(0, 0, "mono16", 0, [], frame="x")),
    ("pointcloud_xyz_1", "sensor_msgs/msg/PointCloud2", T["sensor_msgs/msg/PointCloud2"](
        header=header(1, 2, "map"), height=1, width=1,
        fields=[pf("x", 0, 7, 1), pf("y", 4, 7, 1), pf("z", 8, 7, 1)], is_bigendian=False,
        point_step=12, row_step=12, data=u8(f32le([1.0, 2.0, 3.0])), is_dense=True)),
    ("pointcloud_xyzrgb_2x1_nan", "sensor_msgs/msg/PointCloud2", T["sensor_msgs/msg/PointCloud2"](
        header=header(1_700_000_000, 123_456_789, "coax_optical_frame"), height=2, width=1,
        fields=[pf("x", 0, 7, 1), pf("y", 4, 7, 1), pf("z", 8, 7, 1), pf("rgb", 12, 7, 1)],
        is_bigendian=False, point_step=16, row_step=16,
        data=u8(f32le([0.5, -0.25, 1.5, 1.0e-38, float("nan"), float("nan"), float("nan"), 0.0])),
        is_dense=False)),
    ("pointcloud_empty", "sensor_msgs/msg/PointCloud2", T["sensor_msgs/msg/PointCloud2"](
        header=header(0, 0, ""), height=0, width=0, fields=[], is_bigendian=False,
        point_step=0, row_step=0, data=u8([]), is_dense=True)),
    ("camera_info_plumb_bob", "sensor_msgs/msg/CameraInfo", T["sensor_msgs/msg/CameraInfo"](
        header=header(5, 6, "cam"), height=480, width=640, distortion_model="plumb_bob",
        d=np.array([0.1, -0.2, 0.001, 0.002, 0.0]),
        k=np.array([500.0, 0, 320, 0, 500, 240, 0, 0, 1]), r=np.array([1.0, 0, 0, 0, 1, 0, 0, 0, 1]),
        p=np.array([500.0, 0, 320, 0, 0, 500, 240, 0, 0, 0, 1, 0]), binning_x=0, binning_y=0,
        roi=roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))),
    ("camera_info_no_distortion", "sensor_msgs/msg/CameraInfo", T["sensor_msgs/msg/CameraInfo"](
        header=header(7, 8, "coax_optical_frame"), height=544, width=1024, distortion_model="",
        d=np.array([], dtype=np.float64),
        k=np.array([1762.5, 0, 512, 0, 1762.5, 272, 0, 0, 1]), r=np.array([1.0, 0, 0, 0, 1, 0, 0, 0, 1]),
        p=np.array([1762.5, 0, 512, 0, 0, 1762.5, 272, 0, 0, 0, 1, 0]), binning_x=1, binning_y=2,
        roi=roi(x_offset=3, y_offset=4, height=5, width=6, do_rectify=True))),
    ("diagnostic_array", "diagnostic_msgs/msg/DiagnosticArray", T["diagnostic_msgs/msg/DiagnosticArray"](
        header=header(9, 10, ""), status=[
            T["diagnostic_msgs/msg/DiagnosticStatus"](level=0, name="coax: camera", message="ok",
                hardware_id="sim", values=[T["diagnostic_msgs/msg/KeyValue"](key="fps", value="170.0")]),
            T["diagnostic_msgs/msg/DiagnosticStatus"](level=2, name="coax: lens", message="",
                hardware_id="", values=[]),
        ])),
    ("raw_frame_4x2", "coax_msgs/msg/RawFrame", T["coax_msgs/msg/RawFrame"](
        header=header(11, 12, "coax_optical_frame"), sequence=1234567890123, subrange=2,
        lens_power_dpt=-0.35, lens_settled=True, pattern_id=65535, pattern_shift=3, exposure_us=2500.0,
        mosaic="RGBN", bit_depth=12,
        image=image(2, 4, "mono16", 8, mono16le([0, 1, 4095, 17, 256, 2048, 3, 65535]),
                    frame="coax_optical_frame", sec=11, nsec=12))),
    ("calibration_target", "coax_msgs/msg/CalibrationTarget", T["coax_msgs/msg/CalibrationTarget"](
        header=header(13, 14, "coax_optical_frame"), distance_m=0.345, reflectance=0.8)),
    ("lens_state", "coax_msgs/msg/LensState", T["coax_msgs/msg/LensState"](
        header=header(15, 16, "coax_link"), subrange=1, commanded_power_dpt=0.5, power_dpt=0.4999,
        settled=False, settle_time_s=0.0, temperature_c=31.5, mode=1, hardware_id="EL-16-40-TC sim")),
    ("lens_command", "coax_msgs/msg/LensCommand", T["coax_msgs/msg/LensCommand"](
        header=header(17, 18, ""), action=2, subrange=0, power_dpt=1.25)),
    ("pattern_state", "coax_msgs/msg/PatternState", T["coax_msgs/msg/PatternState"](
        header=header(19, 20, "coax_optical_frame"), pattern_id=7, pattern_shift=1, shift_count=4,
        period_o_px=21.5, period_e_px=24.0, exposure_us=5000.0, name="crossed_sine_near")),
    ("subrange_depth", "coax_msgs/msg/SubrangeDepth", T["coax_msgs/msg/SubrangeDepth"](
        header=header(21, 22, "coax_optical_frame"), subrange=0, lens_power_dpt=0.5, first_sequence=40,
        last_sequence=43, min_depth_m=0.34, max_depth_m=0.55, valid_pixels=2, signal_pixels=3,
        shot_count=5, image_width=7, image_height=3, cell_px=4,
        depth=image(1, 2, "32FC1", 8, f32le([0.4, float("nan")]), frame="coax_optical_frame"),
        sigma=image(1, 2, "32FC1", 8, f32le([0.002, float("nan")]), frame="coax_optical_frame"))),
    ("tf_static", "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](transforms=[
        T["geometry_msgs/msg/TransformStamped"](header=header(25, 26, "coax_link"), child_frame_id="coax_optical_frame",
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                rotation=T["geometry_msgs/msg/Quaternion"](x=-0.5, y=0.5, z=-0.5, w=0.5)))])),
    ("compressed_image", "sensor_msgs/msg/CompressedImage", T["sensor_msgs/msg/CompressedImage"](
        header=header(27, 28, "coax_optical_frame"), format="png", data=u8([137, 80, 78, 71]))),
    ("subrange_schedule", "coax_msgs/msg/SubrangeSchedule", T["coax_msgs/msg/SubrangeSchedule"](
        header=header(23, 24, ""), subranges=u8([0, 2, 0, 1]),
        occupancy=np.array([0.5, 0.0, 0.25], dtype=np.float32),
        signal_without_depth=np.array([], dtype=np.float32), reason="coverage")),
]

hash_types = [
    "builtin_interfaces/msg/Time", "std_msgs/msg/Header", "sensor_msgs/msg/Image",
    "sensor_msgs/msg/PointField", "sensor_msgs/msg/PointCloud2", "sensor_msgs/msg/RegionOfInterest",
    "sensor_msgs/msg/CameraInfo", "diagnostic_msgs/msg/KeyValue", "diagnostic_msgs/msg/DiagnosticStatus",
    "diagnostic_msgs/msg/DiagnosticArray", "sensor_msgs/msg/CompressedImage", "geometry_msgs/msg/Vector3",
    "geometry_msgs/msg/Quaternion", "geometry_msgs/msg/Transform", "geometry_msgs/msg/TransformStamped",
    "tf2_msgs/msg/TFMessage",
] + sorted(coax_types)

out = {
    "generator": "rosbags serialize_cdr (little endian), typestore ROS2_JAZZY",
    "vectors": [
        {"name": name, "type": typ, "hex": bytes(ts.serialize_cdr(msg, typ)).hex()}
        for name, typ, msg in cases
    ],
    "hashes": {t: ts.hash_rihs01(t) for t in hash_types},
}
text = json.dumps(out, indent=1, sort_keys=True) + "\n"
if len(sys.argv) > 1:
    Path(sys.argv[1]).write_text(text)
else:
    sys.stdout.write(text)
