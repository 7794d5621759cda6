// The job page: polls GET /v1/jobs/{id} (the API a program uses) for state, stage,
// progress and ETA; shows a failure's message and hint; cancels; and once the job has
// succeeded shows the avatar, the overlay video, the metrics and every artifact.

import { download, fetchBlob, getJson, request } from "./api.js";
import { IN_FLIGHT, el, fmtBytes, fmtSeconds, fmtTime, jobSeconds, setupHeader,
         showError } from "./ui.js";

const POLL_MS = 1000;
const jobId = decodeURIComponent(location.pathname.split("/").filter(Boolean).pop());
const $ = (id) => document.getElementById(id);
let resultShown = false;

function renderJob(job) {
  document.title = `Doppel · job ${job.id.slice(0, 8)} · ${job.state}`;
  const badge = $("job-state");
  badge.textContent = job.state;
  badge.className = `badge state-${job.state}`;
  badge.dataset.state = job.state;
  $("job-stage").textContent = job.stage && job.state !== "succeeded" ? `stage: ${job.stage}` : "";
  $("job-progress").value = job.progress;
  const parts = [`${Math.round(job.progress * 100)} % done`];
  if (job.state === "running" && job.stage) {
    parts.push(`${job.stage} ${Math.round(job.stage_progress * 100)} %`);
  }
  if (IN_FLIGHT.has(job.state) && job.eta_s !== null) parts.push(`about ${fmtSeconds(job.eta_s)} left`);
  if (job.state === "queued") parts.push("waiting for a worker");
  $("job-progress-text").textContent = parts.join(" · ");

  const times = [["kind", job.kind], ["created", fmtTime(job.created_at)],
                 ["started", fmtTime(job.started_at)], ["finished", fmtTime(job.finished_at)],
                 ["wall time", fmtSeconds(jobSeconds(job))]];
  if (job.worker) times.push(["worker", job.worker]);
  $("job-times").replaceChildren(...times.flatMap(([k, v]) => [el("dt", {}, k), el("dd", {}, v)]));

  $("cancel").hidden = !IN_FLIGHT.has(job.state);
  if (job.error && job.state !== "succeeded") {
    showError($("job-error"), job.error);
  } else {
    $("job-error").hidden = true;
  }
  const warnings = $("job-warnings");
  warnings.hidden = job.warnings.length === 0;
  warnings.replaceChildren(...job.warnings.map((w) => el("li", {}, w)));
}

async function poll() {
  let job;
  try {
    job = await getJson(`/v1/jobs/${encodeURIComponent(jobId)}`);
  } catch (err) {
    showError($("job-error"), err);
    if (err.status === 0 || err.status >= 500) setTimeout(poll, POLL_MS * 3);
    return;
  }
  renderJob(job);
  if (IN_FLIGHT.has(job.state)) {
    setTimeout(poll, POLL_MS);
  } else if (!resultShown) {
    resultShown = true;
    showResult(job).catch((err) => showError($("job-error"), err));
  }
}

async function cancel() {
  $("cancel").disabled = true;
  try {
    renderJob(await getJson(`/v1/jobs/${encodeURIComponent(jobId)}/cancel`, { method: "POST" }));
  } catch (err) {
    showError($("job-error"), err);
  } finally {
    $("cancel").disabled = false;
  }
}

/** metrics: the job's headline numbers (worker/runner.py headline) as table rows. */
function metricRows(metrics) {
  const rows = [];
  const labels = {
    frames: "frames used", detection_rate: "person found in (share of frames)",
    keypoint_error_px: "how far the body's joints land from the person's, mean (px)",
    iou_held_out: "outline match on frames the shape did not see (0-1)",
    iou_refined: "outline match after the per-frame fit (0-1)", total_wall_s: "total time (s)",
  };
  for (const [k, v] of Object.entries(metrics)) {
    if (k === "stage_wall_s") {
      for (const [stage, s] of Object.entries(v)) rows.push([`${stage} (s)`, s]);
    } else if (typeof v !== "object") {
      rows.push([labels[k] || k, v]);
    }
  }
  return rows.map(([k, v]) => el("tr", {}, el("th", { scope: "row" }, k),
                                 el("td", {}, typeof v === "number" ? fmtNumber(v) : String(v))));
}

/** per_view (a multi-view job's headline): one row per camera, the held-out ones marked. */
function perViewRows(perView) {
  const cell = (v) => el("td", {}, v === null || v === undefined ? "–" : fmtNumber(v));
  return Object.entries(perView).map(([name, s]) => el(
    "tr", { class: s.held_out ? "held-out" : "", dataset: { view: name } },
    el("th", { scope: "row" }, name), el("td", {}, s.held_out ? "held out" : "fit"),
    cell(s.mask_iou), cell(s.keypoint_error_px), cell(s.keypoint_error_px_median),
    cell(s.reprojection_px_median)));
}

/** 4 significant digits at most, no trailing zeros: 26.703 -> "26.7", 0.58612 -> "0.5861". */
function fmtNumber(v) {
  return Number.isInteger(v) ? String(v) : String(+v.toPrecision(4));
}

// the avatar's formats (job option `formats`), shown first with the tools that open them:
// one person's avatar.glb, avatar.fbx, motion.bvh, avatar.vrm; a multi_person job's
// person_<k>.glb, .fbx, .bvh, .vrm for each person k (and scene.glb with everybody)
const FORMATS = {
  glb: "glTF 2.0: Blender, three.js, Babylon.js, Godot, Windows 3D Viewer",
  fbx: "FBX: Blender, Unity, Unreal Engine, Maya, 3ds Max, MotionBuilder",
  bvh: "BVH motion: Blender, MotionBuilder, Maya, Cascadeur",
  vrm: "VRM 1.0: VSeeFace, VRoid Hub, Warudo, three-vrm, UniVRM (Unity)",
};
const FORMAT_FILE = /^(?:avatar\.(glb|fbx|vrm)|motion\.(bvh)|scene\.(glb)|person_(\d+)\.(glb|fbx|bvh|vrm))$/;

/** The format of an avatar file and its sort key (person, then format), or null. */
function formatOf(name) {
  const m = FORMAT_FILE.exec(name);
  if (!m) return null;
  const ext = m[1] || m[2] || m[3] || m[5];
  const person = m[4] === undefined ? (m[3] ? 1e6 : -1) : Number(m[4]);
  return { ext, order: person * 10 + Object.keys(FORMATS).indexOf(ext) };
}

function downloadButton(a) {
  const status = el("span", { class: "small", role: "status" });
  const button = el("button", {
    type: "button", class: "download", dataset: { artifact: a.name },
    onclick: async () => {
      button.disabled = true;
      status.textContent = "downloading…";
      try {
        await download(a.url, a.name);
        status.textContent = "";
      } catch (err) {
        status.textContent = `failed: ${err.message}`;
      } finally {
        button.disabled = false;
      }
    },
  }, `Download ${a.name}`);
  const format = formatOf(a.name);
  const note = format
    ? el("span", { class: "small format-note", dataset: { format: a.name } }, ` ${FORMATS[format.ext]}.`)
    : "";
  return el("li", {}, button, el("span", { class: "small" }, ` ${a.media_type}, ${fmtBytes(a.size)}`),
            note, status);
}

async function showResult(job) {
  const arts = (await getJson(`/v1/jobs/${encodeURIComponent(jobId)}/artifacts`)).items;
  if (!arts.length && job.state !== "succeeded") return;
  $("result").hidden = false;
  $("metrics").tBodies[0].replaceChildren(...metricRows(job.metrics));
  if (job.metrics.per_view) {
    $("per-view").tBodies[0].replaceChildren(...perViewRows(job.metrics.per_view));
    $("per-view-card").hidden = false;
  }
  const first = (a) => (formatOf(a.name) ? formatOf(a.name).order : 1e9);
  $("downloads").replaceChildren(...[...arts].sort((a, b) => first(a) - first(b)).map(downloadButton));
  const byName = Object.fromEntries(arts.map((a) => [a.name, a]));
  if (byName["overlay.mp4"]) showVideo(byName["overlay.mp4"]);
  // one person's avatar, or a multi_person job's scene with everyone, and a picker for
  // each person's own person_<k>.glb (also among the downloads)
  const model = byName["avatar.glb"] || byName["scene.glb"];
  if (model) await showViewer(model);
  else $("viewer").replaceChildren(el("p", { class: "small" }, "this job made no avatar"));
  if (!byName["avatar.glb"] && byName["scene.glb"]) showPicker(arts);
}

/** The buttons that choose what the viewer shows: everyone (scene.glb) or one person. */
function showPicker(arts) {
  const people = arts.filter((a) => /^person_\d+\.glb$/.test(a.name))
    .sort((a, b) => parseInt(a.name.slice(7), 10) - parseInt(b.name.slice(7), 10));
  const choices = [[arts.find((a) => a.name === "scene.glb"), "Everyone"],
                   ...people.map((a) => [a, `Person ${parseInt(a.name.slice(7), 10) + 1}`])];
  const buttons = choices.map(([a, label]) => el("button", {
    type: "button", dataset: { artifact: a.name }, "aria-pressed": String(a.name === "scene.glb"),
    onclick: async () => {
      if (buttons.some((b) => b.disabled)) return;
      for (const b of buttons) {
        b.disabled = true;
        b.setAttribute("aria-pressed", String(b.dataset.artifact === a.name));
      }
      try {
        await showViewer(a);
      } finally {
        for (const b of buttons) b.disabled = false;
      }
    },
  }, label));
  const picker = $("person-picker");
  picker.replaceChildren(...buttons);
  picker.hidden = false;
}

async function showVideo(art) {
  const video = $("overlay");
  video.addEventListener("error", () => {
    $("overlay-card").append(el("p", { class: "error-message" }, "this browser cannot play the overlay video"));
  });
  video.src = URL.createObjectURL(await fetchBlob(art.url));
  $("overlay-card").hidden = false;
}

// the viewer's switches, wired once; they act on whichever model is shown
const view = { current: null, texture: true, wireframe: false, wired: false };

function toggle(button, key, apply) {
  button.setAttribute("aria-pressed", String(view[key]));
  button.disabled = false;
  button.addEventListener("click", () => {
    view[key] = !view[key];
    if (view.current) apply(view.current, view[key]);
    button.setAttribute("aria-pressed", String(view[key]));
  });
}

function wireControls() {
  view.wired = true;
  const play = $("play");
  play.addEventListener("click", () => {
    const v = view.current;
    if (!v || !v.hasAnimation) return;
    v.setPlaying(!v.playing);
    play.textContent = v.playing ? "Pause" : "Play";
    play.setAttribute("aria-pressed", String(v.playing));
  });
  toggle($("texture"), "texture", (v, on) => v.setTexture(on));
  toggle($("wireframe"), "wireframe", (v, on) => v.setWireframe(on));
  $("reset-view").disabled = false;
  $("reset-view").addEventListener("click", () => view.current && view.current.resetView());
}

async function showViewer(art) {
  const box = $("viewer");
  const status = $("viewer-status");
  box.dataset.state = "loading";
  box.dataset.artifact = art.name;
  status.textContent = `loading the avatar (${fmtBytes(art.size)})…`;
  const glb = await (await request(art.url)).arrayBuffer();
  let v;
  try {
    const { showAvatar } = await import("./viewer.js");
    if (view.current) view.current.dispose();
    view.current = null;
    v = await showAvatar(box, glb);
  } catch (err) {
    box.dataset.state = "failed";
    status.textContent = `the avatar could not be shown: ${err.message || err}`;
    return;
  }
  view.current = v;
  if (!view.wired) wireControls();
  const play = $("play");
  play.disabled = !v.hasAnimation;
  play.textContent = "Play";
  play.setAttribute("aria-pressed", "false");
  if (!view.texture) v.setTexture(false);
  if (view.wireframe) v.setWireframe(true);
  box.viewer = v; // the viewer's controls, for scripts (and the browser tests)
  box.dataset.expressions = String(v.expressions.length);
  box.dataset.state = "ready";
  status.textContent = `${v.vertices} vertices` +
    (v.hasAnimation ? `, ${v.duration.toFixed(1)} s of captured motion` : ", no animation") +
    (v.expressions.length ? `, ${v.expressions.length} facial expressions` : "");
}

setupHeader("job");
$("job-id").textContent = jobId;
$("cancel").addEventListener("click", cancel);
poll();
