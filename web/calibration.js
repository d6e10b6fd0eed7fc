// The calibration page: upload, poll the job, show the report.
"use strict";

function coverageGrid(rows) {
  const t = document.createElement("table");
  t.className = "coverage";
  for (const row of rows) {
    const tr = t.insertRow();
    for (const v of row) {
      const td = tr.insertCell();
      td.style.background = `rgba(111, 220, 140, ${v})`;
      td.title = `${Math.round(v * 100)}% covered`;
    }
  }
  return t;
}

function showReport(job) {
  const r = job.result;
  $("report").hidden = false;
  const body = $("cal-cameras").tBodies[0];
  body.replaceChildren();
  $("cal-rejected").replaceChildren();
  $("cal-detections").replaceChildren();
  for (const [name, c] of Object.entries(r.cameras)) {
    const tr = body.insertRow();
    tr.dataset.camera = name;
    const posed = c.pose_rms_px !== undefined;  // not for lenses alone
    for (const v of [name, c.views_used, Object.keys(c.rejected).length, c.intrinsics_rms_px.toFixed(3),
      c.fx_fy_px.join(", "), posed ? c.pose_rms_px.toFixed(3) : "—",
      posed ? c.centre_m.map((x) => x.toFixed(3)).join(", ") : "—"]) {
      tr.insertCell().textContent = v;
    }
    tr.insertCell().appendChild(coverageGrid(c.coverage));
    for (const [why, n] of Object.entries(c.rejected_by_reason)) {
      const li = document.createElement("li");
      li.textContent = `${name}: ${n} × ${why}`;
      $("cal-rejected").appendChild(li);
    }
    const view = firstUsedView(r, Object.keys(c.rejected));
    api(`/api/calibrations/${job.id}/detections/${encodeURIComponent(name)}/${encodeURIComponent(view)}.jpg`)
      .then((res) => res.blob()).then((blob) => {
        const fig = document.createElement("figure");
        const img = document.createElement("img");
        img.src = URL.createObjectURL(blob);
        img.alt = `detection in ${name}`;
        img.dataset.loaded = "1";
        fig.append(img, Object.assign(document.createElement("figcaption"), { textContent: `${name} ${view}` }));
        $("cal-detections").appendChild(fig);
      }).catch((e) => say(e.message, true));
  }
  $("cal-graph-box").hidden = !r.shared_views;  // lenses alone share nothing
  const g = $("cal-graph").tBodies[0];
  g.replaceChildren();
  for (const [pair, n] of Object.entries(r.shared_views || {})) {
    const tr = g.insertRow();
    tr.insertCell().textContent = pair;
    const td = tr.insertCell();
    td.textContent = n === 0 ? "0 — no view in common" : `${n}`;
    if (n < 2) td.className = "state-error";
  }
}

function firstUsedView(report, rejected) {
  // The views are named by file; the report lists rejected ones, the used are the others.
  return report.views.find((v) => !rejected.includes(v)) || report.views[0];
}

async function poll(id) {
  const job = await (await api(`/api/jobs/${id}`)).json();
  $("cal-progress").value = job.progress;
  const latest = job.result && job.result.latest;
  if (job.state === "running" && latest && !poll.busy) {  // the newest detection, as it happens
    poll.busy = true;
    api(`/api/calibrations/${id}/detections/${encodeURIComponent(latest.camera)}/${encodeURIComponent(latest.view)}.jpg`)
      .then((r) => r.blob()).then((blob) => {
        const img = $("cal-live");
        img.onerror = () => { img.hidden = true; };  // never a broken image
        img.src = URL.createObjectURL(blob);
        img.hidden = false;
        $("cal-live-caption").textContent = `${latest.camera} ${latest.view}: ${latest.corners} corners`;
      }).catch(() => {}).finally(() => { poll.busy = false; });
  }
  if (job.state === "running") { setTimeout(() => poll(id), 500); return; }
  $("cal-start").disabled = false;
  $("cal-progress").hidden = true;
  if (job.state === "failed") { say(`calibration failed: ${job.message}`, true); return; }
  if (job.result.intrinsics_only) {
    say(`saved lenses ${job.result.lenses}`);
    const res = await api(`/api/calibrations/${id}/lenses.json`);
    const link = $("cal-download");
    link.href = URL.createObjectURL(await res.blob());
    link.download = `${job.result.lenses}.json`;
    link.hidden = false;
  } else {
    say(`saved camera set ${job.result.camera_set} (RMS ${job.result.rms_px} px)`);
  }
  showReport(job);
}

$("cal-start").onclick = async () => {
  const file = $("cal-file").files[0];
  if (!file) { say("choose a zip of board images first", true); return; }
  const form = new FormData();
  form.append("camera_set", $("cal-set").value);
  form.append("archive", file);
  form.append("intrinsics_only", $("cal-lenses").checked ? "true" : "false");
  $("cal-download").hidden = true;
  $("cal-start").disabled = true;
  $("cal-progress").hidden = false;
  say("detecting the board …");
  try {
    const job = await (await api("/api/calibrations", { method: "POST", body: form })).json();
    poll(job.id);
  } catch (e) {
    $("cal-start").disabled = false;
    $("cal-progress").hidden = true;
    say(e.message, true);
  }
};
async function download(link, path, filename) {
  // Through api(): the token travels in a header, not in the link.
  const res = await api(path);
  link.href = URL.createObjectURL(await res.blob());
  link.download = filename;
}

$("imp-start").onclick = async () => {
  const file = $("imp-file").files[0];
  const msg = $("imp-message");
  if (!file) { msg.textContent = "choose a camera file first"; msg.className = "error"; return; }
  const name = $("imp-set").value;
  const form = new FormData();
  form.append("file", file);
  form.append("unit", $("imp-unit").value);
  form.append("convention", $("imp-convention").value);
  $("imp-export").hidden = true;
  try {
    const set = await (await api(`/api/camera-sets/${encodeURIComponent(name)}/import`, { method: "POST", body: form })).json();
    msg.textContent = `imported camera set ${name}: ${set.cameras.map((c) => c.name).join(", ")}`;
    msg.className = "";
    await download($("imp-yml"), `/api/camera-sets/${encodeURIComponent(name)}/export.yml`, `${name}.yml`);
    await download($("imp-toml"), `/api/camera-sets/${encodeURIComponent(name)}/export.toml`, `${name}.toml`);
    $("imp-export").hidden = false;
  } catch (e) {
    msg.textContent = e.message;
    msg.className = "error";
  }
};
bindToken(() => say("token saved"));
