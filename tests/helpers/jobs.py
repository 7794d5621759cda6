"""Submitting jobs to the API under test."""

from __future__ import annotations

import json
from pathlib import Path

import httpx

# The service tests need real but quick jobs: ingest and perception only.
QUICK = {"kind": "monocular", "until": "perception"}


def submit(client: httpx.Client, path: Path, options: dict | None = None,
           name: str | None = None, headers: dict | None = None) -> httpx.Response:
    """POST /v1/jobs with the file at `path` (uploaded as `name`) and `options` (QUICK
    when None)."""
    with open(path, "rb") as f:
        return client.post(
            "/v1/jobs",
            files={"files": (name or path.name, f)},
            data={"options": json.dumps(options or QUICK)},
            headers=headers or {},
        )
