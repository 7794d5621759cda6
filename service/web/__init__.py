"""The web app: three pages served by the API itself, talking only to the public /v1 API.

``/`` is the upload page, ``/jobs`` the job list and ``/jobs/{id}`` one job (its progress,
and once done its avatar in a three.js viewer); ``/web/job-options.json`` is the options'
JSON schema the upload form is built from. The pages, styles and ES modules lie in
``static/`` (served at ``/static/``); three.js, vendored from npm by ``tools/web/vendor.sh``,
lies in ``vendor/`` (served at ``/static/vendor/``).
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

from api_schemas.jobs import JOB_OPTIONS
from api_schemas.kinds import AVAILABLE_KINDS

HERE = Path(__file__).parent
STATIC = HERE / "static"
VENDOR = HERE / "vendor"

# page route -> html file in static/
PAGES = {"/": "upload.html", "/jobs": "jobs.html", "/jobs/{job_id}": "job.html"}


def _page(name: str):
    path = STATIC / name

    def serve() -> FileResponse:
        return FileResponse(path, media_type="text/html", headers={"Cache-Control": "no-cache"})

    return serve


def job_options() -> dict:
    """What the upload form is built from: the JSON schema of every kind's options
    (api_schemas/jobs.py, so the form never drifts from the API) and the kinds this version
    runs."""
    return {"schema": JOB_OPTIONS.json_schema(), "available": sorted(AVAILABLE_KINDS)}


def install(app: FastAPI) -> None:
    """Mount the pages and the static files on `app` (same origin as the API)."""
    for route, name in PAGES.items():
        app.add_api_route(route, _page(name), methods=["GET"], include_in_schema=False,
                          response_class=FileResponse)
    app.add_api_route("/web/job-options.json", job_options, methods=["GET"],
                      include_in_schema=False)
    app.mount("/static/vendor", StaticFiles(directory=VENDOR), name="vendor")
    app.mount("/static", StaticFiles(directory=STATIC), name="static")
