// Shared by the console's pages: the token and fetch with errors in words.
"use strict";

const $ = (id) => document.getElementById(id);

// The one way server strings reach a page: as text (textContent), never parsed as HTML.
// el("span", { className: "name" }, "cam0") builds <span class="name">cam0</span>.
function el(tag, props = {}, ...children) {
  const node = Object.assign(document.createElement(tag), props);
  node.append(...children);
  return node;
}
// The token arrives once in the URL that `vfs serve` prints (?token=...): kept in local
// storage and dropped from the address bar, so it is not bookmarked or shown on screen.
let token = (() => {
  const url = new URL(location.href);
  const given = url.searchParams.get("token");
  if (given) {
    localStorage.setItem("vfs-token", given);
    url.searchParams.delete("token");
    history.replaceState(null, "", url.pathname + url.search + url.hash);
  }
  return localStorage.getItem("vfs-token") || "";
})();

function authHeaders() {
  return token ? { Authorization: `Bearer ${token}` } : {};
}

async function api(path, options = {}) {
  const res = await fetch(path, { ...options, headers: { ...authHeaders(), ...(options.headers || {}) } });
  if (res.status === 401) {
    const box = $("token-box");
    if (box) box.hidden = false;
    throw new Error("this console needs its token");
  }
  if (!res.ok) {
    let detail = res.statusText;
    try { const body = await res.json(); detail = typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail); } catch (e) { /* not JSON */ }
    throw new Error(`${res.status}: ${detail}`);
  }
  return res;
}

function say(text, isError = false) {
  $("message").textContent = text;
  $("message").className = isError ? "error" : "";
}

function bindToken(onSaved) {
  $("token-save").onclick = () => {
    token = $("token").value.trim();
    localStorage.setItem("vfs-token", token);
    $("token-box").hidden = true;
    onSaved();
  };
}
