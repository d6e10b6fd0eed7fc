// The area editor: cameras and their floor footprints from above, areas as draggable,
// resizable rectangles assigned to camera pairs; checked and saved by the server.
"use strict";

const COLOURS = ["#3cb45a", "#c89628", "#5a78dc", "#c8505a", "#8c64c8", "#3cb4b4"];
let cameraSet = null;
let areas = [];
let view = { scale: 50, ox: 0, oz: 0 };
let drag = null;

function footprint(cam) {
  // Rays through the image border, cut with the floor (y = 0); rays that miss it stop at 15 m.
  const [[fx, , cx], [, fy, cy]] = cam.K;
  const R = cam.R, t = cam.t;
  const C = [0, 1, 2].map((i) => -(R[0][i] * t[0] + R[1][i] * t[1] + R[2][i] * t[2]));
  const [W, H] = cam.image_size;
  const border = [];
  for (let k = 0; k <= 20; k++) border.push([W * k / 20, H]);
  for (let k = 0; k <= 20; k++) border.push([W, H * (1 - k / 20)]);
  for (let k = 0; k <= 20; k++) border.push([W * (1 - k / 20), 0]);
  for (let k = 0; k <= 20; k++) border.push([0, H * k / 20]);
  const pts = [];
  for (const [u, v] of border) {
    const dc = [(u - cx) / fx, (v - cy) / fy, 1];
    const d = [0, 1, 2].map((i) => R[0][i] * dc[0] + R[1][i] * dc[1] + R[2][i] * dc[2]);
    let lam = d[1] < -1e-6 ? -C[1] / d[1] : Infinity;
    const len = Math.hypot(d[0], d[2]);
    lam = Math.min(lam, 15 / Math.max(len, 1e-6));
    pts.push([C[0] + lam * d[0], C[2] + lam * d[2]]);
  }
  return { centre: [C[0], C[2]], pts };
}

function fit() {
  const xs = [], zs = [];
  for (const cam of cameraSet.cameras) { const f = footprint(cam); xs.push(f.centre[0]); zs.push(f.centre[1]); }
  for (const a of areas) { xs.push(...a.x_range); zs.push(...a.z_range); }
  const sx = range("stage-x"), sz = range("stage-z");
  if (sx && sz) { xs.push(...sx); zs.push(...sz); }
  const [x0, x1, z0, z1] = [Math.min(...xs) - 1, Math.max(...xs) + 1, Math.min(...zs) - 1, Math.max(...zs) + 1];
  const c = $("stage-canvas");
  view.scale = Math.min(c.width / (x1 - x0), c.height / (z1 - z0));
  view.ox = x0; view.oz = z1;
}

const toPx = (x, z) => [(x - view.ox) * view.scale, (view.oz - z) * view.scale];
const toWorld = (px, py) => [px / view.scale + view.ox, view.oz - py / view.scale];
const snap = (v) => Math.round(v * 20) / 20;

function draw() {
  const c = $("stage-canvas"), g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  g.strokeStyle = "#2a2e36";
  for (let x = Math.floor(view.ox); x < view.ox + c.width / view.scale; x++) {
    const [px] = toPx(x, 0); g.beginPath(); g.moveTo(px, 0); g.lineTo(px, c.height); g.stroke();
  }
  for (let z = Math.floor(view.oz - c.height / view.scale); z <= view.oz; z++) {
    const [, py] = toPx(0, z); g.beginPath(); g.moveTo(0, py); g.lineTo(c.width, py); g.stroke();
  }
  cameraSet.cameras.forEach((cam, i) => {
    const f = footprint(cam);
    g.fillStyle = "rgba(127, 178, 255, 0.08)"; g.strokeStyle = "rgba(127, 178, 255, 0.5)";
    g.beginPath(); f.pts.forEach(([x, z], k) => { const [px, py] = toPx(x, z); k ? g.lineTo(px, py) : g.moveTo(px, py); });
    g.closePath(); g.fill(); g.stroke();
    const [px, py] = toPx(...f.centre);
    g.fillStyle = "#7fb2ff"; g.beginPath(); g.arc(px, py, 5, 0, 2 * Math.PI); g.fill();
    g.fillText(cam.name, px + 7, py - 7);
  });
  areas.forEach((a, i) => {
    const [x0, y0] = toPx(a.x_range[0], a.z_range[1]), [x1, y1] = toPx(a.x_range[1], a.z_range[0]);
    g.fillStyle = COLOURS[i % COLOURS.length] + "40"; g.strokeStyle = COLOURS[i % COLOURS.length];
    g.lineWidth = 2; g.fillRect(x0, y0, x1 - x0, y1 - y0); g.strokeRect(x0, y0, x1 - x0, y1 - y0); g.lineWidth = 1;
    g.fillStyle = g.strokeStyle; g.fillRect(x1 - 6, y1 - 6, 12, 12);
    g.fillStyle = "#e6e6e6"; g.fillText(`${a.name}: ${a.cameras.join(" + ")}`, x0 + 6, y0 + 14);
  });
}

function renderTable() {
  const body = $("area-list").tBodies[0];
  body.replaceChildren();
  const names = cameraSet.cameras.map((c) => c.name);
  areas.forEach((a, i) => {
    const tr = body.insertRow();
    tr.dataset.area = a.name;
    const name = Object.assign(document.createElement("input"), { value: a.name });
    name.onchange = () => { a.name = name.value; draw(); };
    tr.insertCell().appendChild(name);
    const cell = tr.insertCell();
    [0, 1].forEach((k) => {
      const s = document.createElement("select");
      s.className = `cam${k}`;
      names.forEach((n) => s.add(new Option(n, n, false, a.cameras[k] === n)));
      s.onchange = () => { a.cameras[k] = s.value; draw(); };
      cell.appendChild(s);
    });
    tr.insertCell().textContent = a.x_range.map((v) => v.toFixed(2)).join(" … ");
    tr.insertCell().textContent = a.z_range.map((v) => v.toFixed(2)).join(" … ");
    const del = Object.assign(document.createElement("button"), { textContent: "Remove" });
    del.onclick = () => { areas.splice(i, 1); renderTable(); draw(); };
    tr.insertCell().appendChild(del);
  });
}

function hit(px, py) {
  for (let i = areas.length - 1; i >= 0; i--) {
    const a = areas[i];
    const [x0, y0] = toPx(a.x_range[0], a.z_range[1]), [x1, y1] = toPx(a.x_range[1], a.z_range[0]);
    if (Math.abs(px - x1) < 9 && Math.abs(py - y1) < 9) return { i, mode: "resize" };
    if (px >= x0 && px <= x1 && py >= y0 && py <= y1) return { i, mode: "move" };
  }
  return null;
}

const canvas = $("stage-canvas");
function canvasXY(ev) {
  const r = canvas.getBoundingClientRect();
  return [(ev.clientX - r.left) * canvas.width / r.width, (ev.clientY - r.top) * canvas.height / r.height];
}
canvas.onmousedown = (ev) => {
  const [px, py] = canvasXY(ev);
  const h = hit(px, py);
  if (h) drag = { ...h, start: toWorld(px, py), x: [...areas[h.i].x_range], z: [...areas[h.i].z_range] };
};
canvas.onmousemove = (ev) => {
  if (!drag) return;
  const [wx, wz] = toWorld(...canvasXY(ev));
  const dx = wx - drag.start[0], dz = wz - drag.start[1];
  const a = areas[drag.i];
  if (drag.mode === "move") {
    a.x_range = drag.x.map((v) => snap(v + dx)); a.z_range = drag.z.map((v) => snap(v + dz));
  } else {  // the bottom-right corner: x max and z min
    a.x_range = [drag.x[0], Math.max(drag.x[0] + 0.1, snap(drag.x[1] + dx))];
    a.z_range = [Math.min(drag.z[1] - 0.1, snap(drag.z[0] + dz)), drag.z[1]];
  }
  draw();
};
window.onmouseup = () => { if (drag) { drag = null; renderTable(); } };

function range(id) {
  const v = $(id).value.split(",").map(Number);
  return v.length === 2 && v.every(Number.isFinite) && v[0] < v[1] ? v : null;
}

function showProblems(list) {
  $("problems").replaceChildren(...list.map((p) => Object.assign(document.createElement("li"), { textContent: p, className: "state-error" })));
}

async function check() {
  const res = await api(`/api/camera-sets/${encodeURIComponent($("set-select").value)}/areas/check`, {
    method: "POST", headers: { "Content-Type": "application/json" },
    body: JSON.stringify({ areas, stage_x: range("stage-x"), stage_z: range("stage-z") }),
  });
  const { problems } = await res.json();
  showProblems(problems);
  say(problems.length ? `${problems.length} problem(s)` : "the areas are valid");
  return problems;
}

$("check").onclick = () => check().catch((e) => say(e.message, true));
$("save").onclick = async () => {
  try {
    const problems = await check();
    if (problems.length) { say("not saved: fix the problems first", true); return; }
    await api(`/api/camera-sets/${encodeURIComponent($("set-select").value)}/areas`, {
      method: "PUT", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ areas, stage_x: range("stage-x"), stage_z: range("stage-z") }),
    });
    say(`saved ${areas.length} area(s) into camera set ${$("set-select").value}`);
  } catch (e) { say(e.message, true); }
};
$("add-area").onclick = () => {
  const names = cameraSet.cameras.map((c) => c.name);
  const z0 = areas.length ? Math.max(...areas.map((a) => a.z_range[1])) : 0;
  areas.push({ name: `area${areas.length}`, cameras: names.slice(0, 2), x_range: [0, 3], z_range: [z0, z0 + 2] });
  fit(); renderTable(); draw();
};
for (const id of ["stage-x", "stage-z"]) $(id).onchange = () => { fit(); draw(); };

async function load() {
  const sets = await (await api("/api/camera-sets")).json();
  const sel = $("set-select");
  if (!sel.options.length) sets.forEach((s) => sel.add(new Option(s, s)));
  if (!sel.value) { say("no camera sets yet: calibrate first", true); return; }
  cameraSet = await (await api(`/api/camera-sets/${encodeURIComponent(sel.value)}`)).json();
  areas = cameraSet.areas.map((a) => ({ ...a, cameras: [...a.cameras] }));
  fit(); renderTable(); draw();
}
$("set-select").onchange = load;
bindToken(load);
load().catch((e) => say(e.message, true));
