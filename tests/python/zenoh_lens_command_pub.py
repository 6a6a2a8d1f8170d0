#!/usr/bin/env python3
"""Independent client for the Coax wire format, command direction: publish a
coax_msgs/msg/LensCommand serialized by rosbags, rmw_zenoh style, to a Coax node.

Run by nodes/wire/tests/python_interop.rs. The type is registered from the interface package's
.msg file (--msg-file) with rosbags' get_types_from_msg, and its RIHS01 hash, computed by rosbags,
must equal the hash at the end of --key (the Rust side computes its own). Each sample carries the
33-byte attachment: i64 LE sequence from 1, i64 LE source timestamp, 0x10, 16-byte GID (--gid-hex).
Publishes --count samples once the Coax subscriber is matched, then prints one JSON line.
"""

import argparse
import json
import struct
import sys
import time
from pathlib import Path

import zenoh
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

TYPE = "coax_msgs/msg/LensCommand"


def session_config(connect: str) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("connect/endpoints", json.dumps([connect]))
    return conf


def attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    assert len(gid) == 16
    return struct.pack("<qq", seq, stamp_ns) + bytes([len(gid)]) + gid


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", required=True, help="zenoh endpoint of the Coax node")
    ap.add_argument("--key", required=True, help="rmw_zenoh data key of the topic")
    ap.add_argument("--msg-file", required=True, type=Path, help="LensCommand.msg")
    ap.add_argument("--gid-hex", required=True)
    ap.add_argument("--frame-id", required=True)
    ap.add_argument("--stamp-ns", required=True, type=int, help="header stamp and base source timestamp")
    ap.add_argument("--action", required=True, type=int)
    ap.add_argument("--subrange", required=True, type=int)
    ap.add_argument("--power-dpt", required=True, type=float)
    ap.add_argument("--count", type=int, default=3)
    ap.add_argument("--timeout", type=float, default=20.0)
    args = ap.parse_args()

    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg(args.msg_file.read_text(), TYPE))
    rihs01 = ts.hash_rihs01(TYPE)
    key_hash = args.key.rsplit("/", 1)[-1]
    if rihs01 != key_hash:
        print(f"FAIL: rosbags RIHS01 {rihs01} != hash in key {key_hash}", file=sys.stderr)
        return 1
    T = ts.types
    gid = bytes.fromhex(args.gid_hex)

    with zenoh.open(session_config(args.connect)) as session:
        pub = session.declare_publisher(args.key)
        deadline = time.monotonic() + args.timeout
        while not pub.matching_status:
            if time.monotonic() > deadline:
                print(f"FAIL: no subscriber matched {args.key} within {args.timeout} s", file=sys.stderr)
                return 1
            time.sleep(0.01)
        sent = []
        for seq in range(1, args.count + 1):
            stamp_ns = args.stamp_ns + seq
            msg = T[TYPE](
                header=T["std_msgs/msg/Header"](
                    stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000),
                    frame_id=args.frame_id,
                ),
                action=args.action,
                subrange=args.subrange,
                power_dpt=args.power_dpt * seq,
            )
            cdr = bytes(ts.serialize_cdr(msg, TYPE))
            pub.put(cdr, attachment=attachment(seq, stamp_ns, gid))
            sent.append({"seq": seq, "cdr_hex": cdr.hex()})
            time.sleep(0.02)
        # give the last sample time to leave before the session closes
        time.sleep(0.3)
    print(json.dumps({"rihs01": rihs01, "sent": sent}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
