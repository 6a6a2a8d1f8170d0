#!/usr/bin/env python3
"""Independent client for the Coax wire format: receive a PointCloud2 the way an AR headset app
would (plain eclipse-zenoh + rosbags, no ROS installation), and check it.

Run by nodes/wire/tests/python_interop.rs, which passes the expected content as JSON. Checks:
  - the sample arrives on the rmw_zenoh data key given by --key;
  - the payload decodes with rosbags (typestore ROS2_JAZZY) as sensor_msgs/msg/PointCloud2 and has
    the expected header, dims, fields, flags and point values (NaN where expected);
  - the attachment is the 33-byte rmw_zenoh format: i64 seq >= 1, i64 source timestamp, 0x10,
    the publisher GID;
  - liveliness().get("@ros2_lv/<domain>/**") lists the publisher's NN and MP tokens.
Prints READY once subscribed, then one JSON line with what it saw. Exit code 0 = all checks passed.
"""

import argparse
import json
import math
import struct
import sys
import time

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore

NUMPY_OF_DATATYPE = {1: "i1", 2: "u1", 3: "<i2", 4: "<u2", 5: "<i4", 6: "<u4", 7: "<f4", 8: "<f8"}


def session_config(connect: str) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("connect/endpoints", json.dumps([connect]))
    return conf


def wait_sample(sub, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sample = sub.try_recv()
        if sample is not None:
            return sample
        time.sleep(0.005)
    return None


def check_cloud(msg, expect, failures):
    def eq(name, got, want):
        if got != want:
            failures.append(f"{name}: got {got!r}, expected {want!r}")

    eq("header.frame_id", msg.header.frame_id, expect["frame_id"])
    eq("header.stamp.sec", msg.header.stamp.sec, expect["stamp_sec"])
    eq("header.stamp.nanosec", msg.header.stamp.nanosec, expect["stamp_nanosec"])
    for f in ("height", "width", "point_step", "row_step", "is_dense", "is_bigendian"):
        eq(f, getattr(msg, f), expect[f])
    fields = [{"name": f.name, "offset": f.offset, "datatype": f.datatype, "count": f.count} for f in msg.fields]
    eq("fields", fields, expect["fields"])
    if failures:
        return
    data = np.asarray(msg.data, dtype=np.uint8)
    eq("len(data)", data.size, msg.row_step * msg.height)
    if failures:
        return
    # the usual consumer idiom: a structured view over the point buffer, one row per cloud row
    dtype = np.dtype(
        {
            "names": [f.name for f in msg.fields],
            "formats": [NUMPY_OF_DATATYPE[f.datatype] for f in msg.fields],
            "offsets": [f.offset for f in msg.fields],
            "itemsize": msg.point_step,
        }
    )
    rows = [np.frombuffer(data[r * msg.row_step : r * msg.row_step + msg.width * msg.point_step].tobytes(), dtype) for r in range(msg.height)]
    nan_count = sum(int(np.isnan(row["x"]).sum()) for row in rows)
    eq("points with NaN x", nan_count, expect["nan_points"])
    for p in expect["points"]:
        pt = rows[p["row"]][p["col"]]
        where = f"point[{p['row']}][{p['col']}]"
        for axis in ("x", "y", "z"):
            got = float(pt[axis])
            want = p[axis]
            if want is None:
                if not math.isnan(got):
                    failures.append(f"{where}.{axis}: got {got}, expected NaN")
            elif got != want:
                failures.append(f"{where}.{axis}: got {got}, expected {want}")
        # PCL convention: rgb is a float32 field holding packed 0x00RRGGBB bits
        rgb_bits = int(np.asarray(pt["rgb"], dtype=np.float32).view(np.uint32))
        eq(f"{where}.rgb bits", rgb_bits, p["rgb_u32"])


def check_attachment(att, expect, failures):
    if att is None:
        failures.append("sample has no attachment")
        return {}
    if len(att) != 33:
        failures.append(f"attachment is {len(att)} bytes, expected 33")
        return {}
    seq, ts = struct.unpack_from("<qq", att, 0)
    gid = att[17:].hex()
    if seq < 1:
        failures.append(f"sequence number {seq} < 1")
    if att[16] != 0x10:
        failures.append(f"GID length byte {att[16]:#x}, expected 0x10")
    if ts != expect["source_timestamp_ns"]:
        failures.append(f"source timestamp {ts}, expected {expect['source_timestamp_ns']}")
    if gid != expect["gid_hex"]:
        failures.append(f"GID {gid}, expected {expect['gid_hex']}")
    return {"sequence_number": seq, "source_timestamp_ns": ts, "gid_hex": gid}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", required=True, help="zenoh endpoint of the Coax node")
    ap.add_argument("--key", required=True, help="rmw_zenoh data key of the topic")
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--expect", required=True, help="expected content, JSON")
    ap.add_argument("--timeout", type=float, default=20.0)
    args = ap.parse_args()
    expect = json.loads(args.expect)
    ts = get_typestore(Stores.ROS2_JAZZY)
    failures = []
    report = {}
    with zenoh.open(session_config(args.connect)) as session:
        sub = session.declare_subscriber(args.key)
        print("READY", flush=True)
        sample = wait_sample(sub, args.timeout)
        if sample is None:
            print(f"FAIL: no sample on {args.key} within {args.timeout} s", file=sys.stderr)
            return 1
        report["key"] = str(sample.key_expr)
        if report["key"] != args.key:
            failures.append(f"sample key {report['key']}, expected {args.key}")
        payload = sample.payload.to_bytes()
        report["payload_len"] = len(payload)
        try:
            msg = ts.deserialize_cdr(payload, "sensor_msgs/msg/PointCloud2")
        except Exception as e:  # any decoder complaint is a test failure, reported verbatim
            failures.append(f"rosbags could not decode the payload: {e!r}")
        else:
            check_cloud(msg, expect, failures)
        att = sample.attachment.to_bytes() if sample.attachment is not None else None
        report["attachment"] = check_attachment(att, expect, failures)
        tokens = []
        for reply in session.liveliness().get(f"@ros2_lv/{args.domain}/**", timeout=3.0):
            if reply.ok is not None:
                tokens.append(str(reply.ok.key_expr))
        report["tokens"] = sorted(tokens)
        for want in expect["tokens"]:
            if want not in tokens:
                failures.append(f"liveliness token missing: {want}")
    report["failures"] = failures
    print(json.dumps(report), flush=True)
    if failures:
        for f in failures:
            print(f"FAIL: {f}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
