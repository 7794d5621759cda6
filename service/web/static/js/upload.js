// The upload page: files (drop zone or picker), the job kind and its few options (as in
// api_schemas/jobs.py), the upload with progress, then on to the job's page.

import { getJson, uploadJob } from "./api.js";
import { el, fmtBytes, setupHeader, showError } from "./ui.js";

// Options the form leaves out: the kind is the select above, "until" is for programs.
const SKIP = new Set(["kind", "until"]);
let KINDS = {}; // kind -> {help, fields: [{name, label, type, value, min, max, choices}]}

/** One schema property (pydantic's JSON schema) as a form field, or null to leave out. */
function fieldOf(name, prop) {
  const alt = prop.anyOf ? prop.anyOf.find((a) => a.type !== "null") : null;
  const p = alt ? { ...alt, ...prop } : prop;
  const label = (prop.description || prop.title || name).replace(/\.$/, "");
  const base = { name, label, value: prop.default ?? null };
  if (p.enum) return { ...base, type: "select", choices: p.enum };
  if (p.type === "boolean") return { ...base, type: "bool" };
  if (p.type === "integer" || p.type === "number") {
    return { ...base, type: p.type === "integer" ? "int" : "float",
             min: p.minimum ?? p.exclusiveMinimum, max: p.maximum ?? p.exclusiveMaximum };
  }
  if (p.type === "array") return { ...base, type: "list", value: (prop.default || []).join(", ") };
  if (p.type === "string") return { ...base, type: "text", value: prop.default || "" };
  return null;
}

/** The kinds and their fields from /web/job-options.json (api_schemas/jobs.py). */
async function loadKinds() {
  const { schema, available } = await getJson("/web/job-options.json");
  const out = {};
  for (const [kind, ref] of Object.entries(schema.discriminator.mapping)) {
    const model = schema.$defs[ref.split("/").pop()];
    out[kind] = {
      help: model.description || "",
      available: available.includes(kind),
      fields: Object.entries(model.properties)
        .filter(([name]) => !SKIP.has(name))
        .map(([name, prop]) => fieldOf(name, prop)).filter(Boolean),
    };
  }
  return out;
}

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

function optionField(o) {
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
  optionsBox.replaceChildren(el("legend", {}, "Options"), ...kind.fields.map(optionField));
}

/** The options JSON from the form; empty optional fields are left out. */
function readOptions() {
  const kind = kindSelect.value;
  const out = { kind };
  for (const o of KINDS[kind].fields) {
    const node = document.getElementById(`opt-${o.name}`);
    if (o.type === "bool") out[o.name] = node.checked;
    else if (o.type === "select") out[o.name] = o.choices[node.selectedIndex];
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
try {
  KINDS = await loadKinds();
} catch (err) {
  showError(errorBox, err);
  submit.disabled = true;
}
kindSelect.replaceChildren(...Object.entries(KINDS).map(([value, k]) => el("option", {
  value, disabled: !k.available,
}, value.replaceAll("_", " ") + (k.available ? "" : " (not available in this version)"))));
const usable = Object.keys(KINDS).filter((k) => KINDS[k].available);
kindSelect.value = usable.includes("monocular") ? "monocular" : usable[0] || "";
kindSelect.addEventListener("change", showKind);
if (kindSelect.value) showKind();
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
