// The upload page: files (drop zone or picker), the job kind and its few options (as in
// api_schemas/jobs.py), the upload with progress, then on to the job's page.

import { uploadJob } from "./api.js";
import { el, fmtBytes, setupHeader, showError } from "./ui.js";

// kind -> what it takes and its options; names, defaults and limits as api_schemas/jobs.py
const KINDS = {
  monocular: {
    label: "One video of one person",
    help: "A self-rotation turn or a person moving, filmed from one camera.",
    options: [
      { name: "max_frames", label: "Frames sampled from the video", type: "int", value: 120, min: 4, max: 1000 },
      { name: "texture_size", label: "Texture size (px)", type: "select", value: 1024, choices: [512, 1024, 2048] },
      { name: "consensus_shape", label: "Grow the clothed shape", type: "bool", value: true },
      { name: "frame_refinement", label: "Refine each frame's surface", type: "bool", value: true },
      { name: "focal_length_px", label: "Focal length in pixels (if known)", type: "float", value: null, min: 0 },
    ],
  },
  multiview: {
    label: "Calibrated views",
    help: "Synchronized videos from several calibrated cameras, plus the calibration file.",
    options: [
      { name: "max_frames", label: "Frames per view", type: "int", value: 30, min: 1, max: 1000 },
      { name: "calibration", label: "Calibration file name", type: "text", value: "" },
    ],
  },
  parts: {
    label: "Body, head and hands",
    help: "A body video plus close-ups of the head and hands, fused into one avatar.",
    options: [
      { name: "body", label: "Body video file name", type: "text", value: "" },
      { name: "head", label: "Head video file name", type: "text", value: "" },
      { name: "hands", label: "Hand video file names (comma separated)", type: "list", value: "" },
    ],
  },
  multi_person: {
    label: "Several people in one video",
    help: "One video with several people; each gets an avatar.",
    options: [
      { name: "max_people", label: "Most people", type: "int", value: 4, min: 1, max: 16 },
      { name: "max_frames", label: "Frames sampled", type: "int", value: 120, min: 4, max: 1000 },
    ],
  },
  image: {
    label: "One photo",
    help: "A single photo of a person.",
    options: [
      { name: "resolution", label: "Surface grid", type: "select", value: 256, choices: [128, 256, 512] },
    ],
  },
};

const form = document.getElementById("upload-form");
const input = document.getElementById("files");
const zone = document.getElementById("drop-zone");
const list = document.getElementById("file-list");
const kindSelect = document.getElementById("kind");
const optionsBox = document.getElementById("options");
const errorBox = document.getElementById("upload-error");
const progressBox = document.getElementById("upload-progress");
const bar = document.getElementById("upload-bar");
const barText = document.getElementById("upload-text");
const submit = document.getElementById("submit");
let files = [];

function setFiles(newFiles) {
  files = [...newFiles];
  list.replaceChildren(...files.map((f) => el("li", {}, el("span", { class: "name" }, f.name),
                                               el("span", { class: "small" }, fmtBytes(f.size)))));
  zone.classList.toggle("has-files", files.length > 0);
}

function optionField(kind, o) {
  const id = `opt-${o.name}`;
  let control;
  if (o.type === "bool") {
    control = el("input", { id, name: o.name, type: "checkbox", checked: o.value });
    return el("div", { class: "field check" }, control, el("label", { for: id }, o.label));
  }
  if (o.type === "select") {
    control = el("select", { id, name: o.name },
      o.choices.map((c) => el("option", { value: String(c), selected: c === o.value }, String(c))));
  } else {
    const numeric = o.type === "int" || o.type === "float";
    control = el("input", {
      id, name: o.name, type: numeric ? "number" : "text",
      value: o.value === null ? "" : String(o.value),
      min: o.min !== undefined ? String(o.min) : null, max: o.max !== undefined ? String(o.max) : null,
      step: o.type === "float" ? "any" : numeric ? "1" : null,
      inputmode: numeric ? "decimal" : null,
    });
  }
  return el("div", { class: "field" }, el("label", { for: id }, o.label), control);
}

function showKind() {
  const kind = KINDS[kindSelect.value];
  document.getElementById("kind-help").textContent = kind.help;
  optionsBox.replaceChildren(el("legend", {}, "Options"),
                             ...kind.options.map((o) => optionField(kindSelect.value, o)));
}

/** The options JSON from the form; empty optional fields are left out. */
function readOptions() {
  const kind = kindSelect.value;
  const out = { kind };
  for (const o of KINDS[kind].options) {
    const node = document.getElementById(`opt-${o.name}`);
    if (o.type === "bool") out[o.name] = node.checked;
    else if (o.type === "select") out[o.name] = Number(node.value);
    else if (node.value.trim() === "") continue;
    else if (o.type === "int" || o.type === "float") out[o.name] = Number(node.value);
    else if (o.type === "list") out[o.name] = node.value.split(",").map((s) => s.trim()).filter(Boolean);
    else out[o.name] = node.value.trim();
  }
  return out;
}

async function onSubmit(e) {
  e.preventDefault();
  errorBox.hidden = true;
  if (!files.length) {
    showError(errorBox, { code: "no_files", message: "choose a file to upload first",
                          hint: "drop a video on the box above or use the file picker" });
    return;
  }
  submit.disabled = true;
  progressBox.hidden = false;
  bar.value = 0;
  barText.textContent = "starting…";
  try {
    const job = await uploadJob(files, readOptions(), (loaded, total) => {
      bar.value = total ? loaded / total : 0;
      barText.textContent = `${fmtBytes(loaded)} of ${fmtBytes(total)}`;
    });
    barText.textContent = "uploaded; opening the job…";
    location.assign(`/jobs/${job.id}`);
  } catch (err) {
    progressBox.hidden = true;
    const kept = err.jobId ? el("p", {}, "The upload was kept as ",
                                el("a", { href: `/jobs/${err.jobId}` }, `job ${err.jobId}`), ".")
                           : null;
    showError(errorBox, err, kept);
    submit.disabled = false;
  }
}

setupHeader("upload");
kindSelect.replaceChildren(...Object.entries(KINDS).map(
  ([value, k]) => el("option", { value }, `${k.label} (${value})`)));
kindSelect.addEventListener("change", showKind);
showKind();
input.addEventListener("change", () => setFiles(input.files));
for (const ev of ["dragenter", "dragover"]) {
  zone.addEventListener(ev, (e) => { e.preventDefault(); zone.classList.add("dragging"); });
}
for (const ev of ["dragleave", "drop"]) {
  zone.addEventListener(ev, () => zone.classList.remove("dragging"));
}
zone.addEventListener("drop", (e) => {
  e.preventDefault();
  if (e.dataTransfer.files.length) setFiles(e.dataTransfer.files);
});
form.addEventListener("submit", onSubmit);
