// Your own stage, step by step: each choice is checked by the console when it is made
// (app/console/stage_setup.py), and the show is made at the end from what passed. Needs common.js.
"use strict";

const SLIDERS = ["gender", "age", "muscle", "weight", "height", "proportions"];
const COUNTDOWN_S = 5;
const chosen = { cameraSet: null, cameras: [], source: null, background: false, body: null, dictionary: null };

function mark(step, ok, text = "") {
  const check = $(`ok-${step}`);
  check.textContent = ok ? `✓ ${text}` : text;
  check.className = ok ? "check" : "check bad";
  $("start").disabled = !(chosen.cameraSet && chosen.source && chosen.background && chosen.body && chosen.dictionary);
  $("start-about").textContent = $("start").disabled ? "Every step above needs its ✓." : "Ready.";
}

function fail(step, e) {
  mark(step, false, e.message);
  say(e.message, true);
}

function snapshotTiles(box, cameras) {
  box.replaceChildren(...Object.entries(cameras).map(([name, c]) => el("figure", {},
    c.snapshot ? el("img", { src: `data:image/jpeg;base64,${c.snapshot}`, alt: `camera ${name}` }) : "",
    el("figcaption", { className: c.ok === false ? "state-error" : "" },
      `${name}: ${c.ok === false ? c.error : c.size ? `${c.size[0]}x${c.size[1]}, ok` : "ok"}`))));
}

function fill(select, names, keep) {
  select.replaceChildren(...names.map((n) => el("option", { value: n, textContent: n })));
  if (keep && names.includes(keep)) select.value = keep;
}

async function loadLists() {
  const [sets, bodies, dicts, profiles] = await Promise.all(
    ["/api/camera-sets", "/api/bodies", "/api/dictionaries", "/api/profiles"].map((p) => api(p).then((r) => r.json())));
  fill($("set"), sets, $("set").value);
  fill($("body"), bodies.map((b) => b.name), $("body").value);
  fill($("dictionary"), dicts.map((d) => d.name), $("dictionary").value);
  fill($("profile"), profiles.map((p) => p.name), $("profile").value || "best");
  // Only the first time (or when the chosen set is gone): a new body or dictionary in the
  // lists must not undo the steps already taken.
  if (!sets.length) mark("cameras", false, "no camera set yet: calibrate or import one first");
  else if (!chosen.cameraSet || !sets.includes(chosen.cameraSet)) await chooseSet();
}

async function chooseSet() {
  const name = $("set").value;
  const set = await (await api(`/api/camera-sets/${encodeURIComponent(name)}`)).json();
  chosen.cameraSet = name;
  chosen.cameras = set.cameras.map((c) => c.name);
  chosen.source = null;
  chosen.background = false;
  $("set-about").textContent = set.cameras.map((c) => `${c.name} ${c.image_size[0]}x${c.image_size[1]} at ${c.fps} fps`).join(" · ");
  $("live-devices").replaceChildren(...chosen.cameras.map((c) =>
    el("label", {}, `${c} `, el("input", { id: `device-${c}`, placeholder: "device index or rtsp://...", spellcheck: false }))));
  mark("cameras", true, name);
  mark("source", false, "");
  mark("background", false, "");
}

function kind() {
  return document.querySelector("input[name=kind]:checked").value;
}

async function uploadFootage() {
  const form = new FormData();
  form.append("name", $("footage-name").value);
  form.append("camera_set", chosen.cameraSet);
  for (const f of $("footage-files").files) form.append("files", f, f.name);
  say("uploading…");
  try {
    const res = await (await api("/api/footage", { method: "POST", body: form })).json();
    chosen.source = res.source;
    snapshotTiles($("snapshots"), res.cameras);
    mark("source", true, `footage ${$("footage-name").value}`);
    say(`uploaded and checked: ${Object.keys(res.cameras).join(", ")}`);
  } catch (e) { chosen.source = null; fail("source", e); }
}

async function testLive() {
  const devices = Object.fromEntries(chosen.cameras.map((c) => [c, $(`device-${c}`).value.trim()]));
  const source = { kind: "live", devices };
  try {
    const res = await (await api("/api/sources/check", {
      method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ camera_set: chosen.cameraSet, source }),
    })).json();
    snapshotTiles($("snapshots"), res.cameras);
    const bad = Object.entries(res.cameras).filter(([, c]) => !c.ok);
    if (bad.length) throw new Error(bad.map(([n, c]) => `${n}: ${c.error}`).join("; "));
    chosen.source = source;
    mark("source", true, "live cameras answer");
  } catch (e) { chosen.source = null; fail("source", e); }
}

async function emptyStage() {
  if (!chosen.source) { fail("background", new Error("choose the footage or the cameras first")); return; }
  if (chosen.source.kind === "live") {
    for (let s = COUNTDOWN_S; s > 0; s--) {
      $("countdown").textContent = `Clear the stage now: capturing in ${s} s`;
      await new Promise((r) => setTimeout(r, 1000));
    }
    $("countdown").textContent = "capturing…";
  }
  try {
    const res = await (await api("/api/sources/background", {
      method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ camera_set: chosen.cameraSet, source: chosen.source }),
    })).json();
    chosen.source = res.source;
    chosen.background = true;
    snapshotTiles($("backgrounds"), Object.fromEntries(Object.entries(res.snapshots).map(([n, s]) => [n, { snapshot: s }])));
    mark("background", true, chosen.source.kind === "live" ? "captured" : "from the footage");
  } catch (e) { chosen.background = false; fail("background", e); }
  $("countdown").textContent = "";
}

function phenotype() {
  return Object.fromEntries(SLIDERS.map((k) => [k, Number($(`slider-${k}`).value)]));
}

let previewTimer = null;
let previewSeq = 0;
function schedulePreview() {
  clearTimeout(previewTimer);
  previewTimer = setTimeout(async () => {
    const seq = ++previewSeq;
    const query = new URLSearchParams(Object.entries(phenotype()).map(([k, v]) => [k, `${v}`]));
    say("building the body for the preview…");
    try {
      const blob = await (await api(`/api/bodies/preview?${query}`)).blob();
      if (seq !== previewSeq) return; // a newer slider position is on its way
      const img = $("body-preview");
      if (img.src.startsWith("blob:")) URL.revokeObjectURL(img.src);
      img.src = URL.createObjectURL(blob);
      img.hidden = false;
      img.dataset.loaded = "1";
      say("preview ready");
    } catch (e) { say(e.message, true); }
  }, 400);
}

async function saveBody() {
  try {
    const asset = await (await api("/api/bodies", {
      method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ name: $("body-name").value, phenotype: phenotype() }),
    })).json();
    chosen.body = asset.name;
    await loadLists();
    $("body").value = asset.name;
    mark("body", true, asset.name);
  } catch (e) { fail("body", e); }
}

function useBody() {
  if (!$("body").value) { fail("body", new Error("no body yet: make one with the sliders")); return; }
  chosen.body = $("body").value;
  mark("body", true, chosen.body);
}

function useDictionary() {
  if (!$("dictionary").value) { fail("dictionary", new Error("no dictionary yet: build one from BVH recordings")); return; }
  chosen.dictionary = $("dictionary").value;
  mark("dictionary", true, chosen.dictionary);
}

// A background job polled once a second until it ends, its progress shown on `bar`.
async function finished(job, bar) {
  bar.hidden = false;
  while (job.state === "running") {
    await new Promise((r) => setTimeout(r, 1000));
    job = await (await api(`/api/jobs/${job.id}`)).json();
    bar.value = job.progress;
  }
  return job;
}

async function buildDictionary() {
  if (!chosen.body) { fail("dictionary", new Error("choose the body first: the recordings are retargeted onto it")); return; }
  const form = new FormData();
  form.append("name", $("dict-name").value);
  form.append("body", chosen.body);
  for (const f of $("dict-files").files) form.append("files", f, f.name);
  try {
    const job = await finished(await (await api("/api/dictionaries", { method: "POST", body: form })).json(), $("dict-progress"));
    if (job.state !== "done") throw new Error(job.message || "the dictionary build failed");
    await loadLists();
    $("dictionary").value = $("dict-name").value;
    useDictionary();
  } catch (e) { fail("dictionary", e); }
}

async function checkCoverage() {
  const dictionary = chosen.dictionary || $("dictionary").value;
  if (!dictionary || !(chosen.body || $("body").value)) { say("choose the body and the dictionary first", true); return; }
  const form = new FormData();
  form.append("body", chosen.body || $("body").value);
  for (const f of $("cov-files").files) form.append("files", f, f.name);
  try {
    const r = await (await api(`/api/dictionaries/${encodeURIComponent(dictionary)}/coverage`, { method: "POST", body: form })).json();
    const rows = [...Object.entries(r.recordings), ["all", r.all]];
    $("cov-table").querySelector("tbody").replaceChildren(...rows.map(([name, f]) => el("tr", {},
      ...[name, f.frames, f.joint_cm_median.toFixed(2), f.joint_cm_p95.toFixed(2), f.joint_cm_max.toFixed(2),
        `${(100 * f.beyond_threshold_share).toFixed(1)}%`].map((v) => el("td", { textContent: `${v}` })))));
    $("cov-table").hidden = false;
    $("cov-furthest").replaceChildren(...r.furthest.slice(0, 5).map((f) =>
      el("li", { textContent: `${f.file} at ${f.time_s.toFixed(2)} s: ${f.joint_cm.toFixed(1)} cm from the nearest prototype` })));
    $("cov-histogram").src = `data:image/png;base64,${r.histogram_png}`;
    $("cov-histogram").hidden = false;
    say(`coverage of ${rows.length - 1} recording(s) against ${dictionary}`);
  } catch (e) { say(e.message, true); }
}

async function fitBody() {
  if (!chosen.body || !chosen.dictionary) { say("choose the body and its dictionary first: the fit starts from them", true); return; }
  if (!chosen.source || chosen.source.kind !== "recorded") {
    say("the fit reads recorded footage: upload footage of her walking in (step 2)", true); return;
  }
  const request = {
    name: $("fit-name").value, body: chosen.body, dictionary: chosen.dictionary, camera_set: chosen.cameraSet,
    source: chosen.source, seconds: Number($("fit-seconds").value), profile: $("profile").value || "best",
  };
  try {
    const started = await (await api("/api/bodies/fit", {
      method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(request),
    })).json();
    say("fitting the body: the estimator runs over the first seconds, then the sliders are searched…");
    const job = await finished(started, $("fit-progress"));
    if (job.state !== "done") throw new Error(job.message || "the body fit failed");
    const r = job.result;
    $("fit-result").replaceChildren(
      el("li", { textContent: `similarity per camera ${r.start_score.toFixed(3)} with ${request.body}, ` +
        `${r.fitted_score.toFixed(3)} fitted (${r.frames} posture frames); height ${r.height_m} m` }),
      ...Object.entries(r.sliders).map(([k, v]) => el("li", {
        textContent: `${k} ${v.value.toFixed(3)} (the silhouettes do not tell ${v.low.toFixed(2)}..${v.high.toFixed(2)} apart)` })));
    await loadLists();
    $("body").value = r.name;
    useBody();
    say(`body ${r.name} fitted and chosen; for the closest match, build the dictionary again for it`);
  } catch (e) { say(e.message, true); }
}

async function createAndStart() {
  const spec = {
    name: $("show-name").value, body: chosen.body, dictionary: chosen.dictionary, camera_set: chosen.cameraSet,
    profile: $("profile").value, source: chosen.source,
  };
  try {
    const show = await (await api("/api/shows", {
      method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(spec),
    })).json();
    await api(`/api/shows/${show.id}/start`, { method: "POST" });
    mark("start", true, `show ${show.id} started`);
    $("start-about").replaceChildren("Show ", el("a", { href: "/", textContent: `${show.id} runs: open the dashboard` }));
  } catch (e) { fail("start", e); }
}

$("sliders").replaceChildren(...SLIDERS.map((k) => el("label", {}, `${k} `,
  el("input", { id: `slider-${k}`, type: "range", min: 0, max: 1, step: 0.05, value: k === "gender" ? 0 : 0.5, oninput: schedulePreview }))));
$("set").onchange = () => chooseSet().catch((e) => fail("cameras", e));
for (const r of document.querySelectorAll("input[name=kind]")) {
  r.onchange = () => {
    $("recorded-form").hidden = kind() !== "recorded";
    $("live-form").hidden = kind() !== "live";
    $("background-go").textContent = kind() === "live" ? "Capture the empty stage" : "Show the empty stage";
  };
}
$("footage-upload").onclick = uploadFootage;
$("live-test").onclick = testLive;
$("background-go").onclick = emptyStage;
$("body-save").onclick = saveBody;
$("body-use").onclick = useBody;
$("dictionary-use").onclick = useDictionary;
$("dict-build").onclick = buildDictionary;
$("cov-check").onclick = checkCoverage;
$("fit-go").onclick = fitBody;
$("start").onclick = createAndStart;
bindToken(() => loadLists().catch((e) => say(e.message, true)));
loadLists().catch((e) => say(e.message, true));
