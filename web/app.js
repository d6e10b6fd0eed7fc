// The operator dashboard: show controls and status, camera overlays, the pose stream.
// Plain JavaScript against the REST API (/docs) and /ws/pose; no build step. Needs common.js.
"use strict";

const RUNNABLE = ["created", "stopped", "failed", "interrupted"]; // as app/console/console.py
let shows = [];
let currentId = null;
let cameraNames = [];
let cameraTiles = new Map(); // camera name -> its tile (names are never put into selectors)
const cameraBusy = {};

function fmt(v, digits = 1) {
  return v === null || v === undefined ? "–" : Number(v).toFixed(digits);
}

function fillSelect(select, items, selected) {
  select.replaceChildren(...items.map((name) => {
    const o = document.createElement("option");
    o.value = o.textContent = name;
    if (name === selected) o.selected = true;
    return o;
  }));
}

let profiles = [];

function describeProfile() {
  const p = profiles.find((x) => x.name === $("ns-profile").value);
  $("ns-profile-about").textContent = p ? `${p.name} v${p.version}: ${p.description}` : "";
}

async function loadLists() {
  const [bodies, dicts, sets, profs] = await Promise.all(
    ["/api/bodies", "/api/dictionaries", "/api/camera-sets", "/api/profiles"].map((p) => api(p).then((r) => r.json())));
  profiles = profs;
  const last = shows[0] ? shows[0].config : null;
  const lastProfile = last && profiles.some((p) => p.name === last.profile) ? last.profile : "best";
  fillSelect($("ns-profile"), profiles.map((p) => p.name), lastProfile);
  describeProfile();
  fillSelect($("ns-body"), bodies.map((a) => a.name), last && last.body);
  fillSelect($("ns-dictionary"), dicts.map((a) => a.name), last && last.dictionary);
  fillSelect($("ns-camera-set"), sets, last && last.camera_set);
  if (last && !$("ns-source").value) $("ns-source").value = JSON.stringify(last.source, null, 1);
}

async function loadShows() {
  shows = await (await api("/api/shows")).json();
  const running = shows.find((s) => s.state === "running");
  if (currentId === null || !shows.some((s) => s.id === currentId)) {
    currentId = running ? running.id : (shows[0] ? shows[0].id : null);
  }
  fillSelect($("show-select"), shows.map((s) => `${s.id}`), `${currentId}`);
  [...$("show-select").options].forEach((o, i) => { o.textContent = `#${shows[i].id} ${shows[i].name} (${shows[i].state})`; });
}

function renderStatus(show) {
  const live = show.live;
  $("st-state").textContent = show.state + (show.error ? ` — ${show.error}` : "");
  // Starting: what it does now and how far (loading, index, warming up the kernels).
  const starting = live && live.state === "starting" && live.starting;
  $("starting").hidden = !starting;
  if (starting) {
    $("st-progress").value = starting.percent;
    $("st-step").textContent = `${starting.step} (${fmt(starting.percent, 0)}%)`;
  }
  $("st-frames").textContent = (live ? live.frames : show.frames) +
    (live && live.first_frame_s !== null ? ` (the first ${fmt(live.first_frame_s)} s after Start)` : "");
  $("st-fps").textContent = live ? fmt(live.fps) : "–";
  $("st-every").textContent = live
    ? `${live.posture_every}` + (live.posture_every !== live.posture_every_target ? ` (asked ${live.posture_every_target}: behind)` : "")
      + (live.late_postures ? ` · ${live.late_postures} fits late` : "")
    : show.config.posture_every;
  const prof = live ? live.profile : { name: show.config.profile, version: show.config.profile_version };
  $("st-profile").textContent = prof.name ? prof.name + (prof.version ? ` v${prof.version}` : "") : "–";
  $("st-skipped").textContent = live ? `${live.skipped}` : "–";
  const outs = live ? live.outputs : (show.config.outputs || []);
  $("st-outputs").textContent = outs.length
    ? outs.map((o) => `${o.protocol} ${o.host}:${o.port}` + (o.sent !== undefined ? ` (${o.sent} sent, ${o.errors} errors)` : "")).join(" · ")
    : "none";
  $("st-latency").textContent = live ? `${fmt(live.latency_ms.p50)} / ${fmt(live.latency_ms.p99)} ms (p50/p99)` : "–";
  $("st-send").textContent = live ? `${fmt(live.capture_to_send_ms.p50)} / ${fmt(live.capture_to_send_ms.p99)} ms` : "–";
  $("st-position").textContent = live && live.position ? live.position.map((v) => v.toFixed(2)).join(", ") : "–";
  $("st-area").textContent = live && live.area ? live.area : "–";
  $("st-clients").textContent = live ? live.stream_clients : "–";
  $("st-posture").textContent = live ? fmt(live.posture_ms_p50) : "–";
  // A show that ended runs again with the same settings, as the next take of its record.
  $("start").disabled = !RUNNABLE.includes(show.state);
  $("start").textContent = show.state === "created" ? "Start" : "Run again";
  $("stop").disabled = show.state !== "running" && show.state !== "starting";
  renderCameras(live ? live.cameras : []);
}

function renderCameras(cams) {
  const names = cams.map((c) => c.name);
  if (names.join("\u0000") !== cameraNames.join("\u0000")) {
    cameraNames = names;
    cameraTiles = new Map();
    $("cameras").replaceChildren(...cams.map((c) => {
      const caption = el("figcaption", { className: "caption" },
        el("span", { className: "name" }, c.name), el("span", { className: "state" }), el("span", { className: "stats" }));
      const tile = el("figure", { className: "camera" },
        el("img", { alt: `camera ${c.name} with the estimated silhouette` }), caption);
      tile.dataset.camera = c.name;
      cameraTiles.set(c.name, tile);
      return tile;
    }));
  }
  for (const c of cams) {
    const tile = cameraTiles.get(c.name);
    const st = tile.querySelector(".state");
    st.textContent = c.state;
    st.className = `state state-${c.state}`;
    tile.querySelector(".stats").textContent =
      `${fmt(c.fps)} fps · dropped ${c.dropped} · late ${c.late} · unmatched ${c.unmatched}` +
      (c.skew_ms !== null ? ` · skew ${fmt(c.skew_ms, 1)} ms` : "") +
      (c.score !== null ? ` · score ${fmt(c.score, 2)}` : "") +
      (c.bumped ? ` · moved ${fmt(c.bump_px, 1)} px` : "");
    let fix = tile.querySelector(".recover");
    if (c.bumped && !fix) {
      fix = Object.assign(document.createElement("button"), { className: "recover halt", textContent: "Recover pose" });
      fix.onclick = async () => {
        try {
          const r = await (await api(`/api/cameras/${encodeURIComponent(c.name)}/recover`, { method: "POST" })).json();
          say(`${r.camera}: turned ${r.turn_deg} deg, ${r.note}`);
        } catch (e) { say(e.message, true); }
      };
      tile.querySelector(".caption").appendChild(fix);
    } else if (!c.bumped && fix) {
      fix.remove();
    }
  }
}

async function refreshImages() {
  for (const name of cameraNames) {
    if (cameraBusy[name]) continue;
    cameraBusy[name] = true;
    api(`/api/cameras/${encodeURIComponent(name)}/frame.jpg`).then((r) => r.blob()).then((blob) => {
      const tile = cameraTiles.get(name);
      const img = tile && tile.querySelector("img");
      if (!img) return;
      const old = img.src;
      img.src = URL.createObjectURL(blob);
      img.dataset.loaded = "1";
      if (old.startsWith("blob:")) URL.revokeObjectURL(old);
    }).catch(() => { /* no frame yet */ }).finally(() => { cameraBusy[name] = false; });
  }
}

async function refreshStatus() {
  try {
    const health = await (await api("/api/health")).json();
    $("health").textContent = health.show_running ? `show ${health.show_running} running` : "idle";
    $("health").className = health.show_running ? "pill ok" : "pill"; // green only while a show runs
    if (health.viewer_port) {
      // Through the console: the token sets the 3D view's cookie once and leaves the URL.
      $("viewer-link").href = token ? `/viewer/?access_token=${encodeURIComponent(token)}` : "/viewer/";
      $("viewer-link").hidden = false;
    }
    await loadShows();
    if (currentId !== null) renderStatus(await (await api(`/api/shows/${currentId}`)).json());
  } catch (e) {
    $("health").textContent = "disconnected";
    $("health").className = "pill bad";
    say(e.message, true);
  }
}

async function control(action) {
  if (currentId === null) return;
  try {
    const show = await (await api(`/api/shows/${currentId}/${action}`, { method: "POST" })).json();
    say(`show ${show.id}: ${show.state}`);
    renderStatus(show);
  } catch (e) { say(e.message, true); }
}

// "vmc host:port, livelink host:port" -> [{protocol, host, port}]; the server checks each field.
function parseOutputs(text) {
  return text.split(",").map((s) => s.trim()).filter((s) => s).map((item) => {
    const [protocol, address = ""] = item.split(/\s+/, 2);
    const at = address.lastIndexOf(":");
    const defaults = { vmc: 39539, livelink: 54321 };
    return at < 0
      ? { protocol, host: address, port: defaults[protocol] || 0 }
      : { protocol, host: address.slice(0, at), port: Number(address.slice(at + 1)) };
  });
}

async function createShow() {
  let source;
  try { source = JSON.parse($("ns-source").value); } catch (e) { say(`source is not JSON: ${e.message}`, true); return; }
  const spec = {
    name: $("ns-name").value, body: $("ns-body").value, dictionary: $("ns-dictionary").value,
    camera_set: $("ns-camera-set").value, profile: $("ns-profile").value,
    posture_every: Number($("ns-every").value), max_posture_every: Number($("ns-max-every").value), source,
    posture_wait_ms: $("ns-posture-wait").value ? Number($("ns-posture-wait").value) : null,
    outputs: parseOutputs($("ns-outputs").value),
  };
  try {
    const show = await (await api("/api/shows", {
      method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(spec),
    })).json();
    currentId = show.id;
    say(`created show ${show.id}`);
    await refreshStatus();
  } catch (e) { say(e.message, true); }
}

// ------------------------------------------------------------------ export
// Download links of the chosen show, take and time range (the server names the files).
async function loadTakes() {
  if (currentId === null) return;
  const spans = await (await api(`/api/shows/${currentId}/takes`)).json();
  const keep = $("ex-take").value;
  $("ex-take").replaceChildren(...spans.map((s) => el("option", {
    value: `${s.take}`, textContent: `take ${s.take}: ${fmt(s.start_s, 2)}–${fmt(s.end_s, 2)} s, ${s.records} frames`,
  })));
  if (spans.some((s) => `${s.take}` === keep)) $("ex-take").value = keep;
  exportLinks();
}

function exportLinks() {
  const common = new URLSearchParams();
  if ($("ex-take").value !== "") common.set("take", $("ex-take").value);
  if ($("ex-start").value !== "") common.set("start_s", $("ex-start").value);
  if ($("ex-end").value !== "") common.set("end_s", $("ex-end").value);
  if (token) common.set("access_token", token); // a download cannot send the header
  const bvh = new URLSearchParams(common);
  if ($("ex-fps").value !== "") bvh.set("fps", $("ex-fps").value);
  bvh.set("unit", $("ex-unit").value);
  const base = `/api/shows/${currentId}`;
  $("ex-bvh").href = `${base}/motion.bvh?${bvh}`;
  $("ex-jsonl").href = `${base}/motion.jsonl?${common}`;
  $("ex-glb").href = `${base}/motion.glb?${common}`;
}

// ------------------------------------------------------------------ health
// Small live plots (uPlot, served with the app) of the last minutes, and the alarms.
const PALETTE = ["#4cc9f0", "#f9c74f", "#90be6d", "#f8961e", "#b5179e", "#43aa8b"];
const plots = {}; // panel -> { chart, key } (key: the series it was built for)

function plotSeries(history) {
  const cams = history.length ? Object.keys(history[history.length - 1].cameras) : [];
  const xs = history.map((h) => h.t);
  const cam = (name, field) => history.map((h) => (h.cameras[name] ? h.cameras[name][field] : null));
  return {
    rate: { labels: ["show", ...cams], data: [xs, history.map((h) => h.fps), ...cams.map((c) => cam(c, "fps"))] },
    latency: { labels: ["capture → send"], data: [xs, history.map((h) => h.send_p50_ms)] },
    drops: {
      labels: cams.flatMap((c) => [`${c} dropped`, `${c} late`]),
      data: [xs, ...cams.flatMap((c) => [cam(c, "dropped_per_s"), cam(c, "late_per_s")])],
    },
    score: { labels: ["mean of the cameras"], data: [xs, history.map((h) => h.score)] },
  };
}

function drawPlot(panel, labels, data) {
  const key = labels.join("\u0000");
  const box = $(`plot-${panel}`);
  if (!plots[panel] || plots[panel].key !== key) {
    if (plots[panel]) plots[panel].chart.destroy();
    const opts = {
      width: Math.max(260, box.clientWidth || 400), height: 140,
      scales: { x: { time: true } },
      axes: [{ stroke: "#aaa", grid: { stroke: "#2a2a2a" } }, { stroke: "#aaa", grid: { stroke: "#2a2a2a" } }],
      series: [{}, ...labels.map((label, i) => ({ label, stroke: PALETTE[i % PALETTE.length], width: 1.5 }))],
    };
    plots[panel] = { chart: new uPlot(opts, data, box), key };
  } else {
    plots[panel].chart.setData(data);
  }
}

async function refreshHealth() {
  if (currentId === null || typeof uPlot === "undefined") return;
  const health = await (await api(`/api/shows/${currentId}/health`)).json();
  if (health.history.length) {
    const series = plotSeries(health.history);
    for (const [panel, s] of Object.entries(series)) drawPlot(panel, s.labels, s.data);
  }
  const alarms = health.alarms;
  $("alarms").replaceChildren(...(alarms.length
    ? alarms.map((a) => el("li", { className: a.level, textContent: a.message }))
    : [el("li", { className: "ok", textContent: health.history.length ? "no alarms" : "no show on the stage" })]));
  for (const fig of document.querySelectorAll(".plot")) {
    const here = alarms.filter((a) => a.panel === fig.dataset.panel);
    fig.className = `plot ${here.some((a) => a.level === "red") ? "red" : here.length ? "amber" : ""}`;
  }
}

// ------------------------------------------------------------------ pose stream
// Rate and latency over the messages of the last STREAM_WINDOW_S seconds only: a stopped
// show's last figures must not stay on the panel.
const STREAM_WINDOW_S = 3;
const stream = { count: 0, times: [], latency: [], open: false };

function connectStream() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const query = token ? `?access_token=${encodeURIComponent(token)}` : "";
  const ws = new WebSocket(`${proto}://${location.host}/ws/pose${query}`);
  ws.onopen = () => { stream.open = true; };
  ws.onclose = () => { stream.open = false; $("ws-state").textContent = "closed (retrying)"; setTimeout(connectStream, 2000); };
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.type === "hello") {
      $("ws-skeleton").textContent = `${msg.skeleton.joints.length} joints, show ${msg.show}, ${msg.units}, up ${msg.axes.up}`;
      return;
    }
    if (msg.type === "take") {
      $("ws-take").textContent = `take ${msg.take} (run ${msg.run + 1}) of show ${msg.show}`;
      return;
    }
    const now = Date.now() / 1000;
    stream.count += 1;
    stream.times.push(now);
    stream.latency.push(now - msg.capture_ts);
    if (stream.times.length > 200) { stream.times.shift(); stream.latency.shift(); }
    $("ws-count").textContent = stream.count;
    $("ws-frame").textContent = msg.frame;
    $("ws-score").textContent = fmt(msg.score, 3);
  };
}

setInterval(() => {
  const now = Date.now() / 1000;
  while (stream.times.length && stream.times[0] < now - STREAM_WINDOW_S) { stream.times.shift(); stream.latency.shift(); }
  const t = stream.times;
  if (stream.open) $("ws-state").textContent = t.length ? "open, receiving" : "open, no frames (no show running)";
  $("ws-rate").textContent = t.length > 1 ? `${fmt((t.length - 1) / (t[t.length - 1] - t[0]))} messages/s` : "–";
  if (stream.latency.length) {
    const sorted = [...stream.latency].sort((a, b) => a - b);
    $("ws-latency").textContent = `${fmt(sorted[Math.floor(sorted.length / 2)] * 1000)} ms (p50)`;
  } else {
    $("ws-latency").textContent = "–";
  }
}, 500);

$("start").onclick = () => control("start");
$("stop").onclick = () => control("stop");
$("show-select").onchange = (e) => {
  currentId = Number(e.target.value);
  refreshStatus();
  if ($("export").open) loadTakes().catch((err) => say(err.message, true));
};
$("export").ontoggle = () => { if ($("export").open) loadTakes().catch((e) => say(e.message, true)); };
for (const id of ["ex-take", "ex-start", "ex-end", "ex-fps", "ex-unit"]) $(id).oninput = exportLinks;
$("ex-take").onchange = exportLinks;
$("ex-unit").onchange = exportLinks;
$("ns-create").onclick = createShow;
$("ns-profile").onchange = describeProfile;
$("new-show").ontoggle = () => loadLists().catch((e) => say(e.message, true));
bindToken(refreshStatus);

refreshStatus();
connectStream();
setInterval(refreshStatus, 1000);
setInterval(refreshImages, 200);
setInterval(() => refreshHealth().catch((e) => say(e.message, true)), 2000);
