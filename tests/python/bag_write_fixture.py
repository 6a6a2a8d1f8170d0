#!/usr/bin/env python3
"""Writes bags with independent writers, for Coax's reader to accept:

  OUT/python_mcap.mcap   the Python `mcap` Writer (ros2 profile, zstd chunks, ros2msg
                         schema from rosbags' generate_msgdef, offered_qos_profiles metadata,
                         no topic_type_hash), CDR payloads serialized by rosbags
  OUT/rosbags_bag/       a rosbag2 directory from rosbags' Writer with MCAP storage
                         (metadata.yaml + rosbags_bag.mcap, chunk compression '')
  OUT/manifest.json      what was written: per bag, per topic, the messages with log time,
                         sequence and SHA-256 of the payload, plus decoded field values

Usage: bag_write_fixture.py OUT_DIR [--count N]
"""
import argparse
import hashlib
import json
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
T0_NS = 1_700_000_000_000_000_000


def cloud(i):
    n = 4 + i
    xyz = np.arange(3 * n, dtype="<f4") + np.float32(i)
    return T["sensor_msgs/msg/PointCloud2"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1700000000 + i, nanosec=7 * i),
                                        frame_id=f"py_frame_{i}"),
        height=1, width=n,
        fields=[T["sensor_msgs/msg/PointField"](name=c, offset=4 * k, datatype=7, count=1) for k, c in enumerate("xyz")],
        is_bigendian=False, point_step=12, row_step=12 * n,
        data=np.frombuffer(xyz.tobytes(), np.uint8), is_dense=True)


def image(i):
    w, h = 5, 3
    data = (np.arange(w * h, dtype=np.uint8) * (i + 3)).astype(np.uint8)
    return T["sensor_msgs/msg/Image"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1700000000, nanosec=i), frame_id="cam"),
        height=h, width=w, encoding="mono8", is_bigendian=0, step=w, data=data)


TOPICS = [("/py/points", "sensor_msgs/msg/PointCloud2", cloud), ("/py/image", "sensor_msgs/msg/Image", image)]


def messages(count):
    """(topic, type, seq, log_time_ns, cdr bytes, fields) in log-time order."""
    out = []
    for i in range(count):
        for k, (topic, typ, make) in enumerate(TOPICS):
            m = make(i)
            cdr = bytes(TS.serialize_cdr(m, typ))
            out.append((topic, typ, i + 1, T0_NS + i * 50_000_000 + k * 1000, cdr,
                        {"header.frame_id": m.header.frame_id, "width": int(m.width)}))
    return out


def record(manifest_bag, topic, typ, seq, t, cdr, fields):
    t_ = manifest_bag["topics"].setdefault(topic, {"type": typ, "messages": []})
    t_["messages"].append({"sequence": seq, "log_time_ns": t, "sha256": hashlib.sha256(cdr).hexdigest(), **fields})


def write_python_mcap(path, msgs):
    from mcap.writer import CompressionType, Writer

    qos = ("- history: keep_last\n  depth: 10\n  reliability: reliable\n  durability: volatile\n"
           "  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n"
           "    nsec: 854775807\n  liveliness: automatic\n  liveliness_lease_duration:\n"
           "    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false")
    bag = {"file": path.name, "topics": {}}
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, chunk_size=4096)
        w.start(profile="ros2", library="python-mcap-fixture")
        ch = {}
        for topic, typ, _ in TOPICS:
            text, _digest = TS.generate_msgdef(typ, ros_version=2)
            sid = w.register_schema(typ, "ros2msg", text.encode())
            ch[topic] = w.register_channel(topic, "cdr", sid, {"offered_qos_profiles": qos})
        for topic, typ, seq, t, cdr, fields in msgs:
            w.add_message(ch[topic], log_time=t, data=cdr, publish_time=t, sequence=seq)
            record(bag, topic, typ, seq, t, cdr, fields)
        w.finish()
    return bag


def write_rosbags(dirpath, msgs):
    from rosbags.rosbag2 import StoragePlugin, Writer

    bag = {"file": f"{dirpath.name}/{dirpath.name}.mcap", "topics": {}}
    with Writer(dirpath, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {topic: w.add_connection(topic, typ, typestore=TS) for topic, typ, _ in TOPICS}
        for topic, typ, seq, t, cdr, fields in msgs:
            w.write(conns[topic], t, cdr)
            # rosbags does not store sequence numbers (writes 0).
            record(bag, topic, typ, 0, t, cdr, fields)
    return bag


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out_dir")
    ap.add_argument("--count", type=int, default=6)
    a = ap.parse_args()
    out = Path(a.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    msgs = messages(a.count)
    manifest = {"python_mcap": write_python_mcap(out / "python_mcap.mcap", msgs)}
    rb = out / "rosbags_bag"
    if rb.exists():
        for p in rb.iterdir():
            p.unlink()
        rb.rmdir()
    manifest["rosbags"] = write_rosbags(rb, msgs)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1))
    print(f"wrote {out}/python_mcap.mcap and {rb} ({len(msgs)} messages each)")


if __name__ == "__main__":
    main()
