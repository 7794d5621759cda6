"""`doppel submit`: one job on any Doppel server over its HTTP API: upload the files,
follow the job with the progress line, download the artifacts.

Exit codes (`EXIT`): 0 the job succeeded, 1 it failed, 3 it was cancelled, 4 the server
refused the upload (its error is printed: bad options, unreadable file, no key, quota),
5 the server could not be reached or answered out of turn; 2 is the command line's own
(bad arguments or --options that are not JSON).
"""

from __future__ import annotations

import json
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import httpx

from cli.console import progress_line

EXIT = {"succeeded": 0, "failed": 1, "cancelled": 3, "refused": 4, "unreachable": 5}

# Seconds between status polls while following a job.
POLL_S = 0.5


def submit(server: str, files: list[Path], options: dict, out: Path, key: str | None = None,
           timeout_s: float = 60.0) -> tuple[int, dict | None]:
    """Run one job on the server at `server` (e.g. ``http://127.0.0.1:8000``): upload
    `files` with `options` (a JSON object, ``kind`` among them), follow it, and on success
    write its artifacts and ``job.json`` into `out`. Returns (exit code as in `EXIT`, the
    job's last status or None when there was none)."""
    headers = {"Authorization": f"Bearer {key}"} if key else {}
    try:
        with httpx.Client(base_url=server.rstrip("/"), headers=headers,
                          timeout=timeout_s) as c:
            print(f"doppel: uploading {', '.join(str(f) for f in files)} to {server}",
                  file=sys.stderr)
            with ExitStack() as stack:
                parts = [("files", (f.name, stack.enter_context(open(f, "rb"))))
                         for f in files]
                r = c.post("/v1/jobs", files=parts, data={"options": json.dumps(options)})
            if r.status_code != 202:
                print(f"doppel: upload refused ({r.status_code}): {error_text(r)}",
                      file=sys.stderr)
                return EXIT["refused"], None
            job = follow(c, r.json())
            out.mkdir(parents=True, exist_ok=True)
            (out / "job.json").write_text(json.dumps(job, indent=1))
            if job["state"] != "succeeded":
                err = job.get("error") or {}
                print(f"doppel: job {job['id']} {job['state']}: {err.get('code', '')}: "
                      f"{err.get('message', '')} ({err.get('hint', '')})", file=sys.stderr)
                return EXIT.get(job["state"], EXIT["failed"]), job
            download(c, job["id"], out)
            return EXIT["succeeded"], job
    except (httpx.TransportError, json.JSONDecodeError, KeyError) as e:
        print(f"\ndoppel: the server at {server} could not be reached or answered out of "
              f"turn: {type(e).__name__}: {e}", file=sys.stderr)
        return EXIT["unreachable"], None


def follow(c: httpx.Client, job: dict) -> dict:
    """Poll the job until it ends, drawing the progress line on stderr and printing each
    new warning once; returns its last status."""
    said: set[str] = set()
    while True:
        for w in job.get("warnings") or []:
            if w not in said:
                said.add(w)
                print(f"\nwarning: {w}", file=sys.stderr)
        print(progress_line(job.get("stage") or job["state"], job["stage_progress"],
                            job["progress"], job.get("eta_s")),
              end="", file=sys.stderr, flush=True)
        if job["state"] not in ("queued", "running"):
            print(file=sys.stderr)
            return job
        time.sleep(POLL_S)
        r = c.get(f"/v1/jobs/{job['id']}")
        r.raise_for_status()
        job = r.json()


def download(c: httpx.Client, job_id: str, out: Path) -> list[Path]:
    """Every artifact of the job into `out` (streamed; a presigned URL is followed)."""
    r = c.get(f"/v1/jobs/{job_id}/artifacts")
    r.raise_for_status()
    paths = []
    for a in r.json()["items"]:
        dst = out / Path(a["name"]).name
        with c.stream("GET", a["url"], follow_redirects=True) as resp:
            resp.raise_for_status()
            with open(dst, "wb") as f:
                for chunk in resp.iter_bytes(1 << 20):
                    f.write(chunk)
        paths.append(dst)
    return paths


def error_text(r: httpx.Response) -> str:
    """The API's error (code: message (hint)), or the raw answer when it is not one."""
    try:
        e = r.json()["error"]
        return f"{e['code']}: {e['message']}" + (f" ({e['hint']})" if e.get("hint") else "")
    except (ValueError, KeyError, TypeError):
        return r.text[:500]
