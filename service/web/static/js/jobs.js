// The job list: this key's jobs, newest first (GET /v1/jobs), with state, a thumbnail
// (the turntable.png or preview.png artifact when there is one) and timings. Refreshes
// while any job on the page is queued or running.

import { fetchBlob, getJson } from "./api.js";
import { IN_FLIGHT, el, fmtSeconds, fmtTime, jobSeconds, setupHeader, showError,
         stateBadge } from "./ui.js";

const PAGE = 20;
const REFRESH_MS = 2000;
const THUMBS = ["turntable.png", "preview.png"];
const thumbCache = new Map(); // job id -> object URL (or null: none)
let offset = 0;
let timer = null;

async function thumbnail(job) {
  if (IN_FLIGHT.has(job.state)) return null;
  if (!thumbCache.has(job.id)) {
    const arts = (await getJson(`/v1/jobs/${job.id}/artifacts`)).items;
    const pick = THUMBS.map((n) => arts.find((a) => a.name === n)).find(Boolean);
    thumbCache.set(job.id, pick ? URL.createObjectURL(await fetchBlob(pick.url)) : null);
  }
  return thumbCache.get(job.id);
}

function jobItem(job) {
  const thumb = el("div", { class: "thumb", "aria-hidden": "true" });
  thumbnail(job).then((src) => {
    if (src) thumb.replaceChildren(el("img", { src, alt: "", loading: "lazy" }));
  }).catch(() => {});
  const when = job.finished_at ? `finished ${fmtTime(job.finished_at)}` : `created ${fmtTime(job.created_at)}`;
  const progress = IN_FLIGHT.has(job.state)
    ? el("span", {}, ` · ${job.stage || "waiting"} · ${Math.round(job.progress * 100)} %`) : null;
  return el("li", { class: "job-item", dataset: { jobId: job.id, state: job.state } },
    thumb,
    el("div", { class: "job-text" },
      el("a", { href: `/jobs/${job.id}`, class: "job-link" }, el("code", {}, job.id.slice(0, 12)),
         ` ${job.kind}`),
      el("p", {}, stateBadge(job.state), progress),
      el("p", { class: "small" }, when, ` · wall time ${fmtSeconds(jobSeconds(job))}`),
      job.error && job.state !== "succeeded"
        ? el("p", { class: "small error-message" }, `${job.error.code}: ${job.error.message}`) : null,
    ));
}

async function load() {
  clearTimeout(timer);
  let page;
  try {
    page = await getJson(`/v1/jobs?offset=${offset}&limit=${PAGE}`);
  } catch (err) {
    showError(document.getElementById("jobs-error"), err);
    return;
  }
  document.getElementById("jobs-error").hidden = true;
  const list = document.getElementById("job-list");
  list.replaceChildren(...page.items.map(jobItem));
  document.getElementById("jobs-summary").textContent = page.total
    ? `${page.total} job${page.total === 1 ? "" : "s"}; showing ${offset + 1}–${offset + page.items.length}`
    : "No jobs yet: upload a video to start one.";
  document.getElementById("older").hidden = page.next_offset === null;
  document.getElementById("newer").hidden = offset === 0;
  if (page.items.some((j) => IN_FLIGHT.has(j.state))) timer = setTimeout(load, REFRESH_MS);
}

setupHeader("jobs");
document.getElementById("older").addEventListener("click", () => { offset += PAGE; load(); });
document.getElementById("newer").addEventListener("click", () => {
  offset = Math.max(0, offset - PAGE);
  load();
});
load();
