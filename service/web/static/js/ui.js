// What every page shares: the API key field in the header, the error box, small DOM and
// formatting helpers.

import { apiKey, setApiKey } from "./api.js";

/** document.createElement with attributes/properties and children. */
export function el(tag, props = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(props)) {
    if (v === undefined || v === null || v === false) continue;
    if (k === "class") node.className = v;
    else if (k === "dataset") Object.assign(node.dataset, v);
    else if (k.startsWith("on")) node.addEventListener(k.slice(2), v);
    else if (k in node && typeof v !== "string") node[k] = v;
    else node.setAttribute(k, v === true ? "" : v);
  }
  node.append(...children.flat().filter((c) => c !== null && c !== undefined));
  return node;
}

/**
 * Fill the page's <header id="site-header">: the name, the navigation (current page marked)
 * and the API key form (stored in localStorage, sent as a bearer token).
 */
export function setupHeader(current) {
  const header = document.getElementById("site-header");
  const link = (href, text, name) =>
    el("a", { href, "aria-current": current === name ? "page" : null }, text);
  const input = el("input", { id: "api-key", type: "password", autocomplete: "off",
                              placeholder: "dpl_…", spellcheck: "false" });
  const status = el("span", { id: "key-status", role: "status" });
  const form = el("form", { id: "key-form" },
    el("label", { for: "api-key" }, "API key (only where the service needs one)"),
    el("div", { class: "row" }, input,
       el("button", { type: "submit" }, "Save"),
       el("button", { type: "button", dataset: { clear: "" } }, "Clear"), status));
  header.replaceChildren(
    el("a", { class: "brand", href: "/" }, "Doppel"),
    el("nav", { "aria-label": "main" }, link("/", "Upload", "upload"), link("/jobs", "Jobs", "jobs")),
    el("details", { id: "key-panel" }, el("summary", {}, "API key"), form),
  );
  const show = () => { status.textContent = apiKey() ? "key saved" : "no key"; };
  input.value = apiKey();
  show();
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    setApiKey(input.value.trim());
    show();
  });
  form.querySelector("[data-clear]").addEventListener("click", () => {
    input.value = "";
    setApiKey("");
    show();
  });
}

/** Open the key panel (after a 401), so the user sees where the key goes. */
export function askForKey() {
  const d = document.getElementById("key-panel");
  if (d) d.open = true;
}

/** Show an ApiError (or any Error) in `box` in plain words: message, hint, code. */
export function showError(box, err, extra = null) {
  box.replaceChildren(...[
    el("p", { class: "error-message" }, err.message || String(err)),
    err.hint ? el("p", { class: "error-hint" }, err.hint) : null,
    el("p", { class: "error-code" }, "error code: ", el("code", {}, err.code || "error")),
    extra,
  ].filter(Boolean));
  box.hidden = false;
  if (err.code === "unauthorized") askForKey();
}

export function fmtBytes(n) {
  if (n < 1024) return `${n} B`;
  if (n < 1024 ** 2) return `${(n / 1024).toFixed(1)} KiB`;
  if (n < 1024 ** 3) return `${(n / 1024 ** 2).toFixed(1)} MiB`;
  return `${(n / 1024 ** 3).toFixed(2)} GiB`;
}

/** seconds -> "42 s", "3 min 5 s", "1 h 2 min". */
export function fmtSeconds(s) {
  if (s === null || s === undefined || !isFinite(s)) return "–";
  s = Math.max(0, Math.round(s));
  if (s < 60) return `${s} s`;
  if (s < 3600) return `${Math.floor(s / 60)} min ${s % 60} s`;
  return `${Math.floor(s / 3600)} h ${Math.floor((s % 3600) / 60)} min`;
}

export function fmtTime(iso) {
  return iso ? new Date(iso).toLocaleString() : "–";
}

/** Wall time of a job: start to end (or to now while running), seconds. */
export function jobSeconds(job) {
  if (!job.started_at) return null;
  const end = job.finished_at ? new Date(job.finished_at) : new Date();
  return (end - new Date(job.started_at)) / 1000;
}

export const IN_FLIGHT = new Set(["queued", "running"]);

export function stateBadge(state) {
  return el("span", { class: `badge state-${state}` }, state);
}
