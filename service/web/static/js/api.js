// The public REST API (/v1) as the pages use it: the optional API key (kept in
// localStorage, sent as "Authorization: Bearer"), JSON calls whose failures carry the API's
// error object {code, message, hint}, the upload with progress, and downloads via blobs
// (a plain link could not send the key).

const KEY_STORE = "doppel.apiKey";

export function apiKey() {
  return localStorage.getItem(KEY_STORE) || "";
}

export function setApiKey(key) {
  if (key) localStorage.setItem(KEY_STORE, key);
  else localStorage.removeItem(KEY_STORE);
}

function authHeaders() {
  const key = apiKey();
  return key ? { Authorization: `Bearer ${key}` } : {};
}

/** An API failure: code (api_schemas/errors.py), message and hint in plain words. */
export class ApiError extends Error {
  constructor(status, info) {
    super(info.message || `request failed (${status})`);
    this.status = status;
    this.code = info.code || "unknown";
    this.hint = info.hint || "";
    this.jobId = info.job_id || null;
    this.field = info.field || null;
  }
}

function errorFrom(status, text) {
  try {
    const body = JSON.parse(text);
    if (body && body.error) return new ApiError(status, body.error);
  } catch {
    // not JSON: a proxy's page, say
  }
  return new ApiError(status, { code: "http_" + status, message: `the server answered ${status}` });
}

/** fetch `path` with the key; the Response when ok, else throws ApiError. */
export async function request(path, options = {}) {
  let r;
  try {
    r = await fetch(path, { ...options, headers: { ...authHeaders(), ...(options.headers || {}) } });
  } catch (e) {
    throw new ApiError(0, {
      code: "network", message: "the service could not be reached",
      hint: "check that `doppel serve` is running and try again",
    });
  }
  if (!r.ok) throw errorFrom(r.status, await r.text());
  return r;
}

export async function getJson(path, options = {}) {
  return (await request(path, options)).json();
}

/**
 * POST the files and options to /v1/jobs with XMLHttpRequest, so the upload's progress
 * can be shown. onProgress(loadedBytes, totalBytes). Resolves to the created job.
 */
export function uploadJob(files, options, onProgress) {
  const form = new FormData();
  for (const f of files) form.append("files", f, f.name);
  form.append("options", JSON.stringify(options));
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open("POST", "/v1/jobs");
    for (const [k, v] of Object.entries(authHeaders())) xhr.setRequestHeader(k, v);
    xhr.upload.addEventListener("progress", (e) => {
      if (e.lengthComputable) onProgress(e.loaded, e.total);
    });
    xhr.addEventListener("load", () => {
      if (xhr.status === 202 || xhr.status === 200) resolve(JSON.parse(xhr.responseText));
      else reject(errorFrom(xhr.status, xhr.responseText));
    });
    xhr.addEventListener("error", () => reject(new ApiError(0, {
      code: "network", message: "the upload was interrupted",
      hint: "check the connection and try again",
    })));
    xhr.send(form);
  });
}

/** The artifact (or any API file) as a Blob, fetched with the key. */
export async function fetchBlob(url) {
  return (await request(url)).blob();
}

/** Save `url` as `name` through a blob, so it works with an API key too. */
export async function download(url, name) {
  const blob = await fetchBlob(url);
  const href = URL.createObjectURL(blob);
  const a = document.createElement("a");
  a.href = href;
  a.download = name;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(href), 60_000);
}
