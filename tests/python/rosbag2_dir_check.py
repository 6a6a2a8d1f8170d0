#!/usr/bin/env python3
"""Independent check of a rosbag2 directory written by `coax bag record --rosbag2`.

1. metadata.yaml, parsed with a YAML library (ruamel, which rosbags installs): the fields
   `ros2 bag info` reads (version 9, storage_identifier mcap, duration, starting_time,
   message_count, topics_with_message_count with offered_qos_profiles and
   type_description_hash, relative_file_paths, files, custom_data, ros_distro).
2. rosbags' rosbag2 directory Reader (`rosbags.rosbag2.Reader(DIR)`) opens it; every message is
   deserialized with the Jazzy type store and checked against the expectation; the counts,
   start time and duration in the metadata equal what the messages say.
3. The .mcap against the MCAP ros2 profile, the way Foxglove reads it: header profile `ros2`,
   every schema `ros2msg` named like the type, every channel `cdr` with offered_qos_profiles
   (parseable YAML) and topic_type_hash, the `rosbag2` Metadata record whose
   serialized_metadata equals the directory's metadata; mcap_ros2's decoder decodes every
   message from the schemas in the file.

Usage: rosbag2_dir_check.py DIR --expect EXPECT.json
EXPECT.json: {"topics": {"/coax/points": {"type": "sensor_msgs/msg/PointCloud2",
              "type_hash": "RIHS01_...", "min_count": 1, "fields": {"width": 4}}}}
"fields" are compared on every message of the topic (dotted paths, == ).
Exit status 0 = all checks passed; every failure is printed.
"""
import argparse
import io
import json
import sys
from pathlib import Path

from ruamel.yaml import YAML
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

failures = []


def fail(msg):
    failures.append(msg)
    print("FAIL:", msg, file=sys.stderr)


def get_path(obj, dotted):
    for part in dotted.split("."):
        obj = obj[int(part)] if part.isdigit() else getattr(obj, part)
    return obj


QOS_KEYS = {"history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
            "liveliness_lease_duration", "avoid_ros_namespace_conventions"}


def check_qos_list(where, profiles):
    if not isinstance(profiles, list) or not profiles:
        fail(f"{where}: offered_qos_profiles is {profiles!r}, expected a non-empty list")
        return
    for p in profiles:
        if set(p) != QOS_KEYS:
            fail(f"{where}: QoS keys {sorted(p)}")
        if p.get("history") not in ("keep_last", "keep_all") or p.get("reliability") not in (
                "reliable", "best_effort"):
            fail(f"{where}: QoS policies {p}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir", type=Path)
    ap.add_argument("--expect", type=Path, required=True)
    a = ap.parse_args()
    expect = json.loads(a.expect.read_text())["topics"]

    # 1. metadata.yaml as a YAML document
    meta_doc = YAML(typ="safe").load((a.dir / "metadata.yaml").read_text())
    info = meta_doc["rosbag2_bagfile_information"]
    if info["version"] != 9 or info["storage_identifier"] != "mcap":
        fail(f"version/storage {info['version']}/{info['storage_identifier']}")
    files = info["relative_file_paths"]
    if len(files) != 1 or not (a.dir / files[0]).is_file() or not files[0].endswith(".mcap"):
        fail(f"relative_file_paths {files}")
    if [f["path"] for f in info["files"]] != files:
        fail(f"files {info['files']}")
    f0 = info["files"][0]
    if (f0["message_count"], f0["starting_time"], f0["duration"]) != (
            info["message_count"], info["starting_time"], info["duration"]):
        fail(f"files[0] {f0} disagrees with the bag totals")
    meta_topics = {}
    for t in info["topics_with_message_count"]:
        tm = t["topic_metadata"]
        meta_topics[tm["name"]] = (tm, t["message_count"])
        if tm["serialization_format"] != "cdr":
            fail(f"{tm['name']}: serialization_format {tm['serialization_format']}")
        check_qos_list(f"metadata.yaml {tm['name']}", tm["offered_qos_profiles"])
    if sum(n for _, n in meta_topics.values()) != info["message_count"]:
        fail("topic counts do not add up to message_count")
    if not isinstance(info["custom_data"], dict) or not isinstance(info["ros_distro"], str):
        fail(f"custom_data/ros_distro {info['custom_data']!r}/{info['ros_distro']!r}")

    # 2. rosbags' directory reader
    ts = get_typestore(Stores.ROS2_JAZZY)
    seen = {}
    times = []
    with Reader(a.dir) as r:
        conns = {c.topic: c for c in r.connections}
        for topic, want in expect.items():
            c = conns.get(topic)
            if c is None:
                fail(f"rosbags: no connection {topic} (has {sorted(conns)})")
                continue
            if c.msgtype != want["type"] or c.digest != want["type_hash"]:
                fail(f"rosbags: {topic} is {c.msgtype} {c.digest}")
            if not c.ext.offered_qos_profiles:
                fail(f"rosbags: {topic} has no QoS")
        for conn, t_ns, raw in r.messages():
            times.append(t_ns)
            seen[conn.topic] = seen.get(conn.topic, 0) + 1
            if conn.topic not in expect:
                continue
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            for path, value in expect[conn.topic].get("fields", {}).items():
                got = get_path(msg, path)
                if got != value:
                    fail(f"rosbags: {conn.topic} {path} = {got!r}, expected {value!r}")
        if r.message_count != len(times):
            fail(f"rosbags: message_count {r.message_count} but {len(times)} messages read")
        if times and (r.start_time != min(times) or r.duration != max(times) - min(times) + 1):
            # rosbags' duration is end - start + 1 (its end time is exclusive)
            fail(f"rosbags: start {r.start_time} duration {r.duration}, messages span "
                 f"{min(times)}..{max(times)}")
    for topic, want in expect.items():
        if seen.get(topic, 0) < want.get("min_count", 1):
            fail(f"rosbags: {seen.get(topic, 0)} messages on {topic}")
    for name, (tm, n) in meta_topics.items():
        if seen.get(name, 0) != n:
            fail(f"metadata.yaml says {n} messages on {name}, the bag has {seen.get(name, 0)}")
    if times and info["starting_time"]["nanoseconds_since_epoch"] != min(times):
        fail("starting_time is not the first message's log time")
    if times and info["duration"]["nanoseconds"] != max(times) - min(times):
        fail("duration is not last − first log time")

    # 3. the MCAP file against the ros2 profile
    with open(a.dir / files[0], "rb") as f:
        rd = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        if rd.get_header().profile != "ros2":
            fail(f"mcap profile {rd.get_header().profile!r}")
        summary = rd.get_summary()
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            if schema.encoding != "ros2msg" or ch.message_encoding != "cdr":
                fail(f"mcap {ch.topic}: schema {schema.encoding}, message {ch.message_encoding}")
            if ch.topic in meta_topics and schema.name != meta_topics[ch.topic][0]["type"]:
                fail(f"mcap {ch.topic}: schema name {schema.name}")
            if not ch.metadata.get("topic_type_hash", "").startswith("RIHS01_"):
                fail(f"mcap {ch.topic}: topic_type_hash {ch.metadata.get('topic_type_hash')!r}")
            check_qos_list(f"mcap {ch.topic}",
                           YAML(typ="safe").load(ch.metadata.get("offered_qos_profiles", "")))
        records = [m for m in rd.iter_metadata() if m.name == "rosbag2"]
        if len(records) != 1:
            fail(f"{len(records)} rosbag2 Metadata records")
        else:
            inner = YAML(typ="safe").load(io.StringIO(records[0].metadata["serialized_metadata"]))
            if inner != info:
                fail("serialized_metadata differs from metadata.yaml")
        decoded = sum(1 for _ in rd.iter_decoded_messages())
        if decoded != len(times):
            fail(f"mcap_ros2 decoded {decoded} messages, rosbags read {len(times)}")

    print(f"rosbag2 dir: {len(times)} messages on {len(seen)} topics: "
          + ", ".join(f"{t}={n}" for t, n in sorted(seen.items())))
    if failures:
        print(f"{len(failures)} checks failed", file=sys.stderr)
        sys.exit(1)
    print("all checks passed")


if __name__ == "__main__":
    main()
