"""Load the Coax viewer page in a real browser (headless Chromium, WebGL on SwiftShader), driven
over the DevTools protocol with the `websockets` package, and report what it shows.

- waits until the page has drawn clouds, depth, σ, RGB and diagnostics, then checks that the
  counts keep growing (the data shown updates);
- reads the depth view's pixels on a grid and turns each colour back into metres with
  matplotlib's copy of the Turbo table (the colour map's definition, not the page's code), over the range
  the page says its colour bar spans; grey is "no depth";
- counts the 3D view's drawn pixels (gl.readPixels) and those of a real screenshot.

Prints one JSON line (the caller compares the depth samples with the simulator's truth).
"""

import argparse
import asyncio
import base64
import io
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request

import numpy as np
from matplotlib import colormaps
from PIL import Image
from websockets.asyncio.client import connect

TURBO = (np.array([colormaps["turbo"](i / 255)[:3] for i in range(256)]) * 255).astype(np.float64)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Cdp:
    def __init__(self, ws):
        self.ws, self.next_id = ws, 0

    async def call(self, method, **params):
        self.next_id += 1
        my = self.next_id
        await self.ws.send(json.dumps({"id": my, "method": method, "params": params}))
        while True:
            m = json.loads(await self.ws.recv())
            if m.get("id") == my:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m["result"]

    async def eval(self, expr):
        r = await self.call("Runtime.evaluate", expression=expr, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"page exception: {r['exceptionDetails']}")
        return r["result"].get("value")


STATE_JS = "JSON.stringify({frames: coaxViewer.frames, connected: coaxViewer.connected, " \
           "points: coaxViewer.lastPoints, errors: coaxViewer.errors, range: coaxViewer.depthRangeM, " \
           "invalid: coaxViewer.invalidColor, nodes: [...coaxViewer.nodes.keys()]})"

SAMPLE_JS = """(() => {
  const c = document.getElementById('depth');
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  const out = [];
  for (let v = STEP / 2; v < c.height; v += STEP)
    for (let u = STEP / 2; u < c.width; u += STEP) {
      const o = (v * c.width + u) * 4;
      out.push([u, v, d[o], d[o + 1], d[o + 2]]);
    }
  return JSON.stringify({width: c.width, height: c.height, samples: out});
})()"""

GL_JS = """(() => {
  const c = document.getElementById('cloud');
  const gl = c.getContext('webgl');
  const px = new Uint8Array(c.width * c.height * 4);
  gl.readPixels(0, 0, c.width, c.height, gl.RGBA, gl.UNSIGNED_BYTE, px);
  let drawn = 0;
  for (let i = 0; i < px.length; i += 4) if (Math.abs(px[i] - 11) + Math.abs(px[i+1] - 12) + Math.abs(px[i+2] - 14) > 24) drawn++;
  const r = c.getBoundingClientRect();
  return JSON.stringify({drawn_fraction: drawn / (c.width * c.height), rect: [r.x, r.y, r.width, r.height], dpr: devicePixelRatio});
})()"""


def colour_to_depth(rgb, lo, hi, invalid):
    rgb = np.asarray(rgb, dtype=np.float64)
    if np.abs(rgb - np.asarray(invalid)).sum() < 6:
        return "invalid"
    dist = np.abs(TURBO - rgb).sum(axis=1)
    i = int(np.argmin(dist))
    if dist[i] > 30:
        return None  # not a colour of the map: neither depth nor "no depth"
    return lo + (hi - lo) * i / 255


async def drive(url, port, screenshot, timeout_s, step):
    # wait for DevTools, then attach to the page target
    deadline = time.monotonic() + 30
    while True:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=2) as r:
                targets = [t for t in json.load(r) if t.get("type") == "page"]
            if targets:
                break
        except OSError:
            pass
        if time.monotonic() > deadline:
            raise RuntimeError("Chromium's DevTools endpoint did not come up")
        await asyncio.sleep(0.3)
    async with connect(targets[0]["webSocketDebuggerUrl"], max_size=None) as ws:
        cdp = Cdp(ws)
        await cdp.call("Page.enable")
        await cdp.call("Page.navigate", url=url)
        deadline = time.monotonic() + timeout_s
        need = ("points", "depth", "sigma", "rgb", "diagnostics")
        state = None
        while True:
            try:
                state = json.loads(await cdp.eval(STATE_JS))
                if all(state["frames"][k] >= 1 for k in need):
                    break
            except RuntimeError:
                pass  # the page is still loading
            if time.monotonic() > deadline:
                return {"failed": f"the page did not show every view in {timeout_s} s", "state": state}
            await asyncio.sleep(0.5)
        first = state
        await asyncio.sleep(6)
        later = json.loads(await cdp.eval(STATE_JS))
        depth = json.loads(await cdp.eval(SAMPLE_JS.replace("STEP", str(step))))
        lo, hi = later["range"]
        samples = []
        for u, v, r, g, b in depth["samples"]:
            z = colour_to_depth((r, g, b), lo, hi, later["invalid"])
            samples.append([u, v, z])
        gl = json.loads(await cdp.eval(GL_JS))
        shot = await cdp.call("Page.captureScreenshot", format="png")
        png = base64.b64decode(shot["data"])
        with open(screenshot, "wb") as f:
            f.write(png)
        im = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int32)
        x, y, w, h = [int(round(t * gl["dpr"])) for t in gl["rect"]]
        crop = im[y:y + h, x:x + w]
        drawn = (np.abs(crop - np.array([11, 12, 14])).sum(axis=2) > 24).mean() if crop.size else 0.0
        return {
            "first": first, "later": later, "depth_view": {"width": depth["width"], "height": depth["height"]},
            "samples": samples, "gl_drawn_fraction": gl["drawn_fraction"],
            "screenshot_cloud_drawn_fraction": float(drawn), "screenshot": screenshot,
            "screenshot_size": [int(im.shape[1]), int(im.shape[0])],
        }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True, help="the viewer page, http://HOST:PORT/")
    ap.add_argument("--screenshot", required=True)
    ap.add_argument("--timeout", type=float, default=120.0)
    ap.add_argument("--step", type=int, default=32, help="depth samples every STEP pixels")
    a = ap.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if not chromium:
        print(json.dumps({"failed": "chromium not found (tests/run.sh installs Debian's chromium package)"}))
        return 1
    port = free_port()
    profile = tempfile.mkdtemp(prefix="coax-chromium-")
    proc = subprocess.Popen(
        [chromium, "--headless", "--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
         "--ignore-gpu-blocklist", f"--remote-debugging-port={port}", f"--user-data-dir={profile}",
         "--window-size=1400,1000", "--no-first-run", "--disable-background-timer-throttling",
         "--disable-renderer-backgrounding", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        report = asyncio.run(drive(a.url, port, a.screenshot, a.timeout, a.step))
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
        shutil.rmtree(profile, ignore_errors=True)
    print(json.dumps(report))
    return 1 if "failed" in report else 0


if __name__ == "__main__":
    sys.exit(main())
