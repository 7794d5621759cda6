"""Finding jobs whose worker died: a running job whose heartbeat lapsed is failed with
``worker_lost`` (inputs kept). Runs as a thread in every API process and every worker.

Bound: a job shows ``failed`` at most ``heartbeat_ttl_s + reaper_s`` seconds after its
worker's last beat (13 s with the defaults).

A Redis outage stops every beat at once, and the beats' keys may expire while Redis is
down: no job is reaped until Redis has been up, and this reaper has reached it without
error, for ``grace_s`` seconds after an outage (time for the workers' beats to resume).
"""

from __future__ import annotations

import logging
import threading
import time
from datetime import UTC, datetime

import redis

from api_schemas.errors import ErrorCode, error_record
from api_schemas.jobs import JobState
from doppel.records import Records, now_iso

log = logging.getLogger("doppel.reaper")


def reap_once(recs: Records, grace_s: float) -> list[str]:
    """Fail every running job without a heartbeat; returns their ids. A job that started
    less than `grace_s` ago is left alone (its first beat may be on the way)."""
    lost: list[str] = []
    if recs.redis_uptime_s() < grace_s:  # Redis just restarted: beats are on their way
        return lost
    for job_id in recs.running_ids():
        if recs.alive(job_id):
            continue
        rec = recs.get(job_id)
        if rec is None or rec["state"] != JobState.running:
            continue
        started = datetime.fromisoformat(rec.get("updated_at") or rec["created_at"])
        if (datetime.now(UTC) - started).total_seconds() < grace_s:
            continue
        done = recs.update(
            job_id, expect=(JobState.running,), state=JobState.failed, finished_at=now_iso(),
            eta_s=None,
            error=error_record(
                ErrorCode.worker_lost,
                f"the worker running this job ({rec.get('worker')}) stopped answering in the "
                "middle of it", "the inputs are kept: submit the job again"),
        )
        if done:
            log.warning("job %s: worker %s lost", job_id, rec.get("worker"))
            lost.append(job_id)
    return lost


class Reaper(threading.Thread):
    """Calls `reap_once` every `every_s` seconds until `stop()`."""

    def __init__(self, recs: Records, every_s: float, grace_s: float) -> None:
        super().__init__(daemon=True, name="doppel-reaper")
        self.recs, self.every_s, self.grace_s = recs, every_s, grace_s
        self._stop_event = threading.Event()

    def run(self) -> None:
        calm_since = time.monotonic()  # last time Redis was seen failing or stalling
        while not self._stop_event.wait(self.every_s):
            t0 = time.monotonic()
            try:
                if t0 - calm_since >= self.grace_s:
                    reap_once(self.recs, self.grace_s)
                else:
                    self.recs.redis_uptime_s()  # just see that Redis answers
            except redis.RedisError as e:
                log.warning("reaper: %s", e)
                calm_since = time.monotonic()
                continue
            if time.monotonic() - t0 > max(1.0, self.every_s):  # a round rode out an outage
                calm_since = time.monotonic()

    def stop(self) -> None:
        self._stop_event.set()
