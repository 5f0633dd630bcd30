// The live page: everything it shows comes from the run's telemetry lines, as the server
// relays them (a row per plant step, an event per decision, miss, push, fit...).
"use strict";
// The charts redraw at most CHART_HZ times a second over the newest WINDOW points (a page
// beside a run must not take the cores the plant and the search need); the counters and
// the plant once per animation frame.
const CHART_HZ = 4, WINDOW = 600;
const view = {
  info: null, episode: null, rows: [], decisions: [], events: [], learned: {}, truth: {},
  latency: [], ended: false, follow: true,
};
window.view = view;  // what a test reads
const $ = (id) => document.getElementById(id);

function newEpisode(k) {
  view.episode = k; view.rows = []; view.decisions = [];
  $("episode").textContent = k;
  timeline.setData([[], [], [], []]); sims.setData([[], []]);
}

function chart(el, series, height) {
  return new uPlot({
    width: Math.max(400, el.clientWidth - 10), height, series, scales: { x: { time: false } },
    axes: [{ label: "base step" }, { size: 70 }], legend: { show: true },
  }, [[], ...series.slice(1).map(() => [])], el);
}
const dot = (stroke) => ({ stroke, width: 0, points: { show: true, size: 6, fill: stroke } });
const timeline = chart($("timeline"), [{}, { label: "decision", ...dot("#2563eb") },
  { label: "offer", ...dot("#f59e0b") }, { label: "miss", ...dot("#dc2626") }], 260);
const sims = chart($("sims"), [{}, { label: "sims", stroke: "#16a34a", width: 1.5 }], 180);

function take(stamp, line) {
  if (line.summary) { log(`run ended: ${JSON.stringify(line.summary.episodes)} episode(s)`); return; }
  if (line.episode !== undefined && line.episode !== view.episode && !line.event) newEpisode(line.episode);
  if (line.event) { event(stamp, line); return; }
  const prev = view.rows[view.rows.length - 1];
  view.rows.push(line);
  if (prev && line.preemptions > prev.preemptions) log(`step ${line.step}: edge cut (drift), re-decided`);
}

function event(stamp, e) {
  if (e.event === "decision" || e.event === "miss") {
    if (e.episode !== undefined && e.episode !== view.episode) newEpisode(e.episode);
    const d = { step: e.step, kind: e.event === "miss" ? "miss" : e.offer ? "offer" : "decision",
      before_ms: e.late_ms === undefined ? 0 : -e.late_ms, stamp, shown: Date.now() };
    view.decisions.push(d);
    if (stamp >= view.liveFrom) view.latency.push(d.shown - stamp);  // live lines, not history
    if (d.kind === "miss") log(`step ${e.step}: miss`);
    return;
  }
  if (e.event === "adopted") {
    for (const [k, v] of Object.entries(e.values)) view.learned[k] = { value: v, std: e.std[k], step: e.step };
    log(`step ${e.step}: refit adopted (${Object.entries(e.values).map(([k, v]) => `${k}=${v.toFixed(3)}`).join(", ")})`);
    return;
  }
  if (e.event === "push") { log(`step ${e.step}: push ${JSON.stringify(e.delta)}`); view.events.push(e); return; }
  if (e.event === "set") {
    view.truth[e.name] = e.value;
    log(`step ${e.step}: the plant's ${e.name} set to ${e.value}`); view.events.push(e); return;
  }
  log(`${e.event}${e.step !== undefined ? " at step " + e.step : ""}`);
  view.events.push(e);
}

function log(text) {
  const li = document.createElement("li"); li.textContent = text;
  const list = $("events"); list.appendChild(li); list.scrollTop = list.scrollHeight;
}

function render() {
  const rows = view.rows, last = rows[rows.length - 1];
  const now = performance.now(), charts = now - (view.charted || 0) >= 1000 / CHART_HZ;
  const scrub = $("scrub");
  scrub.max = Math.max(0, rows.length - 1);
  if (view.follow) scrub.value = scrub.max;
  const shown = rows[+scrub.value] || last;
  if (last) {
    $("step").textContent = last.step;
    $("return").textContent = rows.reduce((s, r) => s + r.reward, 0).toFixed(2);
    $("misses").textContent = last.misses;
    $("corrections").textContent = last.corrections;
    $("preemptions").textContent = last.preemptions;
  }
  $("decisions").textContent = view.decisions.filter((d) => d.kind !== "miss").length;
  const body = $("learned").tBodies[0];
  body.innerHTML = Object.entries(view.learned).map(([k, p]) =>
    `<tr><td>${k}</td><td>${p.value.toFixed(3)}</td><td>± ${p.std === null ? "?" : (1.96 * p.std).toFixed(3)}</td>` +
    `<td>${k in view.truth ? "plant " + view.truth[k] : ""}</td><td>step ${p.step}</td></tr>`).join("");
  if (shown) drawPlant(shown);
  if (!charts) { later(); return; }
  view.charted = now;
  const ds = view.decisions.slice(-WINDOW), rs = rows.slice(-WINDOW);
  const pick = (kind) => ds.map((d) => (d.kind === kind ? d.before_ms : null));
  timeline.setData([ds.map((d) => d.step), pick("decision"), pick("offer"), ds.map((d) => (d.kind === "miss" ? 0 : null))]);
  sims.setData([rs.map((r) => r.step), rs.map((r) => r.sims)]);
}

function later() {  // the charts' turn comes: draw once more then
  if (!view.pending) { view.pending = true; setTimeout(() => { view.pending = false; render(); }, 1000 / CHART_HZ); }
}

function drawPlant(row) {
  const c = $("plant"), g = c.getContext("2d"), s = row.state, id = (view.info || {}).plant || "";
  g.clearRect(0, 0, c.width, c.height);
  view.shown = row.step;
  if (!s) return;
  g.lineWidth = 6; g.lineCap = "round"; g.strokeStyle = "#334155"; g.fillStyle = "#334155";
  const cx = c.width / 2, cy = c.height / 2;
  if (id.startsWith("Pendulum")) {  // theta from upright, counter-clockwise
    const th = s[0], r = 90;
    g.beginPath(); g.moveTo(cx, cy); g.lineTo(cx + r * Math.sin(th), cy - r * Math.cos(th)); g.stroke();
  } else if (id.startsWith("CartPole")) {
    const x = cx + 60 * s[0], y = cy + 40;
    g.fillRect(x - 25, y - 12, 50, 24);
    g.beginPath(); g.moveTo(x, y - 12); g.lineTo(x + 90 * Math.sin(s[2]), y - 12 - 90 * Math.cos(s[2])); g.stroke();
  } else if (id.startsWith("MountainCar")) {
    const px = (x) => ((x + 1.2) / 1.8) * c.width, py = (x) => cy + 40 - 60 * Math.sin(3 * x);
    g.lineWidth = 2; g.beginPath();
    for (let x = -1.2; x <= 0.6; x += 0.02) g.lineTo(px(x), py(x));
    g.stroke(); g.beginPath(); g.arc(px(s[0]), py(s[0]) - 8, 8, 0, 2 * Math.PI); g.fill();
  } else {  // any other plant: its state's components as bars
    const n = Math.min(s.length, 32), w = c.width / n;
    g.fillStyle = "#64748b";
    s.slice(0, n).forEach((v, i) => {
      const h = Math.max(-cy, Math.min(cy, 20 * v));
      g.fillRect(i * w + 1, cy - Math.max(h, 0), w - 2, Math.abs(h));
    });
  }
  g.fillStyle = "#666"; g.font = "12px system-ui"; g.fillText(`step ${row.step}`, 8, 16);
}

function connect() {
  const params = new URLSearchParams(location.search);
  const url = new URL("ws", location.href);
  url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  if (params.get("token")) url.search = "token=" + encodeURIComponent(params.get("token"));
  const ws = new WebSocket(url);
  view.liveFrom = Infinity;  // the first batch is the history; live lines come after it
  ws.onopen = () => { $("status").textContent = "live"; };
  ws.onmessage = (m) => {
    const msg = JSON.parse(m.data);
    if (msg.info) { setup(msg.info, ws); return; }
    if (msg.ended) { view.ended = true; $("status").textContent = "run ended"; $("status").className = "ended"; return; }
    for (const [stamp, line] of msg.lines) take(stamp, line);
    if (view.liveFrom === Infinity) view.liveFrom = Date.now();
    if (!view.drawing) { view.drawing = true; requestAnimationFrame(() => { view.drawing = false; render(); }); }
  };
  ws.onclose = () => { if (!view.ended) { $("status").textContent = "disconnected"; } };
}

function setup(info, ws) {
  view.info = info;
  $("title").textContent = `anytime-mcts: ${info.plant}`;
  document.title = `anytime-mcts: ${info.plant}`;
  const box = $("controls"); box.innerHTML = "";
  if (info.controls.includes("push")) {
    const b = document.createElement("button"); b.id = "push"; b.textContent = "push";
    b.onclick = () => ws.send(JSON.stringify({ control: "push" }));
    box.appendChild(b);
  }
  for (const [name, p] of Object.entries(info.parameters || {})) {  // the plant's, not the model's
    const label = document.createElement("label"); label.textContent = `plant's ${name} `;
    const s = document.createElement("input");
    Object.assign(s, { type: "range", id: "set-" + name, min: p.min, max: p.max, step: "any", value: p.value });
    const shown = document.createElement("span"); shown.textContent = p.value;
    s.oninput = () => { shown.textContent = (+s.value).toFixed(3); };
    s.onchange = () => { s.oninput(); ws.send(JSON.stringify({ control: "set", name, value: +s.value })); };
    label.append(s, shown); box.appendChild(label);
  }
}

$("scrub").oninput = (e) => { view.follow = +e.target.value === +e.target.max; render(); };
connect();
