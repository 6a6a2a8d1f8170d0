#!/usr/bin/env python3
"""Independent check of a bag written by Coax: reads it with the Python `mcap` reader
(validate_crcs=True, mcap_ros2 DecoderFactory decoding from the schemas in the file) and with
`rosbags` AnyReader, and compares both against an expectation.

Usage:
    bag_read_check.py BAG.mcap --expect EXPECT.json [--msg-dir msgs/ros2/coax_msgs/msg]
    bag_read_check.py BAG.mcap --topic /coax/points:sensor_msgs/msg/PointCloud2:11

EXPECT.json:
    {"profile": "ros2",
     "topics": {"/coax/points": {"type": "sensor_msgs/msg/PointCloud2", "count": 11,
                                 "type_hash": "RIHS01_...",            # optional
                                 "messages": [{"header.frame_id": "x", # optional, in order
                                               "data": {"sha256": "..."}}]}}}
A field value {"sha256": hex} compares the SHA-256 of a byte/uint8[] field; other values
compare with ==, floats with a 1e-9 relative tolerance. Keys starting with "@" check the MCAP
Message record instead of the decoded message (mcap reader only): "@sequence",
"@publish_time" (ns), "@payload_sha256" (the raw CDR bytes). The mcap reader also checks that
log times never decrease in file order of iteration (log-time order). Exit status 0 = all checks passed;
every failure is printed.
"""
import argparse
import hashlib
import json
import math
import sys
from pathlib import Path

failures = []


def fail(msg):
    failures.append(msg)
    print("FAIL:", msg, file=sys.stderr)


def get_path(obj, dotted):
    for part in dotted.split("."):
        if part.isdigit():
            obj = obj[int(part)]
        else:
            obj = getattr(obj, part)
    return obj


def as_bytes(v):
    if hasattr(v, "tobytes"):
        return v.tobytes()
    if isinstance(v, (bytes, bytearray)):
        return bytes(v)
    return bytes(list(v))


def check_record(topic, idx, message, fields):
    record = {"@sequence": message.sequence, "@publish_time": message.publish_time,
              "@payload_sha256": hashlib.sha256(message.data).hexdigest()}
    for key, want in fields.items():
        if key.startswith("@"):
            if key not in record:
                fail(f"mcap {topic}[{idx}]: unknown record check {key}")
            elif record[key] != want:
                fail(f"mcap {topic}[{idx}] {key} = {record[key]!r} != {want!r}")


def check_fields(reader_name, topic, idx, msg, fields):
    for path, want in fields.items():
        if path.startswith("@"):
            continue
        try:
            got = get_path(msg, path)
        except (AttributeError, IndexError, KeyError) as e:
            fail(f"{reader_name} {topic}[{idx}] has no field {path}: {e}")
            continue
        if isinstance(want, dict) and "sha256" in want:
            h = hashlib.sha256(as_bytes(got)).hexdigest()
            if h != want["sha256"]:
                fail(f"{reader_name} {topic}[{idx}].{path} sha256 {h} != {want['sha256']}")
        elif isinstance(want, float):
            if not math.isclose(float(got), want, rel_tol=1e-9, abs_tol=1e-12):
                fail(f"{reader_name} {topic}[{idx}].{path} = {got} != {want}")
        elif got != want:
            fail(f"{reader_name} {topic}[{idx}].{path} = {got!r} != {want!r}")


def check_mcap(bag, expect):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(bag, "rb") as f:
        r = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        header = r.get_header()
        if header.profile != expect.get("profile", "ros2"):
            fail(f"mcap: header profile {header.profile!r}")
        summary = r.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        for topic, t in expect["topics"].items():
            ch = channels.get(topic)
            if ch is None:
                fail(f"mcap: topic {topic} missing; have {sorted(channels)}")
                continue
            schema = summary.schemas[ch.schema_id]
            if schema.name != t["type"] or schema.encoding != "ros2msg":
                fail(f"mcap: {topic} schema {schema.name}/{schema.encoding}")
            if ch.message_encoding != "cdr":
                fail(f"mcap: {topic} message_encoding {ch.message_encoding}")
            if "offered_qos_profiles" not in ch.metadata:
                fail(f"mcap: {topic} lacks offered_qos_profiles metadata")
            if "type_hash" in t and ch.metadata.get("topic_type_hash") != t["type_hash"]:
                fail(f"mcap: {topic} topic_type_hash {ch.metadata.get('topic_type_hash')}")
        seen = {}
        last_log_time = -1
        for schema, channel, message, ros_msg in r.iter_decoded_messages():
            topic = channel.topic
            if message.log_time < last_log_time:
                fail(f"mcap: log_time {message.log_time} on {topic} after {last_log_time}")
            last_log_time = message.log_time
            idx = seen.get(topic, 0)
            seen[topic] = idx + 1
            t = expect["topics"].get(topic)
            if t is None:
                continue
            msgs = t.get("messages", [])
            if idx < len(msgs):
                check_fields("mcap", topic, idx, ros_msg, msgs[idx])
                check_record(topic, idx, message, msgs[idx])
        for topic, t in expect["topics"].items():
            if seen.get(topic, 0) != t["count"]:
                fail(f"mcap: {topic} has {seen.get(topic, 0)} messages, expected {t['count']}")
        stats = summary.statistics
        total = sum(t["count"] for t in expect["topics"].values())
        if "total" in expect and stats.message_count != expect["total"]:
            fail(f"mcap: statistics message_count {stats.message_count} != {expect['total']}")
        print(f"mcap: profile={header.profile} library={header.library!r} "
              f"messages={stats.message_count} (expected topics total {total}) chunks={stats.chunk_count}")


def check_rosbags(bag, expect, msg_dir):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    if msg_dir:
        add = {}
        for p in sorted(Path(msg_dir).glob("*.msg")):
            add.update(get_types_from_msg(p.read_text(), f"coax_msgs/msg/{p.stem}"))
        ts.register(add)
    seen = {}
    with AnyReader([Path(bag)], default_typestore=ts) as ar:
        types = {c.topic: c.msgtype for c in ar.connections}
        for topic, t in expect["topics"].items():
            if types.get(topic) != t["type"]:
                fail(f"rosbags: {topic} type {types.get(topic)} != {t['type']}")
        for conn, _t_ns, raw in ar.messages():
            topic = conn.topic
            idx = seen.get(topic, 0)
            seen[topic] = idx + 1
            t = expect["topics"].get(topic)
            if t is None:
                continue
            msg = ar.deserialize(raw, conn.msgtype)
            msgs = t.get("messages", [])
            if idx < len(msgs):
                check_fields("rosbags", topic, idx, msg, msgs[idx])
    for topic, t in expect["topics"].items():
        if seen.get(topic, 0) != t["count"]:
            fail(f"rosbags: {topic} has {seen.get(topic, 0)} messages, expected {t['count']}")
    print(f"rosbags: read {sum(seen.values())} messages on {len(seen)} topics")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bag")
    ap.add_argument("--expect", help="JSON expectation file")
    ap.add_argument("--topic", action="append", default=[], help="TOPIC:TYPE:COUNT (repeatable)")
    ap.add_argument("--msg-dir", help="directory of coax_msgs .msg files for rosbags")
    a = ap.parse_args()
    expect = {"profile": "ros2", "topics": {}}
    if a.expect:
        expect = json.loads(Path(a.expect).read_text())
    for spec in a.topic:
        topic, typ, count = spec.rsplit(":", 2)
        expect["topics"][topic] = {"type": typ, "count": int(count)}
    if not expect["topics"]:
        ap.error("no expectations given (--expect or --topic)")
    for name, fn in (("mcap", lambda: check_mcap(a.bag, expect)),
                     ("rosbags", lambda: check_rosbags(a.bag, expect, a.msg_dir))):
        try:
            fn()
        except Exception as e:  # a reader rejecting the file is a check failure, not a crash
            fail(f"{name} reader raised {type(e).__name__}: {e}")
    if failures:
        print(f"{len(failures)} check(s) failed", file=sys.stderr)
        sys.exit(1)
    print("all checks passed")


if __name__ == "__main__":
    main()
