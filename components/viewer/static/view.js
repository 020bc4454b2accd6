// aicub's live view: the drawings of components/viewer/scene.py, sent by web.py over one
// WebSocket, painted on canvas 2D. The page keeps what it shows (view), redraws at most
// every REDRAW_MS, and in a record asks the server for the state at the slider's time.
"use strict";

const REDRAW_MS = 66;
const PALETTE = ["#4fc3f7", "#ffb74d", "#81c784", "#e57373", "#ba68c8", "#fff176",
                 "#f06292", "#4db6ac", "#a1887f", "#90a4ae", "#dce775", "#7986cb"];
const PLOTS = [
  { title: "free energy F", prefix: "plots/free_energy/" },
  { title: "prediction errors", prefix: "plots/errors/" },
  { title: "belief μ (solid) and encoders (dashed), rad", prefix: "plots/joints/", dashed: true },
  { title: "real-time factor (sim s per wall s)", prefix: "plots/rtf" },
  { title: null, prefix: null },  // any other series, chosen in its menu
];

const view = {
  mode: null, window: 20, t: 0, start: 0, end: 0, colours: {},
  images: {}, items: {}, series: {}, events: [], status: null, connected: false,
};
let dirty = true;

// --- the data ------------------------------------------------------------------------------

function reset() {
  view.items = {}; view.series = {}; view.events = [];
}

function apply(d, t) {
  if (d.k === "points" || d.k === "strips") view.items[d.path] = { ...d, t };
  else if (d.k === "erase") delete view.items[d.path];
  else if (d.k === "note") view.events.push([t, d.path, d.text]);
  else if (d.k === "series") {
    const s = view.series[d.path] || (view.series[d.path] = { names: d.names, t: [], v: [] });
    s.names = d.names; s.t.push(t); s.v.push(d.v);
  }
}

function forgetOld() {  // a live page keeps its window of series and the last events
  const from = view.t - view.window;
  for (const s of Object.values(view.series)) {
    let n = 0;
    while (n < s.t.length && s.t[n] < from) n++;
    if (n) { s.t.splice(0, n); s.v.splice(0, n); }
  }
  if (view.events.length > 500) view.events.splice(0, view.events.length - 500);
}

function onText(message) {
  switch (message.type) {
    case "hello":
      Object.assign(view, { mode: message.mode, window: message.window,
                            colours: message.colours });
      if (message.mode === "record") startTimeline(message);
      legends();
      break;
    case "state":
      reset(); view.images = {};
      view.t = message.t;
      for (const d of message.items) apply(d, d.t);
      for (const [path, s] of Object.entries(message.series)) view.series[path] = s;
      view.events = message.events;
      seekDone();
      break;
    case "frames":
      for (const frame of message.frames) {
        view.t = Math.max(view.t, frame.t);
        for (const d of frame.d) apply(d, frame.t);
      }
      forgetOld();
      break;
    case "status":
      view.status = message;
      break;
  }
  dirty = true;
}

async function onImage(buffer) {
  const bytes = new Uint8Array(buffer);
  const cut = bytes.indexOf(10);
  const header = JSON.parse(new TextDecoder().decode(bytes.subarray(0, cut)));
  const bitmap = await createImageBitmap(new Blob([bytes.subarray(cut + 1)], { type: "image/jpeg" }));
  const before = view.images[header.path];
  if (before && before.t > header.t && view.mode === "live") { bitmap.close(); return; }
  if (before) before.bitmap.close();
  view.images[header.path] = { t: header.t, bitmap };
  dirty = true;
}

let socket = null;
function connect() {
  socket = new WebSocket(`ws://${location.host}/data`);
  socket.binaryType = "arraybuffer";
  socket.onopen = () => { view.connected = true; dirty = true; };
  socket.onclose = () => {
    view.connected = false; dirty = true;
    setTimeout(connect, 1000);
  };
  socket.onmessage = (event) => {
    if (typeof event.data === "string") onText(JSON.parse(event.data));
    else onImage(event.data);
  };
}

// --- a record's timeline -----------------------------------------------------------------------

const slider = document.getElementById("timeline");
let seekPending = null, seeking = false;

function startTimeline(hello) {
  view.start = hello.start; view.end = hello.end;
  Object.assign(slider, { min: hello.start, max: hello.end, value: hello.end });
  document.getElementById("timeline-bar").classList.add("record");
  document.getElementById("note").textContent = hello.note;
}

function seek(t) {  // one request in flight; the latest slider value goes next
  if (seeking) { seekPending = t; return; }
  seeking = true;
  socket.send(JSON.stringify({ seek: t }));
}

function seekDone() {
  seeking = false;
  if (seekPending !== null) { const t = seekPending; seekPending = null; seek(t); }
}

slider.addEventListener("input", () => seek(Number(slider.value)));

// --- drawing: the eyes ---------------------------------------------------------------------

const rgb = (c) => `rgb(${c[0]},${c[1]},${c[2]})`;

function drawEye(eye) {
  const canvas = document.getElementById(`eye-${eye}`);
  const ctx = canvas.getContext("2d");
  const image = view.images[`eyes/${eye}/image`];
  ctx.fillStyle = "#000";
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  if (image) ctx.drawImage(image.bitmap, 0, 0, canvas.width, canvas.height);
  else text(ctx, "no image yet", 10, 20, "#888");
  for (const [path, item] of Object.entries(view.items)) {
    if (!path.startsWith(`eyes/${eye}/`) || item.k !== "points") continue;
    const kind = path.split("/")[2];
    ctx.strokeStyle = ctx.fillStyle = rgb(item.c);
    ctx.lineWidth = 2;
    for (const [u, v] of item.xy) {
      ctx.beginPath();
      ctx.arc(u, v, Math.max(item.r, 2), 0, 2 * Math.PI);
      if (kind === "seen") ctx.stroke(); else ctx.fill();
      if (kind === "target") cross(ctx, u, v, 7);
    }
  }
}

function cross(ctx, x, y, size) {
  ctx.beginPath();
  ctx.moveTo(x - size, y); ctx.lineTo(x + size, y);
  ctx.moveTo(x, y - size); ctx.lineTo(x, y + size);
  ctx.stroke();
}

function text(ctx, s, x, y, colour) {
  ctx.fillStyle = colour; ctx.font = "12px sans-serif"; ctx.fillText(s, x, y);
}

// --- drawing: the 3-D scene (a perspective camera orbiting a point) -------------------------

const orbit = { azimuth: Math.PI * 0.78, elevation: 0.35, distance: 1.3,
                centre: [-0.2, 0.0, 0.1] };

function camera(width, height) {
  const { azimuth: a, elevation: e, distance: d, centre: c } = orbit;
  const eye = [c[0] + d * Math.cos(e) * Math.cos(a), c[1] + d * Math.cos(e) * Math.sin(a),
               c[2] + d * Math.sin(e)];
  const forward = normalise(sub(c, eye));
  const right = normalise(crossProduct(forward, [0, 0, 1]));
  const up = crossProduct(right, forward);
  const focal = 1.1 * Math.min(width, height);
  return (p) => {  // root-frame point (m) → [x, y, depth] on the canvas, or null behind
    const v = sub(p, eye);
    const depth = dot(v, forward);
    if (depth < 0.05) return null;
    return [width / 2 + focal * dot(v, right) / depth, height / 2 - focal * dot(v, up) / depth,
            depth, focal];
  };
}

const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const crossProduct = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                                a[0] * b[1] - a[1] * b[0]];
const normalise = (a) => { const n = Math.hypot(...a); return a.map((x) => x / n); };

function fitCanvas(canvas) {
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  return canvas.getContext("2d");
}

function drawScene() {
  const canvas = document.getElementById("scene-canvas");
  const ctx = fitCanvas(canvas);
  const { width, height } = canvas;
  ctx.fillStyle = "#101318";
  ctx.fillRect(0, 0, width, height);
  const project = camera(width, height);
  ctx.lineWidth = 1;
  ctx.strokeStyle = "#2c323c";
  for (let i = -5; i <= 5; i++) {  // a 1 m grid in the root's xy plane, 0.1 m apart
    line(ctx, project, [[i / 10 - 0.2, -0.5, 0], [i / 10 - 0.2, 0.5, 0]]);
    line(ctx, project, [[-0.7, i / 10, 0], [0.3, i / 10, 0]]);
  }
  [[1, 0, 0], [0, 1, 0], [0, 0, 1]].forEach((axis, i) => {
    ctx.strokeStyle = ["#d05050", "#50b050", "#5070e0"][i];
    line(ctx, project, [[0, 0, 0], axis.map((x) => x / 10)]);
  });
  for (const [path, item] of Object.entries(view.items)) {
    if (!path.startsWith("scene/")) continue;
    ctx.strokeStyle = ctx.fillStyle = rgb(item.c);
    if (item.k === "strips") {
      ctx.lineWidth = 3;
      for (const strip of item.strips) line(ctx, project, strip);
      continue;
    }
    for (const p of item.xy) {
      const at = project(p);
      if (!at) continue;
      ctx.beginPath();
      ctx.arc(at[0], at[1], Math.max(2, at[3] * item.r / at[2]), 0, 2 * Math.PI);
      ctx.fill();
    }
  }
}

function line(ctx, project, points) {
  ctx.beginPath();
  let drawing = false;
  for (const p of points) {
    const at = project(p);
    if (!at) { drawing = false; continue; }
    if (drawing) ctx.lineTo(at[0], at[1]); else ctx.moveTo(at[0], at[1]);
    drawing = true;
  }
  ctx.stroke();
}

function orbitControls() {
  const canvas = document.getElementById("scene-canvas");
  let last = null;
  canvas.addEventListener("mousedown", (e) => { last = [e.clientX, e.clientY]; });
  window.addEventListener("mouseup", () => { last = null; });
  window.addEventListener("mousemove", (e) => {
    if (!last) return;
    orbit.azimuth -= 0.01 * (e.clientX - last[0]);
    orbit.elevation = Math.max(-1.5, Math.min(1.5, orbit.elevation + 0.01 * (e.clientY - last[1])));
    last = [e.clientX, e.clientY];
    dirty = true;
  });
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    orbit.distance = Math.max(0.2, Math.min(10, orbit.distance * Math.exp(e.deltaY / 500)));
    dirty = true;
  }, { passive: false });
}

function legends() {
  const c = view.colours;
  const entry = (name, colour) => `<span><i style="background:${rgb(colour)}"></i>${name}</span>`;
  document.getElementById("scene-legend").innerHTML = [
    entry("links (encoders)", c.links), entry("seen hand", c.hand), entry("predicted hand", c.predicted),
    entry("true hand and object", c.truth), entry("target", c.target), entry("seen object", c.object),
    entry("prism vertices", c.vertices)].join("");
  document.getElementById("eye-legend").innerHTML = [
    entry("seen hand (circle)", c.hand), entry("seen object", c.object),
    entry("predicted hand g<sub>v</sub>(μ)", c.predicted), entry("target", c.target)].join("");
}

// --- drawing: the time series ------------------------------------------------------------------

function plotPanels() {
  const column = document.getElementById("plots");
  PLOTS.forEach((plot, i) => {
    const section = document.createElement("section");
    section.className = "plot";
    const title = plot.title === null
      ? '<h2>other: <select id="other-series"></select></h2>' : `<h2>${plot.title}</h2>`;
    section.innerHTML = `${title}<canvas id="plot-${i}"></canvas><div class="legend" id="legend-${i}"></div>`;
    column.appendChild(section);
  });
  document.getElementById("other-series").addEventListener("change", () => { dirty = true; });
}

function otherPaths() {
  const known = PLOTS.filter((p) => p.prefix).map((p) => p.prefix);
  return Object.keys(view.series).filter((path) => !known.some((k) => path.startsWith(k))).sort();
}

function chooseOther() {
  const menu = document.getElementById("other-series");
  const paths = otherPaths();
  if (menu.options.length !== paths.length) {
    const chosen = menu.value;
    menu.innerHTML = paths.map((p) => `<option>${p}</option>`).join("");
    const preferred = paths.find((p) => p.includes("precision") || p.includes("pi_")) ||
      paths.find((p) => p.startsWith("plots/action/"));
    menu.value = paths.includes(chosen) ? chosen : (preferred || paths[0] || "");
  }
  return menu.value;
}

function drawPlot(i) {
  const plot = PLOTS[i];
  const canvas = document.getElementById(`plot-${i}`);
  const ctx = fitCanvas(canvas);
  const { width, height } = canvas;
  ctx.fillStyle = "#101318";
  ctx.fillRect(0, 0, width, height);
  const chosen = plot.prefix === null ? chooseOther() : null;
  const paths = Object.keys(view.series).sort()
    .filter((p) => (chosen === null ? p.startsWith(plot.prefix) : p === chosen));
  const t1 = view.t, t0 = t1 - view.window;
  const lines = [];
  let lo = Infinity, hi = -Infinity;
  paths.forEach((path, pathIndex) => {
    const s = view.series[path];
    s.names.forEach((name, n) => {
      const colour = PALETTE[(plot.dashed ? pathIndex : lines.length) % PALETTE.length];
      const label = (path.slice((plot.prefix || "plots/").length).replace("error_", "") +
        (s.names.length > 1 ? ` ${name.split("/").pop()}` : "")) || name;
      lines.push({ s, n, colour, label, dashed: plot.dashed && n > 0 });
      for (let k = 0; k < s.t.length; k++) {
        const v = s.v[k][n];
        if (s.t[k] >= t0 && s.t[k] <= t1 && v !== null) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
      }
    });
  });
  const left = 52, right = width - 6, top = 6, bottom = height - 16;
  ctx.strokeStyle = "#39404c"; ctx.lineWidth = 1;
  ctx.strokeRect(left, top, right - left, bottom - top);
  ctx.font = "11px sans-serif"; ctx.fillStyle = "#8a93a3";
  for (let s = Math.ceil(t0 / 5) * 5; s <= t1; s += 5) {  // sim-time ticks every 5 s
    const x = left + (right - left) * (s - t0) / view.window;
    ctx.fillText(`${s.toFixed(0)} s`, x - 8, height - 3);
  }
  if (!lines.length || lo === Infinity) { ctx.fillText("no data", left + 8, top + 16); return; }
  if (hi - lo < 1e-9) { hi += 0.5; lo -= 0.5; }
  const pad = 0.05 * (hi - lo); hi += pad; lo -= pad;
  ctx.fillText(format(hi), 2, top + 10);
  ctx.fillText(format(lo), 2, bottom);
  const x = (t) => left + (right - left) * (t - t0) / view.window;
  const y = (v) => bottom - (bottom - top) * (v - lo) / (hi - lo);
  ctx.save();
  ctx.beginPath(); ctx.rect(left, top, right - left, bottom - top); ctx.clip();
  ctx.lineWidth = 1.5;
  for (const l of lines) {
    ctx.strokeStyle = l.colour;
    ctx.setLineDash(l.dashed ? [4, 3] : []);
    ctx.beginPath();
    let started = false;
    for (let k = 0; k < l.s.t.length; k++) {
      const v = l.s.v[k][l.n];
      if (v === null || l.s.t[k] < t0 || l.s.t[k] > t1) { started = false; continue; }
      if (started) ctx.lineTo(x(l.s.t[k]), y(v)); else ctx.moveTo(x(l.s.t[k]), y(v));
      started = true;
    }
    ctx.stroke();
  }
  ctx.restore();
  const shown = lines.filter((l) => !l.dashed).slice(0, 12);
  document.getElementById(`legend-${i}`).innerHTML = shown.map(
    (l) => `<span><i style="background:${l.colour}"></i>${l.label}</span>`).join("");
}

function format(v) {
  const a = Math.abs(v);
  return a !== 0 && (a < 0.01 || a >= 1e4) ? v.toExponential(1) : v.toFixed(a < 1 ? 3 : 2);
}

// --- the events and the status line --------------------------------------------------------

let eventsShown = null;
function drawEvents() {
  const list = document.getElementById("event-list");
  const last = view.events.slice(-200);
  const key = `${view.events.length}:${last.length && last[last.length - 1][0]}`;
  if (key === eventsShown) return;
  eventsShown = key;
  list.innerHTML = "";
  for (const [t, path, what] of last) {
    const row = document.createElement("div");
    row.textContent = `${t.toFixed(2).padStart(8)} s  ${path.replace("events/", "")}: ${what}`;
    list.appendChild(row);
  }
  list.parentElement.scrollTop = list.parentElement.scrollHeight;
}

function drawStatus() {
  const status = document.getElementById("status");
  status.className = view.connected ? "" : "off";
  const rtf = view.series["plots/rtf"];
  const parts = [view.connected ? "connected" : "not connected", view.mode || "",
                 `sim time ${view.t.toFixed(2)} s`];
  if (rtf && rtf.v.length) parts.push(`rtf ${rtf.v[rtf.v.length - 1][0].toFixed(2)}`);
  if (view.status) {
    const s = view.status;
    parts.push(`dropped ${s.dropped}, images skipped ${s.skipped}, malformed ${s.rejected}`);
  }
  status.textContent = parts.join("  |  ");
  if (view.mode === "record") {
    document.getElementById("time-label").textContent =
      `${view.t.toFixed(2)} s of ${view.start.toFixed(2)}–${view.end.toFixed(2)} s`;
  }
}

function redraw() {
  if (!dirty) return;
  dirty = false;
  drawEye("left"); drawEye("right");
  drawScene();
  PLOTS.forEach((_, i) => drawPlot(i));
  drawEvents();
  drawStatus();
}

plotPanels();
orbitControls();
connect();
setInterval(redraw, REDRAW_MS);
