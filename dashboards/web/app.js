// Live exo-rt telemetry: an SSE stream of decimated samples, drawn with plotly.js.
// Points are buffered and handed to plotly a few times a second, because redrawing four
// plots per frame would cost more CPU than the control loop on a small machine.
"use strict";

const DEG = 180 / Math.PI;
const WINDOW_POINTS = 450;          // per trace: ~15 s at 30 frames/s
const DRAW_MS = 250;
const PARAM_NAMES = ["m_l", "j_l", "h_g m_l", "h_g² m_l"];
const BINARY_KEYS = ["state", "adapt", "timing", "bus", "health"];

const el = (id) => document.getElementById(id);
let layout = null;
let selected = [];                  // joint indices on the tracking plot
let pending = { tracking: null, moments: null, params: null, timing: null };
let lastState = null;

function deg(x) { return x === null ? NaN : x * DEG; }
function fmt(x, digits) { return (x === null || x === undefined || Number.isNaN(x)) ? "—" : x.toFixed(digits); }

function emptyPending(nTraces) {
  return { x: Array.from({ length: nTraces }, () => []), y: Array.from({ length: nTraces }, () => []) };
}

function push(name, t, values) {
  const p = pending[name];
  if (!p) return;
  values.forEach((v, i) => { p.x[i].push(t); p.y[i].push(v === null ? NaN : v); });
}

const baseLayout = (title, ytitle) => ({
  title: { text: title + " (t in s)", font: { size: 13 } }, margin: { l: 50, r: 10, t: 30, b: 30 },
  xaxis: { title: { text: "" } }, yaxis: { title: { text: ytitle } },
  legend: { orientation: "h", y: -0.12, font: { size: 10 } }, uirevision: "keep",
});
const config = { displayModeBar: false, responsive: true, staticPlot: false };

function newPlot(name, traces, title, ytitle) {
  Plotly.newPlot("plot-" + name, traces, baseLayout(title, ytitle), config);
  pending[name] = emptyPending(traces.length);
}

function line(name, dash) { return { x: [], y: [], name, mode: "lines", line: { dash: dash || "solid", width: 1.5 } }; }

function buildTracking() {
  const traces = [];
  for (const j of selected) {
    traces.push(line(layout.joint_names[j] + " q"));
    traces.push(line(layout.joint_names[j] + " q_d", "dot"));
  }
  newPlot("tracking", traces, "joint tracking q vs q_d", "deg");
}

function buildAll() {
  const sel = el("joints");
  sel.innerHTML = "";
  layout.joint_names.forEach((name, j) => {
    const o = document.createElement("option");
    o.value = j; o.textContent = name; o.selected = (j === 1 || j === 2);
    sel.appendChild(o);
  });
  sel.size = Math.min(layout.joint_names.length, 4);
  selected = Array.from(sel.selectedOptions, (o) => Number(o.value));
  if (selected.length === 0) selected = [0];
  sel.onchange = () => {
    selected = Array.from(sel.selectedOptions, (o) => Number(o.value));
    buildTracking();
  };
  buildTracking();
  newPlot("moments", layout.link_names.map((n) => line(n)), "interface moments f", "Nm");
  const p = [];
  for (let i = 0; i < layout.n_params; i++) p.push(line("p̂ " + (PARAM_NAMES[i] || i)));
  for (let i = 0; i < layout.n_params; i++) p.push(line("true " + (PARAM_NAMES[i] || i), "dash"));
  newPlot("params", p, "load parameters p̂ vs truth", "SI");
  newPlot("timing", [line("period"), line("compute"), line("jitter")], "loop timing", "ms");
  const tbody = el("joint-table").tBodies[0];
  tbody.innerHTML = "";
  layout.joint_names.forEach((name, j) => {
    const tr = tbody.insertRow();
    tr.id = "joint-" + name;
    tr.insertCell().textContent = name;
    for (const field of ["q", "q_d", "e", "f"]) {
      const td = tr.insertCell();
      td.id = field + "-" + name;
      td.dataset.value = "";
    }
  });
}

function onState(s) {
  lastState = s;
  const qs = [];
  for (const j of selected) { qs.push(deg(s.q[j])); qs.push(deg(s.q_d[j])); }
  push("tracking", s.t, qs);
  push("moments", s.t, s.f);
  el("state-seq").textContent = s.seq;
  el("state-seq").dataset.value = s.seq;
  el("state-t").textContent = fmt(s.t, 3);
  layout.joint_names.forEach((name, j) => {
    const set = (field, v, d) => { const td = el(field + "-" + name); td.textContent = fmt(v, d); td.dataset.value = v; };
    set("q", deg(s.q[j]), 2); set("q_d", deg(s.q_d[j]), 2); set("e", deg(s.e[j]), 3);
    set("f", j < s.f.length ? s.f[j] : null, 2);
  });
}

function onAdapt(a) { push("params", a.t, a.p_hat.concat(a.p_true)); }

function onTiming(t) {
  push("timing", t.t, [t.period * 1e3, t.compute * 1e3, t.jitter * 1e3]);
  el("period").textContent = fmt(t.period * 1e3, 3);
  el("compute").textContent = fmt(t.compute * 1e6, 1);
  el("jitter").textContent = fmt(t.jitter * 1e6, 1);
  el("overruns").textContent = t.overruns;
}

function onHealth(h) {
  const b = el("lifecycle");
  b.textContent = h.state || "unknown";
  b.dataset.state = h.state || "";
  el("faults").textContent = h.faults;
  b.dataset.dropped = JSON.stringify(h.dropped);
}

function onEvents(events) {
  const ol = el("events");
  for (const e of events) {
    const li = document.createElement("li");
    const { v, seq, t, kind, ...rest } = e;
    li.textContent = `#${seq} t=${fmt(t, 3)} ${kind} ${JSON.stringify(rest)}`;
    ol.insertBefore(li, ol.firstChild);
    if (kind === "lifecycle" && rest.to) { el("lifecycle").textContent = rest.to; el("lifecycle").dataset.state = rest.to; }
  }
  while (ol.children.length > 50) ol.removeChild(ol.lastChild);
}

function onCounts(c, health) {
  const tbody = el("drop-table").tBodies[0];
  const dropped = health ? health.dropped : null;
  tbody.innerHTML = "";
  BINARY_KEYS.concat(["events"]).forEach((k, i) => {
    const tr = tbody.insertRow();
    tr.id = "count-" + k;
    const cells = [k, c.received[k], c.sent[k], k in c.skipped ? c.skipped[k] : "—",
                   dropped && i < dropped.length ? dropped[i] : "—"];
    for (const v of cells) tr.insertCell().textContent = v;
  });
  tbody.dataset.decodeErrors = c.decode_errors;
}

let lastHealth = null;
function onFrame(fr) {
  // the names arrive with the device's info reply, possibly after the first frames
  if (fr.layout && JSON.stringify(fr.layout) !== JSON.stringify(layout)) {
    layout = fr.layout;
    el("device").textContent = fr.device || "";
    buildAll();
  }
  if (!layout) return;
  if (fr.state) onState(fr.state);
  if (fr.adapt) onAdapt(fr.adapt);
  if (fr.timing) onTiming(fr.timing);
  if (fr.health) { lastHealth = fr.health; onHealth(fr.health); }
  if (fr.events && fr.events.length) onEvents(fr.events);
  onCounts(fr.counts, lastHealth);
  el("frames").textContent = fr.frame;
  el("frames").dataset.value = fr.frame;
}

function draw() {
  for (const name of Object.keys(pending)) {
    const p = pending[name];
    if (!p || p.x[0].length === 0) continue;
    const div = el("plot-" + name);
    const idx = p.x.map((_, i) => i);
    Plotly.extendTraces(div, { x: p.x, y: p.y }, idx, WINDOW_POINTS);
    pending[name] = emptyPending(p.x.length);
    div.dataset.points = div.data[0].x.length;
    div.dataset.lastX = div.data[0].x[div.data[0].x.length - 1];
  }
}

function connect() {
  const es = new EventSource("/stream");
  es.onopen = () => { el("connection").textContent = "live"; el("connection").dataset.connected = "true"; };
  es.onerror = () => { el("connection").textContent = "reconnecting"; el("connection").dataset.connected = "false"; };
  es.onmessage = (m) => onFrame(JSON.parse(m.data));
}

setInterval(draw, DRAW_MS);
connect();
