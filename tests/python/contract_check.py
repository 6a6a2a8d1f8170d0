#!/usr/bin/env python3
"""Independent reader for capture-contract-v1 bags (DESIGN.md section 5): decodes
/coax/calibration/target and /coax/camera/raw with `rosbags` (coax_msgs types registered from
the .msg files, not from the schemas Coax wrote into the bag) and prints a JSON summary:

    {"targets": [{"distance_m", "reflectance", "stamp_ns", "frame_id"}, ...],
     "raw_count": N,
     "raw_after_target": [frames logged after target i until target i+1, ...],
     "raw_before_first_target": N,
     "pattern_ids": [...], "subranges": [...], "sequences": [...], "stamps_ns": [...],
     "lens_settled": [...],
     "mosaics": [distinct values], "bit_depths": [...], "encodings": [...], "sizes": [[w, h], ...],
     "data_lengths": [distinct len(image.data)],
     "nir_mean_dn": [mean of the NIR samples (row 1, col 1 of each 2x2 cell) per frame]}

Usage: contract_check.py BAG.mcap --msg-dir msgs/ros2/coax_msgs/msg
Messages are visited in log-time order, which for these bags is stamp order.
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

TARGET = "/coax/calibration/target"
RAW = "/coax/camera/raw"


def stamp_ns(header):
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bag")
    ap.add_argument("--msg-dir", required=True, help="directory of coax_msgs .msg files")
    a = ap.parse_args()

    ts = get_typestore(Stores.ROS2_JAZZY)
    add = {}
    for p in sorted(Path(a.msg_dir).glob("*.msg")):
        add.update(get_types_from_msg(p.read_text(), f"coax_msgs/msg/{p.stem}"))
    ts.register(add)

    out = {"targets": [], "raw_count": 0, "raw_after_target": [], "raw_before_first_target": 0,
           "pattern_ids": [], "subranges": [], "sequences": [], "stamps_ns": [], "lens_settled": [],
           "nir_mean_dn": []}
    mosaics, bit_depths, encodings, sizes, lengths = set(), set(), set(), set(), set()
    with AnyReader([Path(a.bag)], default_typestore=ts) as ar:
        conns = [c for c in ar.connections if c.topic in (TARGET, RAW)]
        for conn, _t, raw in ar.messages(connections=conns):
            msg = ar.deserialize(raw, conn.msgtype)
            if conn.topic == TARGET:
                out["targets"].append({"distance_m": float(msg.distance_m),
                                       "reflectance": float(msg.reflectance),
                                       "stamp_ns": stamp_ns(msg.header),
                                       "frame_id": msg.header.frame_id})
                out["raw_after_target"].append(0)
                continue
            out["raw_count"] += 1
            if out["raw_after_target"]:
                out["raw_after_target"][-1] += 1
            else:
                out["raw_before_first_target"] += 1
            out["pattern_ids"].append(int(msg.pattern_id))
            out["subranges"].append(int(msg.subrange))
            out["sequences"].append(int(msg.sequence))
            out["stamps_ns"].append(stamp_ns(msg.header))
            out["lens_settled"].append(bool(msg.lens_settled))
            mosaics.add(msg.mosaic)
            bit_depths.add(int(msg.bit_depth))
            img = msg.image
            encodings.add(img.encoding)
            sizes.add((int(img.width), int(img.height)))
            lengths.add(len(img.data))
            samples = np.frombuffer(bytes(img.data), dtype="<u2").reshape(int(img.height), int(img.width))
            out["nir_mean_dn"].append(float(samples[1::2, 1::2].mean()))
    out["mosaics"] = sorted(mosaics)
    out["bit_depths"] = sorted(bit_depths)
    out["encodings"] = sorted(encodings)
    out["sizes"] = sorted([list(s) for s in sizes])
    out["data_lengths"] = sorted(lengths)
    json.dump(out, sys.stdout)
    print()


if __name__ == "__main__":
    main()
