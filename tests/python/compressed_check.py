#!/usr/bin/env python3
"""Independent decoders for Coax's thin-link streams, compared with the uncompressed products.

Reads a directory written by msgs/compress/tests/python_decode.rs:
  depth.cdr                 sensor_msgs/Image 32FC1 (metres, NaN = none): the uncompressed product
  color.cdr                 sensor_msgs/Image rgb8
  compressed_depth_png.cdr  sensor_msgs/CompressedImage, "16UC1; compressedDepth png"
  compressed_depth_rvl.cdr  sensor_msgs/CompressedImage, "16UC1; compressedDepth rvl"
  depth_png.cdr             sensor_msgs/CompressedImage, "16UC1; png compressed"
  color_jpeg.cdr            sensor_msgs/CompressedImage, "rgb8; jpeg compressed bgr8"
CDR is decoded with rosbags, PNG and JPEG with Pillow, RVL with the decoder below, written from
the published algorithm (Wilson 2017, as compressed_depth_image_transport's RvlCodec lays it out:
32-bit little-endian words filled with 4-bit nibbles from the top, 3 value bits + a continuation
bit, least significant group first; runs of zeros / non-zeros, zig-zag deltas).

Expected depth in millimetres is computed here from the 32FC1 image: d * 1000 in float64 (exact
for a float32 d), rounded half away from zero, 0 where d is NaN, <= 0 or the result exceeds
65535. JPEG must be within 30 dB PSNR of the rgb8 image.
Exit status 0 = all checks passed.
"""
import io
import struct
import sys
from pathlib import Path

import numpy as np
from PIL import Image as PILImage
from rosbags.typesys import Stores, get_typestore

failures = []


def fail(msg):
    failures.append(msg)
    print("FAIL:", msg, file=sys.stderr)


def rvl_decode(buf, n):
    words = struct.unpack("<%dI" % (len(buf) // 4), buf[: len(buf) // 4 * 4])
    pos = 0
    word = 0
    left = 0

    def vle():
        nonlocal pos, word, left
        value = 0
        shift = 0
        while True:
            if left == 0:
                word = words[pos]
                pos += 1
                left = 8
            nib = (word >> 28) & 0xF
            word = (word << 4) & 0xFFFFFFFF
            left -= 1
            value |= (nib & 7) << shift
            shift += 3
            if not nib & 8:
                return value

    out = np.zeros(n, np.uint16)
    i = 0
    prev = 0
    while i < n:
        zeros = vle()
        i += zeros
        if i >= n:
            break
        nonzeros = vle()
        for _ in range(nonzeros):
            z = vle()
            delta = (z >> 1) ^ -(z & 1)
            prev = prev + delta
            out[i] = prev & 0xFFFF
            i += 1
    return out


def main():
    d = Path(sys.argv[1])
    ts = get_typestore(Stores.ROS2_JAZZY)

    def load(name, ty):
        return ts.deserialize_cdr((d / f"{name}.cdr").read_bytes(), ty)

    depth = load("depth", "sensor_msgs/msg/Image")
    h, w = depth.height, depth.width
    z = np.frombuffer(bytes(depth.data), "<f4").reshape(h, w)
    with np.errstate(invalid="ignore"):
        mm = np.floor(z.astype(np.float64) * 1000.0 + 0.5)
        ok = np.isfinite(mm) & (mm >= 1) & (mm <= 65535)
    want = np.where(ok, mm, 0).astype(np.uint16)
    print(f"depth {w}x{h}: {ok.sum()} pixels with depth, {want[ok].min()}..{want[ok].max()} mm")

    for name, codec in (("compressed_depth_png", "png"), ("compressed_depth_rvl", "rvl")):
        m = load(name, "sensor_msgs/msg/CompressedImage")
        if m.format != f"16UC1; compressedDepth {codec}":
            fail(f"{name}: format {m.format!r}")
        data = bytes(m.data)
        fmt, qa, qb = struct.unpack("<iff", data[:12])
        if (fmt, qa, qb) != (0, 0.0, 0.0):
            fail(f"{name}: ConfigHeader {(fmt, qa, qb)}")
        body = data[12:]
        if codec == "png":
            img = PILImage.open(io.BytesIO(body))
            got = np.array(img).astype(np.uint16)
            if img.mode not in ("I;16", "I;16B", "I"):
                fail(f"{name}: PNG mode {img.mode}")
        else:
            cols, rows = struct.unpack("<II", body[:8])
            if (cols, rows) != (w, h):
                fail(f"{name}: RVL size {cols}x{rows}")
            got = rvl_decode(body[8:], cols * rows).reshape(rows, cols)
        if got.shape != want.shape or not np.array_equal(got, want):
            bad = np.count_nonzero(got != want) if got.shape == want.shape else -1
            fail(f"{name}: {bad} pixels differ from round(depth mm)")
        print(f"{name}: {len(data)} bytes, decoded {got.shape[1]}x{got.shape[0]} equal to the 32FC1 image in mm")

    m = load("depth_png", "sensor_msgs/msg/CompressedImage")
    if m.format != "16UC1; png compressed":
        fail(f"depth_png: format {m.format!r}")
    got = np.array(PILImage.open(io.BytesIO(bytes(m.data)))).astype(np.uint16)
    if not np.array_equal(got, want):
        fail("depth_png: differs from round(depth mm)")
    print(f"depth_png: {len(m.data)} bytes, equal to the 32FC1 image in mm")

    color = load("color", "sensor_msgs/msg/Image")
    rgb = np.frombuffer(bytes(color.data), np.uint8).reshape(color.height, color.width, 3).astype(np.float64)
    m = load("color_jpeg", "sensor_msgs/msg/CompressedImage")
    if m.format != "rgb8; jpeg compressed bgr8":
        fail(f"color_jpeg: format {m.format!r}")
    jimg = PILImage.open(io.BytesIO(bytes(m.data)))
    if jimg.format != "JPEG":
        fail(f"color_jpeg: Pillow reads {jimg.format}")
    got = np.array(jimg.convert("RGB")).astype(np.float64)
    if got.shape != rgb.shape:
        fail(f"color_jpeg: shape {got.shape} vs {rgb.shape}")
    else:
        mse = np.mean((got - rgb) ** 2)
        psnr = 10 * np.log10(255.0 ** 2 / max(mse, 1e-12))
        if psnr < 30.0:
            fail(f"color_jpeg: PSNR {psnr:.1f} dB")
        print(f"color_jpeg: {len(m.data)} bytes, PSNR {psnr:.1f} dB against the rgb8 image")

    if failures:
        print(f"{len(failures)} checks failed", file=sys.stderr)
        sys.exit(1)
    print("all checks passed")


if __name__ == "__main__":
    main()
