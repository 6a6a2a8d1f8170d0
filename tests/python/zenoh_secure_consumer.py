#!/usr/bin/env python3
"""A consumer of a `coax launch --secure DIR`, as an independent client: plain eclipse-zenoh and
rosbags, no Coax code, the session config `DIR/zenoh/consumer.json5` written by `coax certs init`
(mutual TLS with the `consumer` certificate).

Run by tests/secure.rs. It subscribes to the clouds (/coax/points, allowed for `consumer`) and, at
the same time on a second session, to internal topics it may not read (the lens state, the raw
frames, and `<domain>/**` as a whole); once --clouds clouds have arrived it publishes --count LensCommand samples (set power,
--power-dpt), rmw_zenoh style, to --lens-key, which the access control must drop. Prints one JSON
line: clouds received (with the last one's size), samples received on the internal subscriptions,
commands sent, and whether its LensCommand publisher ever saw a matching subscriber.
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
ACTION_SET_POWER = 2


def attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    return struct.pack("<qq", seq, stamp_ns) + bytes([len(gid)]) + gid


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", required=True, type=Path, help="DIR/zenoh/consumer.json5")
    ap.add_argument("--connect", required=True, help="the launch's tls/ endpoint")
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--clouds", type=int, default=2)
    ap.add_argument("--lens-key", required=True, help="rmw_zenoh data key of /coax/lens/command")
    ap.add_argument("--msg-file", required=True, type=Path, help="LensCommand.msg")
    ap.add_argument("--power-dpt", required=True, type=float)
    ap.add_argument("--count", type=int, default=3)
    ap.add_argument("--timeout", type=float, default=90.0)
    a = ap.parse_args()

    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg(a.msg_file.read_text(), TYPE))
    rihs01 = ts.hash_rihs01(TYPE)
    if rihs01 != a.lens_key.rsplit("/", 1)[-1]:
        print(f"FAIL: rosbags RIHS01 {rihs01} is not the hash in {a.lens_key}", file=sys.stderr)
        return 1
    T = ts.types

    conf = zenoh.Config.from_file(str(a.config))
    conf.insert_json5("connect/endpoints", json.dumps([a.connect]))
    out = {"clouds": 0, "last_cloud_bytes": 0, "internal": {}, "sent": 0, "matched": False}
    # the internal subscriptions on a session of their own: a sample there can only have come
    # through the sensor's access control (the other session's clouds and commands are local to it)
    with zenoh.open(conf) as probe, zenoh.open(conf) as z:
        internal = {
            "lens_state": probe.declare_subscriber(f"{a.domain}/coax/lens/state/**"),
            "raw_frames": probe.declare_subscriber(f"{a.domain}/coax/camera/raw/**"),
            "everything": probe.declare_subscriber(f"{a.domain}/**"),
        }
        counts = {k: 0 for k in internal}
        clouds = z.declare_subscriber(f"{a.domain}/coax/points/*/*")
        deadline = time.monotonic() + a.timeout
        while out["clouds"] < a.clouds and time.monotonic() < deadline:
            s = clouds.try_recv()
            if s is not None:
                out["clouds"] += 1
                out["last_cloud_bytes"] = len(s.payload.to_bytes())
            for k, sub in internal.items():
                while sub.try_recv() is not None:
                    counts[k] += 1
            if s is None:
                time.sleep(0.01)

        pub = z.declare_publisher(a.lens_key)
        # the lens's subscriber is visible to consumers: wait for it, so the commands do go out
        match_deadline = time.monotonic() + 10.0
        while not pub.matching_status.matching and time.monotonic() < match_deadline:
            time.sleep(0.01)
        gid = bytes(range(16))
        for seq in range(1, a.count + 1):
            stamp_ns = time.time_ns()
            msg = T[TYPE](
                header=T["std_msgs/msg/Header"](
                    stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000),
                    frame_id="consumer",
                ),
                action=ACTION_SET_POWER,
                subrange=0,
                power_dpt=a.power_dpt,
            )
            pub.put(bytes(ts.serialize_cdr(msg, TYPE)), attachment=attachment(seq, stamp_ns, gid))
            out["sent"] += 1
            out["matched"] = out["matched"] or pub.matching_status.matching
            time.sleep(0.05)
        # the samples leave before the sessions close; the internal subscriptions stay counted
        time.sleep(0.5)
        for k, sub in internal.items():
            while sub.try_recv() is not None:
                counts[k] += 1
        out["internal"] = counts
    print(json.dumps(out), flush=True)
    return 0 if out["clouds"] >= a.clouds else 1


if __name__ == "__main__":
    sys.exit(main())
