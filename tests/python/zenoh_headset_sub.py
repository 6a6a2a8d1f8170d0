#!/usr/bin/env python3
"""An AR-headset consumer of a running `coax launch`: plain eclipse-zenoh + rosbags, no Coax
code. Connects to the launch's endpoint, receives /coax/points (sensor_msgs/PointCloud2) and
/coax/camera/color/image_raw (sensor_msgs/Image), decodes them with rosbags and prints one JSON
line: how many of each arrived, and for the last cloud its layout and the finite points'
z-quantiles in metres (the test compares them with the scene's geometry)."""

import argparse
import json
import sys
import time

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", required=True)
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--clouds", type=int, default=2, help="stop after this many clouds")
    ap.add_argument("--timeout", type=float, default=120.0)
    a = ap.parse_args()
    ts = get_typestore(Stores.ROS2_JAZZY)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([a.connect]))
    out = {"clouds": 0, "images": 0}
    with zenoh.open(conf) as z:
        # `<domain>/<topic>/<type>/<hash>`: exactly two chunks after the topic, so the topics
        # below it (/coax/points/decimated, .../image_raw/compressed) are not taken for it
        clouds = z.declare_subscriber(f"{a.domain}/coax/points/*/*")
        images = z.declare_subscriber(f"{a.domain}/coax/camera/color/image_raw/*/*")
        print("READY", flush=True)
        deadline = time.monotonic() + a.timeout
        while out["clouds"] < a.clouds and time.monotonic() < deadline:
            s = clouds.try_recv()
            if s is not None:
                msg = ts.deserialize_cdr(bytes(s.payload.to_bytes()), "sensor_msgs/msg/PointCloud2")
                pts = np.frombuffer(msg.data, dtype=np.float32).reshape(-1, msg.point_step // 4)
                z_m = pts[:, 2]
                z_m = z_m[np.isfinite(z_m)]
                out["clouds"] += 1
                out["cloud"] = {
                    "width": msg.width, "height": msg.height, "point_step": msg.point_step,
                    "frame_id": msg.header.frame_id, "fields": [f.name for f in msg.fields],
                    "finite_fraction": float(len(z_m)) / max(1, len(pts)),
                    "z_q05": float(np.quantile(z_m, 0.05)) if len(z_m) else None,
                    "z_q95": float(np.quantile(z_m, 0.95)) if len(z_m) else None,
                }
            s = images.try_recv()
            if s is not None:
                msg = ts.deserialize_cdr(bytes(s.payload.to_bytes()), "sensor_msgs/msg/Image")
                out["images"] += 1
                out["image"] = {"encoding": msg.encoding, "width": msg.width, "height": msg.height,
                                "mean": float(np.frombuffer(msg.data, dtype=np.uint8).mean())}
            time.sleep(0.005)
    print(json.dumps(out), flush=True)
    return 0 if out["clouds"] >= a.clouds else 1


if __name__ == "__main__":
    sys.exit(main())
