"""The one RQ job function: fetch a job's inputs, run its pipeline, record what happens.

The job's Redis record (`doppel.records`) is what the API shows; this module is the only
writer of a running job's record. Bad input (`DoppelError`) fails the job at once and is
never retried; transient failures (storage or Redis hiccups) are re-raised so RQ's retry
re-queues the job, until the retries run out.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import subprocess
import sys
import traceback
from pathlib import Path

import redis
from rq import get_current_job
from rq.timeouts import JobTimeoutException

from api_schemas.errors import DoppelError, ErrorCode, TransientError, error_record
from api_schemas.jobs import JOB_OPTIONS, JobState
from doppel.queue import records as open_records
from doppel.records import Records, now_iso
from doppel.settings import Settings, get_settings
from doppel.storage import Store, artifact_key, input_key, job_prefix, open_store
from worker import beat
from worker.context import JobCancelled, JobContext, Reporter
from worker.pipeline import run_pipeline

log = logging.getLogger("doppel.worker")

TRANSIENT = (TransientError, redis.ConnectionError, redis.TimeoutError, ConnectionError)


class StoreReporter(Reporter):
    """Reports to the job's Redis record and puts artifacts in the object store."""

    def __init__(self, recs: Records, store: Store, job_id: str) -> None:
        self.recs, self.store, self.job_id = recs, store, job_id
        self.prefix = job_prefix(job_id)

    def progress(self, stage: str, stage_progress: float, progress: float, eta_s: float | None,
                 ) -> None:
        self.recs.update(self.job_id, expect=(JobState.running,), stage=stage,
                         stage_progress=round(stage_progress, 4), progress=round(progress, 4),
                         eta_s=None if eta_s is None else round(eta_s, 1))

    def artifact(self, name: str, path: Path, media_type: str) -> None:
        self.store.put_file(artifact_key(self.job_id, name), path, media_type)

    def work_file(self, name: str, path: Path, media_type: str) -> None:
        self.store.put_file(self.prefix + "work/" + name, path, media_type)

    def cancelled(self) -> bool:
        rec = self.recs.get(self.job_id)
        return rec is None or rec["state"] == JobState.cancelled or \
            self.recs.cancel_requested(self.job_id)

    def warn(self, message: str) -> None:
        rec = self.recs.get(self.job_id) or {}
        warnings = list(rec.get("warnings") or [])
        if message not in warnings:
            self.recs.update(self.job_id, expect=(JobState.running,),
                             warnings=warnings + [message])

    def stage_done(self, stage: str, wall_s: float) -> None:
        self.recs.add_stage_time(stage, wall_s)


class Heartbeat:
    """Beats the job's liveness key while the job runs: once here, then every `every_s`
    from a process of its own (`worker.beat`), which a stage holding the GIL cannot
    starve."""

    def __init__(self, recs: Records, job_id: str, every_s: float, ttl_s: int) -> None:
        self.recs, self.job_id, self.every_s, self.ttl_s = recs, job_id, every_s, ttl_s
        self._proc: subprocess.Popen | None = None

    def __enter__(self) -> Heartbeat:
        self.recs.beat(self.job_id, self.ttl_s)
        config = {"connection": beat.connection_settings(self.recs.r),
                  "key": self.recs.alive_key(self.job_id), "every_s": self.every_s,
                  "ttl_s": self.ttl_s, "parent": os.getpid()}
        self._proc = subprocess.Popen([sys.executable, "-m", "worker.beat", json.dumps(config)],
                                      stdin=subprocess.DEVNULL)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._proc is not None:
            self._proc.terminate()
            try:
                self._proc.wait(5)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()


def worker_name() -> str:
    job = get_current_job()
    name = getattr(job, "worker_name", None) if job else None
    return name or f"{socket.gethostname()}:{os.getpid()}"


def set_torch_threads(settings: Settings) -> None:
    if settings.torch_threads > 0:
        import torch

        torch.set_num_threads(settings.torch_threads)


def run_job(job_id: str) -> str:
    """The RQ entry point. Returns the job's final state."""
    settings = get_settings()
    rq_job = get_current_job()
    conn = rq_job.connection if rq_job else redis.Redis.from_url(settings.redis_url)
    recs = open_records(conn, settings)
    store = open_store(settings)
    return execute(job_id, recs, store, settings, retries_left=getattr(rq_job, "retries_left", 0))


def execute(job_id: str, recs: Records, store: Store, settings: Settings,
            retries_left: int | None = 0) -> str:
    rec = recs.get(job_id)
    if rec is None:
        log.info("job %s no longer exists", job_id)
        return "deleted"
    if rec["state"] not in (JobState.queued, JobState.running):
        return rec["state"]
    workdir = Path(settings.work_dir).resolve() / job_id
    shutil.rmtree(workdir, ignore_errors=True)
    workdir.mkdir(parents=True)
    metrics: dict = {}
    try:
        with Heartbeat(recs, job_id, settings.heartbeat_s, settings.heartbeat_ttl_s):
            started = recs.update(
                job_id, expect=(JobState.queued, JobState.running), state=JobState.running,
                started_at=rec.get("started_at") or now_iso(), worker=worker_name(),
                attempt=int(rec.get("attempt", 0)) + 1, stage="fetch", stage_progress=0.0,
                error=None,
            )
            if started is None:  # cancelled between dequeue and start
                return (recs.get(job_id) or {}).get("state", "deleted")
            set_torch_threads(settings)
            inputs = fetch_inputs(store, job_id, rec["inputs"], workdir / "inputs")
            ctx = JobContext(
                job_id=job_id, options=JOB_OPTIONS.validate_python(rec["options"]),
                inputs=inputs, workdir=workdir, settings=settings,
                reporter=StoreReporter(recs, store, job_id),
            )
            metrics = ctx.metrics
            run_pipeline(ctx)
            recs.update(job_id, expect=(JobState.running,), state=JobState.succeeded,
                        progress=1.0, stage_progress=1.0, eta_s=0.0, finished_at=now_iso(),
                        metrics=headline(ctx.metrics))
            return JobState.succeeded
    except JobCancelled:
        recs.update(job_id, force=True, expect=(JobState.running, JobState.cancelled),
                    state=JobState.cancelled, finished_at=now_iso())
        return JobState.cancelled
    except DoppelError as e:
        fail(recs, store, job_id, e.info.model_dump(mode="json", exclude_none=True), metrics,
             workdir)
        return JobState.failed
    except JobTimeoutException:
        fail(recs, store, job_id, error_record(ErrorCode.timeout,
             f"the job ran longer than {settings.job_timeout_s} s",
             "try a shorter clip or fewer frames"), metrics, workdir)
        return JobState.failed
    except TRANSIENT as e:
        if retries_left:
            log.warning("job %s: transient failure, retrying: %s", job_id, e)
            try:
                recs.update(job_id, expect=(JobState.running,), state=JobState.queued,
                            stage="waiting to retry", warnings=[f"retrying after: {e}"])
            except redis.RedisError:
                pass
            raise
        fail(recs, store, job_id, error_record(ErrorCode.transient_failure, str(e),
             "the storage or queue was unreachable; submit the job again"), metrics, workdir)
        return JobState.failed
    except Exception as e:  # a bug: fail the job, keep the traceback in the log
        log.error("job %s failed:\n%s", job_id, traceback.format_exc())
        fail(recs, store, job_id, error_record(ErrorCode.internal,
             f"internal error: {type(e).__name__}: {e}",
             "this is a bug in Doppel; the inputs are kept, please report the job id"),
             metrics, workdir)
        return JobState.failed
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


def fail(recs: Records, store: Store, job_id: str, error: dict, metrics: dict,
         workdir: Path) -> None:
    """Mark the job failed with `error`; keep what metrics there are (inputs stay)."""
    if metrics:
        import json

        metrics["error"] = error
        path = workdir / "metrics.json"
        try:
            path.write_text(json.dumps(metrics, indent=1, default=str))
            store.put_file(artifact_key(job_id, "metrics.json"), path, "application/json")
        except Exception:  # the failure itself matters more than its metrics
            log.warning("could not store metrics of failed job %s", job_id)
    recs.update(job_id, expect=(JobState.running, JobState.queued), state=JobState.failed,
                error=error, finished_at=now_iso(), eta_s=None, metrics=headline(metrics))


def fetch_inputs(store: Store, job_id: str, inputs: list[dict], dst: Path) -> list[Path]:
    dst.mkdir(parents=True, exist_ok=True)
    out = []
    for i, f in enumerate(inputs):
        key = input_key(job_id, i, f["name"])
        path = dst / f"{i:02d}" / f["name"]  # the user's name: stages name views by it
        store.get_file(key, path)
        out.append(path)
    return out


def per_view(metrics: dict) -> dict:
    """A multi-view job's scores per camera so far, for the job page's table: {view:
    {held_out, reprojection_px_median, mask_iou, keypoint_error_px,
    keypoint_error_px_median}} (None where a stage has not run)."""
    inp, bf = metrics["input"], metrics.get("body_fit", {})
    tri = metrics.get("triangulation", {})
    views, held = inp["views"], inp.get("held_out_view")
    return {v: {"held_out": k == held,
                "reprojection_px_median": tri.get("reprojection_px_median", {}).get(v),
                "mask_iou": bf.get("mask_iou_per_view", {}).get(v),
                "keypoint_error_px": bf.get("keypoint_error_px_per_view", {}).get(v),
                "keypoint_error_px_median": bf.get("keypoint_error_px_median_per_view",
                                                   {}).get(v)}
            for k, v in enumerate(views)}


def headline(metrics: dict) -> dict:
    """The few numbers the job status shows; the rest is in metrics.json."""
    out: dict = {}
    if "perception" in metrics:
        out["detection_rate"] = round(metrics["perception"]["detection_rate"], 4)
        out["frames"] = metrics["perception"]["frames"]
    if "body_fit" in metrics:
        out["keypoint_error_px"] = round(metrics["body_fit"]["keypoint_error_px_mean"], 2)
    if "views" in metrics.get("input", {}):
        out["per_view"] = per_view(metrics)
    if metrics.get("consensus_shape", {}).get("iou_held_out") is not None:
        out["iou_held_out"] = round(metrics["consensus_shape"]["iou_held_out"], 4)
    if "frame_refinement" in metrics:
        out["iou_refined"] = round(metrics["frame_refinement"]["iou_after"], 4)
    if "stages" in metrics:
        out["stage_wall_s"] = {k: v["wall_s"] for k, v in metrics["stages"].items()}
    if "total_wall_s" in metrics:
        out["total_wall_s"] = metrics["total_wall_s"]
    return out
