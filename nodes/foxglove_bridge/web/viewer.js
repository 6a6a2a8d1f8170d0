// The Coax viewer: a foxglove.websocket.v1 client, CDR decoders for the few ROS 2 types it
// shows, and a WebGL point renderer (with a WebXR "immersive-ar" session where available).
// Plain JavaScript, no dependencies: the bridge serves this file itself.
"use strict";

(() => {
  const params = new URLSearchParams(location.search);
  const rangeArg = (params.get("range") || "0.3,2.2").split(",").map(Number);
  const DEPTH_RANGE_M = rangeArg.length === 2 && rangeArg.every(Number.isFinite) && rangeArg[1] > rangeArg[0]
    ? rangeArg : [0.3, 2.2];
  const SIGMA_RANGE_MM = [0, 20];
  // grey marks "no depth": turbo never produces it
  const INVALID = window.COAX_NO_DEPTH_RGB || [96, 96, 96];
  const TOPICS = {
    points: ["/coax/points/decimated", "/coax/points"],
    depth: ["/coax/depth/image"],
    sigma: ["/coax/depth/sigma"],
    rgb: ["/coax/camera/color/image_raw/compressed"],
    diagnostics: ["/diagnostics"],
  };

  // what a test (or a curious user) can read: window.coaxViewer
  const state = {
    connected: false,
    serverName: "",
    depthRangeM: DEPTH_RANGE_M,
    sigmaRangeMm: SIGMA_RANGE_MM,
    invalidColor: INVALID,
    frames: { points: 0, depth: 0, sigma: 0, rgb: 0, diagnostics: 0 },
    lastPoints: 0,
    lastStamp: {},
    channels: new Map(), // id → channel
    stats: new Map(), // topic → {n, bytes, times: [[t, bytes]]}
    nodes: new Map(), // name → {level, message, values}
    errors: [],
  };
  window.coaxViewer = state;

  // ---- colour map ----
  // Turbo, the table the bridge serves from Coax's one copy (colormap.js, loaded first): the
  // PNG previews and this page show a depth in the same colour
  const TURBO_HEX = window.COAX_TURBO_HEX || "";
  if (TURBO_HEX.length !== 1536) throw new Error("colormap.js did not load");
  const TURBO_LUT = Array.from({ length: 256 }, (_, i) =>
    [0, 2, 4].map((k) => parseInt(TURBO_HEX.substr(6 * i + k, 2), 16)));

  function drawBar(id, lo, hi, loLabel, hiLabel) {
    const bar = document.getElementById(id + "-bar");
    const ctx = bar.getContext("2d");
    const img = ctx.createImageData(256, 1);
    for (let i = 0; i < 256; i++) {
      img.data.set([...TURBO_LUT[i], 255], i * 4);
    }
    ctx.putImageData(img, 0, 0);
    document.getElementById(id + "-lo").textContent = loLabel;
    document.getElementById(id + "-hi").textContent = hiLabel;
  }
  drawBar("depth", ...DEPTH_RANGE_M, DEPTH_RANGE_M[0].toFixed(2) + " m", DEPTH_RANGE_M[1].toFixed(2) + " m");
  drawBar("sigma", ...SIGMA_RANGE_MM, SIGMA_RANGE_MM[0] + " mm", SIGMA_RANGE_MM[1] + " mm");

  // ---- CDR (XCDR1, little or big endian as the encapsulation header says) ----
  class Cdr {
    constructor(buf, offset) {
      this.view = new DataView(buf.buffer, buf.byteOffset + offset, buf.byteLength - offset);
      const kind = this.view.getUint8(1);
      if (this.view.getUint8(0) !== 0 || (kind !== 0 && kind !== 1)) throw new Error("not plain CDR");
      this.le = kind === 1;
      this.pos = 4;
    }
    align(n) { const o = (this.pos - 4) % n; if (o) this.pos += n - o; }
    u8() { return this.view.getUint8(this.pos++); }
    i32() { this.align(4); const v = this.view.getInt32(this.pos, this.le); this.pos += 4; return v; }
    u32() { this.align(4); const v = this.view.getUint32(this.pos, this.le); this.pos += 4; return v; }
    f64() { this.align(8); const v = this.view.getFloat64(this.pos, this.le); this.pos += 8; return v; }
    string() {
      const n = this.u32();
      if (n === 0) return "";
      const bytes = new Uint8Array(this.view.buffer, this.view.byteOffset + this.pos, n - 1);
      this.pos += n;
      return new TextDecoder().decode(bytes);
    }
    bytes() {
      const n = this.u32();
      if (this.pos + n > this.view.byteLength) throw new Error("sequence past the end");
      const b = new Uint8Array(this.view.buffer, this.view.byteOffset + this.pos, n);
      this.pos += n;
      return b;
    }
    header() { return { sec: this.i32(), nanosec: this.u32(), frameId: this.string() }; }
  }

  function decodeImage(c) {
    const header = c.header();
    const height = c.u32(), width = c.u32();
    const encoding = c.string();
    const bigEndian = c.u8();
    const step = c.u32();
    return { header, height, width, encoding, bigEndian, step, data: c.bytes() };
  }
  function decodeCompressed(c) { return { header: c.header(), format: c.string(), data: c.bytes() }; }
  function decodeCloud(c) {
    const header = c.header();
    const height = c.u32(), width = c.u32();
    const fields = [];
    for (let n = c.u32(), i = 0; i < n; i++) {
      fields.push({ name: c.string(), offset: c.u32(), datatype: c.u8(), count: c.u32() });
    }
    const bigEndian = c.u8() !== 0;
    const pointStep = c.u32(), rowStep = c.u32();
    return { header, height, width, fields, bigEndian, pointStep, rowStep, data: c.bytes() };
  }
  function decodeDiagnostics(c) {
    c.header();
    const out = [];
    for (let n = c.u32(), i = 0; i < n; i++) {
      const level = c.u8(), name = c.string(), message = c.string(), hardwareId = c.string();
      const values = {};
      for (let m = c.u32(), j = 0; j < m; j++) { const k = c.string(); values[k] = c.string(); }
      out.push({ level, name, message, hardwareId, values });
    }
    return out;
  }

  // ---- 2D views ----
  function showFloatImage(id, img, lo, hi, scale) {
    if (img.encoding !== "32FC1") throw new Error(`${id}: encoding ${img.encoding}, expected 32FC1`);
    const canvas = document.getElementById(id);
    if (canvas.width !== img.width || canvas.height !== img.height) {
      canvas.width = img.width; canvas.height = img.height;
    }
    const ctx = canvas.getContext("2d", { willReadFrequently: true });
    const out = ctx.createImageData(img.width, img.height);
    const dv = new DataView(img.data.buffer, img.data.byteOffset, img.data.byteLength);
    const le = !img.bigEndian;
    const span = hi - lo;
    let valid = 0;
    for (let v = 0; v < img.height; v++) {
      for (let u = 0; u < img.width; u++) {
        const z = dv.getFloat32(v * img.step + u * 4, le) * scale;
        const o = (v * img.width + u) * 4;
        const col = Number.isFinite(z) ? TURBO_LUT[Math.round(255 * Math.min(1, Math.max(0, (z - lo) / span)))] : INVALID;
        if (Number.isFinite(z)) valid++;
        out.data[o] = col[0]; out.data[o + 1] = col[1]; out.data[o + 2] = col[2]; out.data[o + 3] = 255;
      }
    }
    ctx.putImageData(out, 0, 0);
    document.getElementById(id + "-info").textContent =
      `${img.width}×${img.height}, ${(100 * valid / (img.width * img.height)).toFixed(1)} % valid`;
  }

  let rgbUrl = null;
  function showJpeg(msg) {
    const blob = new Blob([msg.data], { type: msg.format.includes("png") ? "image/png" : "image/jpeg" });
    const url = URL.createObjectURL(blob);
    const img = document.getElementById("rgb");
    img.onload = () => { if (rgbUrl && rgbUrl !== url) URL.revokeObjectURL(rgbUrl); rgbUrl = url; };
    img.src = url;
    document.getElementById("rgb-info").textContent = `${msg.format}, ${(msg.data.length / 1024).toFixed(0)} kB`;
  }

  // ---- 3D view ----
  const canvas = document.getElementById("cloud");
  const gl = canvas.getContext("webgl", { preserveDrawingBuffer: true, antialias: false, xrCompatible: true });
  const cloud = { count: 0, center: [0, 0, 1], pos: null, col: null };
  const view = { yaw: 0, pitch: 0, dist: 1.2, pan: [0, 0, 0] };
  let program = null, posBuf = null, colBuf = null, locs = null;

  function initGl() {
    if (!gl) { note("WebGL is not available: no 3D view"); return; }
    const vs = `attribute vec3 pos; attribute vec3 col; uniform mat4 mvp; uniform float size; varying vec3 c;
      void main() { gl_Position = mvp * vec4(pos, 1.0); gl_PointSize = size; c = col; }`;
    const fs = `precision mediump float; varying vec3 c; void main() { gl_FragColor = vec4(c, 1.0); }`;
    const sh = (type, src) => {
      const s = gl.createShader(type); gl.shaderSource(s, src); gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
      return s;
    };
    program = gl.createProgram();
    gl.attachShader(program, sh(gl.VERTEX_SHADER, vs));
    gl.attachShader(program, sh(gl.FRAGMENT_SHADER, fs));
    gl.linkProgram(program);
    locs = {
      pos: gl.getAttribLocation(program, "pos"), col: gl.getAttribLocation(program, "col"),
      mvp: gl.getUniformLocation(program, "mvp"), size: gl.getUniformLocation(program, "size"),
    };
    posBuf = gl.createBuffer(); colBuf = gl.createBuffer();
    gl.enable(gl.DEPTH_TEST);
  }

  function setCloud(pc) {
    const f = Object.fromEntries(pc.fields.map((x) => [x.name, x]));
    if (!f.x || !f.y || !f.z) throw new Error("cloud has no x, y, z fields");
    const n = pc.width * pc.height;
    const dv = new DataView(pc.data.buffer, pc.data.byteOffset, pc.data.byteLength);
    const le = !pc.bigEndian;
    const pos = new Float32Array(n * 3), col = new Uint8Array(n * 3);
    let k = 0, zs = [];
    for (let r = 0; r < pc.height; r++) {
      for (let i = 0; i < pc.width; i++) {
        const o = r * pc.rowStep + i * pc.pointStep;
        if (o + pc.pointStep > pc.data.byteLength) break;
        const z = dv.getFloat32(o + f.z.offset, le);
        if (!Number.isFinite(z)) continue;
        pos[3 * k] = dv.getFloat32(o + f.x.offset, le);
        pos[3 * k + 1] = dv.getFloat32(o + f.y.offset, le);
        pos[3 * k + 2] = z;
        if (f.rgb) {
          const rgb = dv.getUint32(o + f.rgb.offset, le);
          col[3 * k] = (rgb >> 16) & 255; col[3 * k + 1] = (rgb >> 8) & 255; col[3 * k + 2] = rgb & 255;
        } else {
          const t = TURBO_LUT[Math.round(255 * Math.min(1, Math.max(0, (z - DEPTH_RANGE_M[0]) / (DEPTH_RANGE_M[1] - DEPTH_RANGE_M[0]))))];
          col.set(t, 3 * k);
        }
        if (k % 16 === 0) zs.push(z);
        k++;
      }
    }
    cloud.count = k;
    state.lastPoints = k;
    if (zs.length) { zs.sort((a, b) => a - b); cloud.center = [0, 0, zs[zs.length >> 1]]; }
    if (gl) {
      gl.bindBuffer(gl.ARRAY_BUFFER, posBuf); gl.bufferData(gl.ARRAY_BUFFER, pos.subarray(0, 3 * k), gl.DYNAMIC_DRAW);
      gl.bindBuffer(gl.ARRAY_BUFFER, colBuf); gl.bufferData(gl.ARRAY_BUFFER, col.subarray(0, 3 * k), gl.DYNAMIC_DRAW);
    }
    document.getElementById("cloud-info").textContent = `${k} points of ${pc.width}×${pc.height}, frame ${pc.header.frameId}`;
  }

  // column-major 4×4 matrices
  function mul(a, b) {
    const o = new Float32Array(16);
    for (let c = 0; c < 4; c++) for (let r = 0; r < 4; r++) {
      let s = 0; for (let k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k]; o[c * 4 + r] = s;
    }
    return o;
  }
  function perspective(fovy, aspect, near, far) {
    const f = 1 / Math.tan(fovy / 2), nf = 1 / (near - far);
    return new Float32Array([f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0]);
  }
  function lookAt(eye, target, up) {
    const sub = (a, b) => a.map((v, i) => v - b[i]);
    const norm = (a) => { const l = Math.hypot(...a) || 1; return a.map((v) => v / l); };
    const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    const z = norm(sub(eye, target)), x = norm(cross(up, z)), y = cross(z, x);
    return new Float32Array([x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0, -dot(x, eye), -dot(y, eye), -dot(z, eye), 1]);
  }
  // optical frame (x right, y down, z forward) → GL (x right, y up, z backward)
  const OPTICAL_TO_GL = new Float32Array([1, 0, 0, 0, 0, -1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1]);

  function drawCloud(mvp, pointSize) {
    if (!program || cloud.count === 0) return;
    gl.useProgram(program);
    gl.uniformMatrix4fv(locs.mvp, false, mvp);
    gl.uniform1f(locs.size, pointSize);
    gl.bindBuffer(gl.ARRAY_BUFFER, posBuf); gl.enableVertexAttribArray(locs.pos);
    gl.vertexAttribPointer(locs.pos, 3, gl.FLOAT, false, 0, 0);
    gl.bindBuffer(gl.ARRAY_BUFFER, colBuf); gl.enableVertexAttribArray(locs.col);
    gl.vertexAttribPointer(locs.col, 3, gl.UNSIGNED_BYTE, true, 0, 0);
    gl.drawArrays(gl.POINTS, 0, cloud.count);
  }

  function render() {
    if (!gl || xrSession) return;
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    gl.viewport(0, 0, canvas.width, canvas.height);
    gl.clearColor(0.043, 0.047, 0.055, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    const c = [cloud.center[0] + view.pan[0], -(cloud.center[1] + view.pan[1]), -(cloud.center[2] + view.pan[2])];
    const eye = [
      c[0] + view.dist * Math.sin(view.yaw) * Math.cos(view.pitch),
      c[1] + view.dist * Math.sin(view.pitch),
      c[2] + view.dist * Math.cos(view.yaw) * Math.cos(view.pitch),
    ];
    const proj = perspective(50 * Math.PI / 180, canvas.width / canvas.height, 0.01, 50);
    drawCloud(mul(mul(proj, lookAt(eye, c, [0, 1, 0])), OPTICAL_TO_GL), 2.0);
  }
  // the reset view is the sensor's own: from its origin, down the optical axis
  function resetView() { view.yaw = 0; view.pitch = 0; view.pan = [0, 0, 0]; view.dist = cloud.center[2]; }
  let drag = null;
  canvas.addEventListener("mousedown", (e) => { drag = { x: e.clientX, y: e.clientY, shift: e.shiftKey }; });
  window.addEventListener("mouseup", () => { drag = null; });
  window.addEventListener("mousemove", (e) => {
    if (!drag) return;
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    drag.x = e.clientX; drag.y = e.clientY;
    if (drag.shift) { view.pan[0] -= dx * 0.002 * view.dist; view.pan[1] -= dy * 0.002 * view.dist; }
    else { view.yaw -= dx * 0.005; view.pitch = Math.max(-1.5, Math.min(1.5, view.pitch + dy * 0.005)); }
    render();
  });
  canvas.addEventListener("wheel", (e) => { e.preventDefault(); view.dist = Math.max(0.05, view.dist * Math.exp(e.deltaY * 0.001)); render(); }, { passive: false });
  canvas.addEventListener("dblclick", () => { resetView(); render(); });

  // ---- WebXR: the cloud in the room, 0.5 m in front of where the session starts ----
  let xrSession = null, xrRef = null;
  async function setupXr() {
    const btn = document.getElementById("enter-ar");
    if (!navigator.xr || !gl) return;
    let ok = false;
    try { ok = await navigator.xr.isSessionSupported("immersive-ar"); } catch (_) { ok = false; }
    if (!ok) return;
    btn.style.display = "inline-block";
    btn.onclick = async () => {
      if (xrSession) { await xrSession.end(); return; }
      try {
        xrSession = await navigator.xr.requestSession("immersive-ar", { optionalFeatures: ["local-floor"] });
      } catch (e) { note(`AR session refused: ${e}`); return; }
      btn.textContent = "Exit AR";
      await gl.makeXRCompatible();
      xrSession.updateRenderState({ baseLayer: new XRWebGLLayer(xrSession, gl) });
      xrRef = await xrSession.requestReferenceSpace("local");
      xrSession.addEventListener("end", () => { xrSession = null; btn.textContent = "Enter AR"; render(); });
      xrSession.requestAnimationFrame(xrFrame);
    };
  }
  function xrFrame(_t, frame) {
    if (!xrSession) return;
    xrSession.requestAnimationFrame(xrFrame);
    const pose = frame.getViewerPose(xrRef);
    if (!pose) return;
    const layer = xrSession.renderState.baseLayer;
    gl.bindFramebuffer(gl.FRAMEBUFFER, layer.framebuffer);
    gl.clearColor(0, 0, 0, 0);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    // the sensor's origin 0.5 m ahead of the session origin, its axis along the view direction
    const place = new Float32Array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, -0.5, 1]);
    for (const v of pose.views) {
      const vp = layer.getViewport(v);
      gl.viewport(vp.x, vp.y, vp.width, vp.height);
      const mvp = mul(mul(mul(v.projectionMatrix, v.transform.inverse.matrix), place), OPTICAL_TO_GL);
      drawCloud(mvp, 3.0);
    }
  }

  // ---- tables ----
  function note(msg) {
    state.errors.push(msg);
    document.getElementById("log").textContent = state.errors.slice(-5).join("\n");
  }
  function countMessage(topic, bytes) {
    const now = performance.now();
    let s = state.stats.get(topic);
    if (!s) { s = { n: 0, bytes: 0, times: [] }; state.stats.set(topic, s); }
    s.n++; s.bytes += bytes; s.times.push([now, bytes]);
    while (s.times.length && now - s.times[0][0] > 3000) s.times.shift();
  }
  function refreshTables() {
    const now = performance.now();
    const rows = [];
    for (const ch of [...state.channels.values()].sort((a, b) => a.topic.localeCompare(b.topic))) {
      const s = state.stats.get(ch.topic) || { n: 0, times: [] };
      const recent = s.times.filter(([t]) => now - t <= 3000);
      const hz = recent.length / 3, kbs = recent.reduce((a, [, b]) => a + b, 0) / 3 / 1024;
      rows.push(`<tr><td>${esc(ch.topic)}</td><td>${esc(ch.schemaName)}</td><td>${ch.subscribed ? hz.toFixed(1) : "–"}</td><td>${ch.subscribed ? kbs.toFixed(0) : "–"}</td><td>${s.n}</td></tr>`);
    }
    document.querySelector("#topics tbody").innerHTML = rows.join("");
    const nodes = [...state.nodes.entries()].sort().map(([name, st]) => {
      const rate = Object.entries(st.values).find(([k]) => k.endsWith("rate_hz"));
      return `<tr><td>${esc(name)}</td><td class="lvl${st.level}">${["OK", "WARN", "ERROR", "STALE"][st.level] || st.level}</td><td>${esc(st.message)}</td><td>${rate ? esc(rate[0]) + " " + esc(rate[1]) : ""}</td></tr>`;
    });
    document.querySelector("#nodes tbody").innerHTML = nodes.join("");
  }
  function esc(s) { return String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" })[c]); }
  setInterval(refreshTables, 1000);

  // ---- the Foxglove WebSocket client ----
  const handlers = {
    points: (c) => { setCloud(decodeCloud(c)); if (state.frames.points === 0) resetView(); render(); },
    depth: (c) => showFloatImage("depth", decodeImage(c), DEPTH_RANGE_M[0], DEPTH_RANGE_M[1], 1),
    sigma: (c) => showFloatImage("sigma", decodeImage(c), SIGMA_RANGE_MM[0], SIGMA_RANGE_MM[1], 1000),
    rgb: (c) => showJpeg(decodeCompressed(c)),
    diagnostics: (c) => { for (const s of decodeDiagnostics(c)) state.nodes.set(s.name, s); },
  };
  let subscriptions = new Map(); // subscription id → {kind, topic}
  let nextSub = 1;
  let subscribeTimer = null;

  function connect() {
    const url = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/`;
    const ws = new WebSocket(url, ["foxglove.websocket.v1"]);
    ws.binaryType = "arraybuffer";
    const conn = document.getElementById("conn");
    ws.onopen = () => { state.connected = true; conn.textContent = "connected"; conn.className = "ok"; };
    ws.onclose = () => {
      state.connected = false; conn.textContent = "disconnected: retrying"; conn.className = "";
      state.channels.clear(); subscriptions = new Map();
      setTimeout(connect, 1000);
    };
    ws.onmessage = (ev) => {
      if (typeof ev.data === "string") { onText(ws, JSON.parse(ev.data)); return; }
      const buf = new Uint8Array(ev.data);
      if (buf[0] !== 1) return;
      const dv = new DataView(ev.data);
      const sub = subscriptions.get(dv.getUint32(1, true));
      if (!sub) return;
      countMessage(sub.topic, buf.length - 13);
      try {
        handlers[sub.kind](new Cdr(buf, 13));
        state.frames[sub.kind]++;
      } catch (e) { note(`${sub.topic}: ${e.message}`); }
    };
  }
  function onText(ws, msg) {
    switch (msg.op) {
      case "serverInfo":
        state.serverName = msg.name;
        document.getElementById("server").textContent = `${msg.name}`;
        break;
      case "advertise":
        for (const ch of msg.channels) state.channels.set(ch.id, ch);
        // channels arrive one advertise at a time: wait for the set before choosing among
        // alternatives (the decimated cloud over the full one)
        clearTimeout(subscribeTimer);
        subscribeTimer = setTimeout(() => subscribeWanted(ws), 300);
        break;
      case "unadvertise":
        for (const id of msg.channelIds) state.channels.delete(id);
        for (const [sid, s] of subscriptions) if (!state.channels.has(s.channel)) subscriptions.delete(sid);
        subscribeWanted(ws);
        break;
      case "status":
        note(`bridge: ${msg.message}`);
        break;
      default:
        break;
    }
  }
  function subscribeWanted(ws) {
    const want = [];
    for (const [kind, topics] of Object.entries(TOPICS)) {
      if ([...subscriptions.values()].some((s) => s.kind === kind)) continue;
      const byTopic = new Map([...state.channels.values()].map((c) => [c.topic, c]));
      const ch = topics.map((t) => byTopic.get(t)).find(Boolean);
      if (!ch) continue;
      const id = nextSub++;
      subscriptions.set(id, { kind, topic: ch.topic, channel: ch.id });
      ch.subscribed = true;
      want.push({ id, channelId: ch.id });
    }
    if (want.length) ws.send(JSON.stringify({ op: "subscribe", subscriptions: want }));
  }

  initGl();
  resetView();
  render();
  setupXr();
  connect();
})();
