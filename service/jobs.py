"""The /v1/jobs routes: submit, look at, list, cancel, delete, and download."""

from __future__ import annotations

import asyncio
import hashlib
import json
import logging
import uuid
from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query, Request, Response
from fastapi.responses import JSONResponse, RedirectResponse, StreamingResponse
from pydantic import ValidationError

from api_schemas.errors import DoppelError, ErrorCode, ErrorResponse, error_record
from api_schemas.jobs import (
    IN_FLIGHT_STATES,
    JOB_OPTIONS,
    TERMINAL_STATES,
    Artifact,
    ArtifactList,
    InputFile,
    Job,
    JobPage,
    JobState,
    option_path,
)
from api_schemas.kinds import AVAILABLE_KINDS
from api_schemas.parts import assign_roles
from doppel import media
from doppel import queue as q
from doppel.records import now_iso
from doppel.storage import artifact_key, input_key, job_prefix
from service.errors import OUTAGES
from service.keys import Principal
from service.state import AppState, app_state, principal
from service.uploads import Upload, receive

log = logging.getLogger("doppel.api")

_DESCRIPTIONS = {
    400: "Malformed request (not multipart, a bad Idempotency-Key)",
    401: "No API key, or not a valid one (keys are required)",
    404: "No such job or file for this key",
    409: "Conflict (state, or an Idempotency-Key used for another request)",
    413: "Upload, zip or per-key storage over its limit",
    415: "A file this kind of job does not take",
    422: "Invalid options, parameters or media",
    429: "Too many jobs queued or running for this key",
    503: "Redis or the object store is unreachable, or the keyring is empty; retry after "
         "Retry-After seconds",
}


def error_docs(*statuses: int) -> dict:
    """OpenAPI `responses` for the error answers a route gives (every /v1 route also gives
    401 and 503)."""
    out: dict = {}
    for status in sorted({401, 503, *statuses}):
        out[status] = {"model": ErrorResponse, "description": _DESCRIPTIONS[status]}
    out[503]["headers"] = {"Retry-After": {"schema": {"type": "integer"},
                                           "description": "seconds"}}
    return out


# What a download may be: inputs by their sniffed type, artifacts by what the worker wrote.
DOWNLOAD_TYPES = sorted(media.VIDEO_TYPES | media.IMAGE_TYPES | media.ARCHIVE_TYPES
                        | media.TEXT_TYPES | {"model/gltf-binary", "application/octet-stream"})
DOWNLOAD_DOC = {
    200: {"description": "The file",
          "content": {t: {"schema": {"type": "string", "format": "binary"}}
                      for t in DOWNLOAD_TYPES}},
    307: {"description": "Redirect to a presigned URL (S3 store)"},
} | error_docs(404, 422)

# Bounds of the list query: Redis takes 64-bit indices, and nobody pages a million deep.
MAX_OFFSET = 1_000_000
# An artifact's name as the worker writes it: a plain file name.
ARTIFACT_NAME = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,199}$"

router = APIRouter(prefix="/v1", tags=["jobs"])
State = Annotated[AppState, Depends(app_state)]
Who = Annotated[Principal, Depends(principal)]

# The record fields the API does not show.
_PRIVATE = ("owner", "idempotency", "inputs_bytes", "webhook_secret")

UPLOAD_DOC = {
    "requestBody": {
        "required": True,
        "content": {"multipart/form-data": {"schema": {
            "type": "object",
            "required": ["files"],
            "properties": {
                "files": {"type": "array", "items": {"type": "string", "format": "binary"},
                          "minItems": 1,
                          "description": "The video(s), images, zip of frames, calibration."},
                "options": {"type": "string", "description":
                            'JSON, e.g. {"kind": "monocular", "max_frames": 120}; see the '
                            "JobOptions schema. Defaults to a monocular job."},
            },
        }}},
    },
}


def to_job(rec: dict) -> Job:
    return Job.model_validate({k: v for k, v in rec.items() if k not in _PRIVATE})


def owned(st: AppState, who: Principal, job_id: str) -> dict:
    """The record of `job_id` if `who` owns it; 404 otherwise (never 403: another key
    must not learn that the job exists)."""
    rec = st.records.get(job_id)
    if rec is None or rec.get("owner") != who.owner:
        raise DoppelError(ErrorCode.not_found, f"no job {job_id}")
    return rec


def parse_options(raw: str | None) -> dict:
    try:
        data = json.loads(raw) if raw else {}
    except json.JSONDecodeError as e:
        raise DoppelError(ErrorCode.invalid_options, f"options is not valid JSON: {e.msg}",
                          'send e.g. {"kind": "monocular"}', field="options") from e
    except RecursionError as e:
        raise DoppelError(ErrorCode.invalid_options, "options nest too deep to read",
                          "options are a flat JSON object of a few fields",
                          field="options") from e
    if not isinstance(data, dict):
        raise DoppelError(ErrorCode.invalid_options, "options must be a JSON object",
                          field="options")
    data.setdefault("kind", "monocular")
    try:
        opts = JOB_OPTIONS.validate_python(data)
    except RecursionError as e:
        raise DoppelError(ErrorCode.invalid_options, "options nest too deep",
                          "options are a flat JSON object of a few fields",
                          field="options") from e
    except ValidationError as e:
        err = e.errors()[0]
        loc = ".".join(str(p) for p in option_path(err["loc"], data["kind"]))
        raise DoppelError(ErrorCode.invalid_options, f"options.{loc}: {err['msg']}",
                          "see the options of each kind in /docs", field=f"options.{loc}") from e
    if opts.kind not in AVAILABLE_KINDS:
        raise DoppelError(ErrorCode.kind_not_available,
                          f"{opts.kind} jobs are not available in this version",
                          f"available kinds: {', '.join(sorted(AVAILABLE_KINDS))}",
                          field="options.kind")
    return opts.model_dump(mode="json")


def body_digest(options: dict, up: Upload) -> str:
    h = hashlib.sha256(json.dumps(options, sort_keys=True).encode())
    for f in up.files:
        h.update(f"{f.name}\0{f.sha256}\0".encode())
    return h.hexdigest()


def link(st: AppState, path: str) -> str:
    """`path` under DOPPEL_PUBLIC_URL when set (absolute links), else as it is."""
    return st.settings.public_url.rstrip("/") + path


def accepted(st: AppState, job: Job, replayed: bool = False) -> JSONResponse:
    headers = {"Location": link(st, f"/v1/jobs/{job.id}"),
               "Retry-After": str(st.settings.retry_after_s)}
    if replayed:
        headers["Idempotent-Replayed"] = "true"
    return JSONResponse(job.model_dump(mode="json"), status_code=202, headers=headers)


@router.post("/jobs", status_code=202, response_model=Job, openapi_extra=UPLOAD_DOC,
             responses=error_docs(400, 409, 413, 415, 422, 429),
             summary="Upload files and queue a job")
async def create_job(request: Request, st: State, who: Who) -> JSONResponse:
    s = st.settings
    idem = request.headers.get("idempotency-key")
    if idem is not None and not (0 < len(idem) <= 200):
        raise DoppelError(ErrorCode.invalid_request, "Idempotency-Key must be 1-200 characters")
    if st.records.in_flight(who.owner) >= who.max_jobs_in_flight:
        raise DoppelError(ErrorCode.too_many_jobs,
                          f"this key has {who.max_jobs_in_flight} jobs queued or running",
                          "wait for one to finish or cancel one")
    up = await receive(request, s.spool_dir, s.max_upload_bytes, s.max_files_per_job)
    try:
        options = parse_options(up.fields.get("options"))
        if options.get("webhook") and not who.webhook_secret:
            raise DoppelError(ErrorCode.invalid_options, "this server has no secret to sign "
                              "webhooks with for jobs made without a key",
                              "use a key made by `doppel keys create` (it has its own "
                              "secret), or set DOPPEL_WEBHOOK_SECRET on the server",
                              field="options.webhook")
        if not up.files:
            raise DoppelError(ErrorCode.no_files, "the upload holds no file",
                              'send the video as a part named "files"')
        if st.records.usage_bytes(who.owner) + up.size > who.max_stored_upload_bytes:
            raise DoppelError(ErrorCode.quota_exceeded,
                              f"this key stores {st.records.usage_bytes(who.owner)} bytes of "
                              f"inputs; the limit is {who.max_stored_upload_bytes}",
                              "delete finished jobs to free space")
        digest = body_digest(options, up)
        job_id = uuid.uuid4().hex
        if idem is not None:
            prior = await claim_or_replay(st, who, idem, digest, job_id)
            if prior is not None:
                return prior
        try:
            return await asyncio.to_thread(_store_and_queue, st, who, job_id, options, up, idem)
        except BaseException as e:
            # a refusal with a job record is the key's answer for good; anything else
            # (an outage, a bug) frees the key for a retry
            kept = isinstance(e, DoppelError) and e.status < 500 and e.info.job_id
            if idem is not None and not kept:
                release(st, who, idem, job_id)
            raise
    finally:
        up.discard()


async def claim_or_replay(st: AppState, who: Principal, idem: str, digest: str,
                          job_id: str) -> JSONResponse | None:
    """Claim the Idempotency-Key for `job_id` (None: go on and make the job), or answer as
    the first request with this key did: its job (202), or its refusal again."""
    for _ in range(50):  # the first request may still be storing its files
        prior = st.records.idempotent_lookup(who.owner, idem)
        if prior is None:
            if st.records.idempotent_claim(who.owner, idem, digest, job_id,
                                           st.settings.idempotency_ttl_s):
                return None
            continue
        prior_digest, prior_id = prior
        if prior_digest != digest:
            raise DoppelError(ErrorCode.conflict,
                              "this Idempotency-Key was used with a different request",
                              "use a new key for a new job")
        rec = st.records.get(prior_id)
        if rec is not None:
            err = rec.get("error")
            if rec["state"] == JobState.failed and rec.get("stage") == "upload" and err:
                raise DoppelError(ErrorCode(err["code"]), err["message"], err.get("hint", ""),
                                  field=err.get("field"), job_id=prior_id)
            return accepted(st, to_job(rec), replayed=True)
        await asyncio.sleep(0.1)
    raise DoppelError(ErrorCode.conflict, "the first request with this "
                      "Idempotency-Key has not finished", "retry in a moment")


def release(st: AppState, who: Principal, idem: str, job_id: str) -> None:
    """Free the key after a failed request; when Redis itself is what failed, the claim
    cannot be freed and lapses with the key's TTL."""
    try:
        st.records.idempotent_release(who.owner, idem, job_id)
    except OUTAGES:
        log.warning("could not release Idempotency-Key of job %s", job_id)


def _store_and_queue(st: AppState, who: Principal, job_id: str, options: dict, up: Upload,
                     idem: str | None) -> JSONResponse:
    """Probe every file, store it under the job, create the record and queue the job. A
    file that fails the probe still gets a job record (failed, inputs kept) whose id the
    error names."""
    probed, problem = [], None
    accepted_types = media.accepted_media(options["kind"], len(up.files))
    for f in up.files:
        try:
            mtype = media.probe(f.path, f.name)
            if mtype not in accepted_types:
                raise DoppelError(
                    ErrorCode.unsupported_media,
                    f"{f.name} is {mtype}, which a {options['kind']} job does not take",
                    "upload MP4, MOV, WebM, AVI, animated GIF, a zip of frames or 6 or more "
                    "photos around the person (one photo: an image job)"
                    if options["kind"] in media.STILLS_KINDS else
                    "upload MP4, MOV, WebM, AVI, animated GIF or a zip of frames"
                    if options["kind"] != "image" else "upload a PNG or JPEG photo",
                )
        except DoppelError as e:
            mtype = media.sniff(f.path) if f.size else "application/octet-stream"
            problem = problem or e
        probed.append(mtype)
    if options["kind"] == "parts" and problem is None:
        try:  # which file is which part: refused now, not after the queue
            assign_roles([f.name for f in up.files], options.get("body"), options.get("head"),
                         options.get("hands") or ())
        except DoppelError as e:
            problem = e
    now = now_iso()
    inputs = [InputFile(name=f.name, media_type=m, size=f.size, sha256=f.sha256)
              for f, m in zip(up.files, probed, strict=True)]
    rec = {
        "id": job_id, "kind": options["kind"], "state": JobState.queued.value,
        "stage": None, "stage_progress": 0.0, "progress": 0.0, "eta_s": None,
        "created_at": now, "updated_at": now, "started_at": None, "finished_at": None,
        "worker": None, "attempt": 0, "error": None, "warnings": [], "metrics": {},
        "options": options, "inputs": [x.model_dump() for x in inputs],
        "owner": who.owner, "idempotency": idem, "inputs_bytes": up.size,
        "webhook_deliveries": [],
    }
    if options.get("webhook"):
        rec["webhook_secret"] = who.webhook_secret
    if problem is not None:
        rec |= {"state": JobState.failed.value, "finished_at": now, "stage": "upload",
                "error": problem.info.model_dump(mode="json", exclude_none=True)}
    try:  # no stored file without a record: what was stored goes if either fails
        for i, (f, mtype) in enumerate(zip(up.files, probed, strict=True)):
            st.store.put_file(input_key(job_id, i, f.name), f.path, mtype)
        st.records.create(rec)
    except BaseException:
        try:
            st.store.delete_prefix(job_prefix(job_id))
        except Exception:
            log.warning("could not remove the inputs of unrecorded job %s", job_id)
        raise
    if problem is not None:
        problem.info.job_id = job_id
        raise problem
    try:
        q.enqueue(st.conn, st.settings, job_id)
    except Exception as e:
        st.records.update(job_id, state=JobState.failed, finished_at=now_iso(),
                          error=error_record(ErrorCode.unavailable, f"could not queue: {e}",
                                             "the inputs are kept; submit again"))
        raise DoppelError(ErrorCode.unavailable, "the queue is unreachable",
                          "try again in a moment", job_id=job_id) from e
    return accepted(st, to_job(rec))


@router.get("/jobs", response_model=JobPage, responses=error_docs(422),
            summary="List this key's jobs, newest first")
def list_jobs(st: State, who: Who, offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0,
              limit: Annotated[int, Query(ge=1, le=100)] = 20) -> JobPage:
    recs, total = st.records.page(who.owner, offset, limit)
    nxt = offset + limit if offset + limit < total else None
    return JobPage(items=[to_job(r) for r in recs], total=total, offset=offset, limit=limit,
                   next_offset=nxt)


@router.get("/jobs/{job_id}", response_model=Job, responses=error_docs(404),
            summary="A job's state and progress")
async def get_job(job_id: str, st: State, who: Who, response: Response) -> Job:
    """Async, so the most polled route takes no thread-pool hop (`service.state`)."""
    rec = owned(st, who, job_id)
    if rec["state"] in IN_FLIGHT_STATES:
        response.headers["Retry-After"] = str(st.settings.retry_after_s)
    return to_job(rec)


@router.post("/jobs/{job_id}/cancel", response_model=Job, responses=error_docs(404, 409),
             summary="Cancel a queued or running job (its inputs are kept)")
def cancel_job(job_id: str, st: State, who: Who) -> Job:
    rec = owned(st, who, job_id)
    if rec["state"] in TERMINAL_STATES:
        raise DoppelError(ErrorCode.conflict, f"the job has already {rec['state']}",
                          "only queued or running jobs can be cancelled")
    cancel(st, job_id)
    return to_job(st.records.get(job_id) or rec)


def cancel(st: AppState, job_id: str) -> None:
    st.records.request_cancel(job_id)
    st.records.update(job_id, expect=(JobState.queued, JobState.running),
                      state=JobState.cancelled, finished_at=now_iso(), eta_s=None,
                      error=error_record(ErrorCode.cancelled, "cancelled on request",
                                         "the inputs are kept; submit again to rerun"))
    q.dequeue_or_stop(st.conn, job_id)


@router.delete("/jobs/{job_id}", status_code=204, responses=error_docs(404),
               summary="Delete a job and all its files")
def delete_job(job_id: str, st: State, who: Who) -> Response:
    rec = owned(st, who, job_id)
    if rec["state"] in IN_FLIGHT_STATES:
        cancel(st, job_id)
    st.store.delete_prefix(job_prefix(job_id))
    st.records.delete(job_id)
    q.delete_rq_job(st.conn, job_id)
    return Response(status_code=204)


@router.get("/jobs/{job_id}/artifacts", response_model=ArtifactList,
            responses=error_docs(404), summary="The job's result files")
def list_artifacts(job_id: str, st: State, who: Who) -> ArtifactList:
    owned(st, who, job_id)
    prefix = artifact_key(job_id, "")
    items = []
    for o in st.store.list(prefix):
        name = o.key[len(prefix):]
        items.append(Artifact(name=name, media_type=o.media_type, size=o.size, sha256=o.sha256,
                              url=link(st, f"/v1/jobs/{job_id}/artifacts/{name}")))
    return ArtifactList(items=items)


def _download(st: AppState, key: str, name: str):
    info = st.store.stat(key)
    if info is None:
        raise DoppelError(ErrorCode.not_found, f"no file {name}")
    url = st.store.presigned_url(key, st.settings.presign_ttl_s, filename=name)
    if url:
        return RedirectResponse(url, status_code=307)
    return StreamingResponse(
        st.store.iter_bytes(key), media_type=info.media_type,
        headers={"Content-Length": str(info.size), "ETag": f'"{info.sha256}"',
                 "Content-Disposition": f'attachment; filename="{name}"'},
    )


@router.get("/jobs/{job_id}/artifacts/{name}", summary="Download one result file",
            responses=DOWNLOAD_DOC)
def get_artifact(job_id: str, name: Annotated[str, Path(pattern=ARTIFACT_NAME)], st: State,
                 who: Who):
    owned(st, who, job_id)
    return _download(st, artifact_key(job_id, name), name)


@router.get("/jobs/{job_id}/inputs/{index}", summary="Download one uploaded file",
            responses=DOWNLOAD_DOC)
def get_input(job_id: str, index: Annotated[int, Path(ge=0, le=10_000)], st: State, who: Who):
    rec = owned(st, who, job_id)
    if not 0 <= index < len(rec["inputs"]):
        raise DoppelError(ErrorCode.not_found, f"the job has no input {index}")
    name = rec["inputs"][index]["name"]
    return _download(st, input_key(job_id, index, name), name)
