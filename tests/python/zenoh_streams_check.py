#!/usr/bin/env python3
"""A consumer on a thin link, against a running launch: subscribes (eclipse-zenoh, no Coax code)
to the compressed and decimated streams and to the uncompressed products, decodes the streams
with independent decoders (rosbags for CDR, Pillow for PNG/JPEG) and compares each with the
uncompressed product of the same header stamp:
  /coax/depth/image/compressedDepth and /coax/depth/image/compressed == round(/coax/depth/image
  in mm) (floor(d*1000 + 0.5) in float64, 0 where NaN or out of 1..65535),
  /coax/points/decimated == /coax/points[::s, ::s] (s from its size),
  /coax/camera/color/image_raw/compressed within 25 dB PSNR of /coax/camera/color/image_raw.
Usage: zenoh_streams_check.py --connect tcp/127.0.0.1:PORT [--timeout S]
Exit 0 and "all checks passed" when every pair matched.
"""
import argparse, io, struct, sys, threading, time
import numpy as np
import zenoh
from PIL import Image as P
from rosbags.typesys import Stores, get_typestore

ts = get_typestore(Stores.ROS2_JAZZY)
T = {
    "depth": ("coax/depth/image", "sensor_msgs/msg/Image"),
    "cdepth": ("coax/depth/image/compressedDepth", "sensor_msgs/msg/CompressedImage"),
    "dpng": ("coax/depth/image/compressed", "sensor_msgs/msg/CompressedImage"),
    "points": ("coax/points", "sensor_msgs/msg/PointCloud2"),
    "dec": ("coax/points/decimated", "sensor_msgs/msg/PointCloud2"),
    "color": ("coax/camera/color/image_raw", "sensor_msgs/msg/Image"),
    "jpeg": ("coax/camera/color/image_raw/compressed", "sensor_msgs/msg/CompressedImage"),
}


def stamp(m):
    return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--timeout", type=float, default=120)
    a = ap.parse_args()
    lock = threading.Lock()
    got = {k: {} for k in T}

    def handler(k):
        def h(s):
            m = ts.deserialize_cdr(s.payload.to_bytes(), T[k][1])
            with lock:
                got[k][stamp(m)] = m
        return h

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", f'["{a.connect}"]')
    pairs = [("depth", "cdepth"), ("depth", "dpng"), ("points", "dec"), ("color", "jpeg")]
    matched = {}
    with zenoh.open(conf) as s:
        subs = [s.declare_subscriber(f"0/{T[k][0]}/*/*", handler(k)) for k in T]
        t0 = time.time()
        while time.time() - t0 < a.timeout and len(matched) < len(pairs):
            time.sleep(0.5)
            with lock:
                for raw, enc in pairs:
                    common = sorted(set(got[raw]) & set(got[enc]))
                    if common and (raw, enc) not in matched:
                        matched[(raw, enc)] = (got[raw][common[-1]], got[enc][common[-1]])
        del subs
    failures = []
    for (raw, enc) in pairs:
        if (raw, enc) not in matched:
            failures.append(f"no {T[enc][0]} with the stamp of a {T[raw][0]} within {a.timeout} s "
                            f"({len(got[raw])} / {len(got[enc])} received)")
    for (raw, enc), (r, e) in matched.items():
        if raw == "depth":
            z = np.frombuffer(bytes(r.data), "<f4").reshape(r.height, r.width).astype(np.float64)
            with np.errstate(invalid="ignore"):
                mm = np.floor(z * 1000.0 + 0.5)
                want = np.where(np.isfinite(mm) & (mm >= 1) & (mm <= 65535), mm, 0).astype(np.uint16)
            body = bytes(e.data)
            if enc == "cdepth":
                if e.format != "16UC1; compressedDepth png" or struct.unpack("<iff", body[:12]) != (0, 0.0, 0.0):
                    failures.append(f"compressedDepth format {e.format!r} / header {body[:12].hex()}")
                body = body[12:]
            elif e.format != "16UC1; png compressed":
                failures.append(f"depth png format {e.format!r}")
            dec = np.array(P.open(io.BytesIO(body))).astype(np.uint16)
            valid = want[want > 0]
            if dec.shape != want.shape or not np.array_equal(dec, want):
                failures.append(f"{T[enc][0]}: differs from the depth image in mm")
            elif valid.size == 0 or not (300 <= np.median(valid) <= 2500):
                failures.append(f"{T[enc][0]}: implausible depth (median {np.median(valid) if valid.size else None} mm)")
            else:
                print(f"{T[enc][0]}: {len(e.data)} bytes vs {len(r.data)}: equal to the depth image in mm; "
                      f"{valid.size} valid pixels, median {np.median(valid):.0f} mm")
        elif raw == "points":
            full = np.frombuffer(bytes(r.data), np.uint8).reshape(r.height, r.width, 16)
            stride = -(-r.width // e.width) if e.width else 0
            d = np.frombuffer(bytes(e.data), np.uint8).reshape(e.height, e.width, 16)
            if [f.name for f in e.fields] != ["x", "y", "z", "rgb"] or stride < 1 \
                    or not np.array_equal(d, full[::stride, ::stride]):
                failures.append(f"decimated cloud {e.width}x{e.height} is not the full cloud every {stride}th point")
            else:
                print(f"/coax/points/decimated: {e.width}x{e.height} ({len(e.data)} bytes vs {len(r.data)}) "
                      f"= /coax/points every {stride}th point")
        else:
            rgb = np.frombuffer(bytes(r.data), np.uint8).reshape(r.height, r.width, 3).astype(np.float64)
            img = P.open(io.BytesIO(bytes(e.data)))
            dec = np.array(img.convert("RGB")).astype(np.float64)
            psnr = 10 * np.log10(255.0**2 / max(np.mean((dec - rgb) ** 2), 1e-12)) if dec.shape == rgb.shape else 0
            if img.format != "JPEG" or e.format != "rgb8; jpeg compressed bgr8" or psnr < 25:
                failures.append(f"jpeg: {img.format} {e.format!r} PSNR {psnr:.1f} dB")
            else:
                print(f"/coax/camera/color/image_raw/compressed: {len(e.data)} bytes vs {len(r.data)}, PSNR {psnr:.1f} dB")
    for f in failures:
        print("FAIL:", f, file=sys.stderr)
    if failures:
        sys.exit(1)
    print("all checks passed")


if __name__ == "__main__":
    main()
