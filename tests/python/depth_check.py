#!/usr/bin/env python3
"""Independent reader for `coax depth` / `coax run` output bags: decodes every message with
rosbags and prints a JSON summary (per-topic counts, depth statistics, cloud layout) for the
Rust test to assert on.

Usage: depth_check.py OUT.mcap
"""
import json
import math
import sys
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

path = Path(sys.argv[1])
ts = get_typestore(Stores.ROS2_JAZZY)
out = {"counts": {}, "depth": [], "sigma_positive": True, "cloud": None, "color": None}
with AnyReader([path], default_typestore=ts) as reader:
    for conn, _t, raw in reader.messages():
        msg = reader.deserialize(raw, conn.msgtype)
        out["counts"][conn.topic] = out["counts"].get(conn.topic, 0) + 1
        if conn.topic == "/coax/depth/image":
            assert msg.encoding == "32FC1", msg.encoding
            d = np.frombuffer(bytes(msg.data), dtype="<f4").reshape(msg.height, msg.width)
            finite = d[np.isfinite(d)]
            out["depth"].append({
                "width": int(msg.width), "height": int(msg.height), "frame_id": msg.header.frame_id,
                "valid_fraction": float(finite.size / d.size),
                "median_m": float(np.median(finite)) if finite.size else math.nan,
            })
        elif conn.topic == "/coax/depth/sigma":
            s = np.frombuffer(bytes(msg.data), dtype="<f4")
            fs = s[np.isfinite(s)]
            out["sigma_positive"] = out["sigma_positive"] and bool((fs > 0).all())
        elif conn.topic == "/coax/points":
            pts = np.frombuffer(bytes(msg.data), dtype="<f4").reshape(-1, 4)
            good = np.isfinite(pts[:, 2])
            out["cloud"] = {
                "width": int(msg.width), "height": int(msg.height), "is_dense": bool(msg.is_dense),
                "fields": [(f.name, int(f.offset), int(f.datatype)) for f in msg.fields],
                "point_step": int(msg.point_step), "valid": int(good.sum()),
                "median_z": float(np.median(pts[good, 2])) if good.any() else math.nan,
            }
        elif conn.topic == "/coax/camera/color/image_raw":
            out["color"] = {"encoding": msg.encoding, "width": int(msg.width), "height": int(msg.height)}
print(json.dumps(out))
