"""An independent Foxglove WebSocket client (foxglove.websocket.v1, written from the protocol
spec with the `websockets` package; no Coax code) against a running launch's foxglove_bridge.

It decodes every payload with a typestore built from the schema text the bridge *advertised*
(as the Foxglove app does), so a schema that does not describe its payload fails here.

Prints one JSON line with what it saw; exit 0 and "all checks passed" when every check holds.
"""

import argparse
import asyncio
import hashlib
import json
import ssl
import struct
import sys
import time
import urllib.request

import numpy as np
from rosbags.typesys import Stores, get_typestore, get_types_from_msg
from websockets.asyncio.client import connect

SUBPROTOCOL = "foxglove.websocket.v1"


def typestore_from_schema(name: str, schema: str):
    """A typestore holding `name` and its dependencies, from ros2msg text with MSG: sections."""
    store = get_typestore(Stores.EMPTY)
    types = {}
    sections = schema.split("\n" + "=" * 80 + "\n")
    types.update(get_types_from_msg(sections[0], name))
    for sec in sections[1:]:
        head, _, body = sec.partition("\n")
        assert head.startswith("MSG: "), f"schema section header {head!r}"
        types.update(get_types_from_msg(body, head[5:].strip()))
    store.register(types)
    return store


def tls_context(url: str, fingerprint: str | None):
    """For wss://: trust on first use — the certificate must be the one whose SHA-256 the
    bridge logged (a self-signed one has no CA to check it against)."""
    if not url.startswith("wss://"):
        return None
    host, _, port = url[len("wss://"):].partition("/")[0].rpartition(":")
    pem = ssl.get_server_certificate((host, int(port)))
    got = hashlib.sha256(ssl.PEM_cert_to_DER_cert(pem)).hexdigest().upper()
    got = ":".join(got[i:i + 2] for i in range(0, len(got), 2))
    if got != fingerprint:
        raise AssertionError(f"server certificate SHA-256 {got} is not the logged {fingerprint}")
    ctx = ssl.create_default_context()
    ctx.check_hostname = False
    ctx.verify_mode = ssl.CERT_NONE
    return ctx


async def check(url: str, timeout_s: float, fingerprint: str | None = None) -> dict:
    report = {"checks": []}
    ctx = tls_context(url, fingerprint)
    if ctx is not None:
        report["checks"].append(["TLS certificate is the one the bridge logged", True])

    def ok(cond, what):
        report["checks"].append([what, bool(cond)])
        if not cond:
            raise AssertionError(what)

    def need(cond, what):
        # a condition checked in a loop: not listed in the report unless it fails
        if not cond:
            raise AssertionError(what)

    def valid_fraction(pc):
        z = np.frombuffer(pc.data, dtype="<f4").reshape(-1, pc.point_step // 4)[:, 2]
        return float(np.isfinite(z).mean()) if len(z) else 0.0

    # the page is served on the same port
    http_url = url.replace("wss://", "https://").replace("ws://", "http://")
    with urllib.request.urlopen(http_url + "/", timeout=10, context=ctx) as r:
        page = r.read().decode()
        ok(r.status == 200 and "Coax viewer" in page and "viewer.js" in page, "GET / serves the viewer page")
    with urllib.request.urlopen(http_url + "/viewer.js", timeout=10, context=ctx) as r:
        ok("foxglove.websocket.v1" in r.read().decode(), "GET /viewer.js serves the script")

    async with connect(url, subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=10, ssl=ctx) as ws:
        ok(ws.subprotocol == SUBPROTOCOL, "server selected foxglove.websocket.v1")
        first = json.loads(await asyncio.wait_for(ws.recv(), 10))
        ok(first.get("op") == "serverInfo" and isinstance(first.get("name"), str), "first message is serverInfo")
        ok("cdr" in first.get("supportedEncodings", []), "serverInfo lists cdr")
        channels = {}
        want = {
            "/coax/points": "sensor_msgs/msg/PointCloud2",
            "/coax/depth/image": "sensor_msgs/msg/Image",
            "/tf_static": "tf2_msgs/msg/TFMessage",
            "/coax/camera/color/camera_info": "sensor_msgs/msg/CameraInfo",
        }
        deadline = time.monotonic() + timeout_s
        while not all(t in {c["topic"] for c in channels.values()} for t in want):
            left = deadline - time.monotonic()
            need(left > 0, f"advertised {sorted(want)} in time (got {sorted(c['topic'] for c in channels.values())})")
            msg = json.loads(await asyncio.wait_for(ws.recv(), left))
            if msg["op"] == "advertise":
                for c in msg["channels"]:
                    channels[c["id"]] = c
        by_topic = {c["topic"]: c for c in channels.values()}
        for topic, ty in want.items():
            c = by_topic[topic]
            ok(c["encoding"] == "cdr" and c["schemaName"] == ty and c["schemaEncoding"] == "ros2msg",
               f"{topic} advertised as cdr {ty} with a ros2msg schema")

        # a request the server cannot honour gets a status error, and the session goes on
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 99, "channelId": 987654}]}))
        await ws.send(json.dumps({"op": "setParameters", "parameters": []}))
        subs = {}
        for i, topic in enumerate(want, start=1):
            subs[i] = by_topic[topic]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": c["id"]} for i, c in subs.items()]}))
        stores = {i: typestore_from_schema(c["schemaName"], c["schema"]) for i, c in subs.items()}
        statuses, got, clouds = [], {}, 0
        # the first clouds after a start hold only the sub-ranges visited since: take clouds
        # until one merges them all (most of the image has depth), as a robot would wait
        while len(got) < len(subs) or len(statuses) < 2 or valid_fraction(got["/coax/points"][1]) < 0.5:
            left = deadline - time.monotonic()
            need(left > 0, f"messages on every subscription in time (got {sorted(got)}, {clouds} clouds, "
                           f"status {statuses})")
            m = await asyncio.wait_for(ws.recv(), left)
            if isinstance(m, str):
                j = json.loads(m)
                if j["op"] == "status":
                    statuses.append(j)
                continue
            need(m[0] == 0x01, "binary server message is messageData (opcode 1)")
            sub_id, log_time = struct.unpack_from("<IQ", m, 1)
            need(sub_id in subs, f"messageData for a subscription we made ({sub_id})")
            c = subs[sub_id]
            msg = stores[sub_id].deserialize_cdr(bytes(m[13:]), c["schemaName"])
            if c["topic"] == "/coax/points":
                clouds += 1
                if "/coax/points" in got and valid_fraction(msg) <= valid_fraction(got["/coax/points"][1]):
                    continue
                got["/coax/points"] = (log_time, msg)
            else:
                got.setdefault(c["topic"], (log_time, msg))
        report["clouds_received"] = clouds
        ok(any(s["level"] == 2 and "987654" in s["message"] for s in statuses),
           "unknown channel answered with a status error naming it")
        ok(any(s["level"] == 2 and "setParameters" in s["message"] for s in statuses),
           "unsupported operation answered with a status error naming it")

        _, pc = got["/coax/points"]
        names = [f.name for f in pc.fields]
        ok(names[:3] == ["x", "y", "z"] and pc.point_step * pc.width == pc.row_step, "PointCloud2 layout")
        xyz = np.frombuffer(pc.data, dtype="<f4").reshape(-1, pc.point_step // 4)[:, :3]
        finite = xyz[np.isfinite(xyz[:, 2])]
        z = finite[:, 2]
        report["cloud"] = {
            "width": int(pc.width), "height": int(pc.height), "frame_id": pc.header.frame_id,
            "points_with_depth": int(len(z)),
            "z_q05": float(np.quantile(z, 0.05)) if len(z) else None,
            "z_q95": float(np.quantile(z, 0.95)) if len(z) else None,
        }
        ok(len(z) > 0.2 * pc.width * pc.height, "the cloud has depth on > 20 % of its points")
        _, img = got["/coax/depth/image"]
        ok(img.encoding == "32FC1" and img.step == img.width * 4 and len(img.data) == img.step * img.height,
           "depth Image layout")
        d = np.frombuffer(img.data, dtype="<f4")
        d = d[np.isfinite(d)]
        report["depth"] = {"width": int(img.width), "height": int(img.height),
                           "valid_fraction": float(len(d) / (img.width * img.height)),
                           "median_m": float(np.median(d)) if len(d) else None}
        _, tf = got["/tf_static"]
        ok(any(t.child_frame_id == pc.header.frame_id for t in tf.transforms),
           "/tf_static places the cloud's frame")
        _, info = got["/coax/camera/color/camera_info"]
        ok(info.width == img.width and info.height == img.height, "CameraInfo matches the depth image size")
        report["statuses"] = [s["message"] for s in statuses]
    return report


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True, help="ws://HOST:PORT")
    ap.add_argument("--timeout", type=float, default=120.0)
    ap.add_argument("--tls-fingerprint", help="wss://: the SHA-256 the bridge logged (AA:BB:…)")
    a = ap.parse_args()
    try:
        report = asyncio.run(check(a.url.rstrip("/"), a.timeout, a.tls_fingerprint))
    except AssertionError as e:
        print(json.dumps({"failed": str(e)}))
        return 1
    print(json.dumps(report))
    print("all checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
