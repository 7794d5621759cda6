"""Storage retention: a job's objects go with its record. Runs as a thread in every worker.

Policy, per job prefix ``jobs/<id>/`` in the store (times from the job's ``finished_at``):

- queued or running: everything is kept, however old (a job never loses its inputs
  while it can still run);
- finished (succeeded, failed, cancelled) longer than ``input_retention_s`` ago: its
  ``inputs/`` and ``work/`` are deleted (the upload of a person's footage), the job's
  warnings say so and the bytes no longer count against the owner's quota;
- finished longer than ``artifact_retention_s`` ago: every object and the record go;
- no record at all (it expired after ``record_ttl_s``, or Redis restarted without
  persistence, or it was never written): an orphan, deleted once its newest object is
  older than ``orphan_grace_s`` (the API writes a job's objects just before its record).

One sweep per ``sweep_s`` across all processes: a Redis lock of that TTL lets one
sweeper through. A sweep that cannot reach Redis deletes nothing.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime

import redis

from api_schemas.jobs import TERMINAL_STATES
from doppel.records import P, Records
from doppel.settings import Settings
from doppel.storage import Store, job_prefix

log = logging.getLogger("doppel.sweeper")

LOCK = P + "sweeper"


@dataclass(frozen=True)
class Retention:
    """All in seconds. input_s: a finished job's inputs; artifact_s: all of a finished
    job's objects and its record; orphan_grace_s: objects without a record."""

    input_s: float
    artifact_s: float
    orphan_grace_s: float

    @classmethod
    def from_settings(cls, s: Settings) -> Retention:
        return cls(s.input_retention_s, s.artifact_retention_s, s.orphan_grace_s)


@dataclass
class SweepReport:
    """Job ids by what happened to them in one sweep."""

    inputs_deleted: list[str] = field(default_factory=list)
    jobs_deleted: list[str] = field(default_factory=list)
    orphans_deleted: list[str] = field(default_factory=list)
    objects_deleted: int = 0


def job_ages(store: Store) -> dict[str, float]:
    """Job id -> newest last-modified time (Unix seconds) of its objects."""
    newest: dict[str, float] = {}
    for key, mtime in store.modified("jobs/").items():
        parts = key.split("/")
        if len(parts) >= 3 and parts[1]:
            newest[parts[1]] = max(newest.get(parts[1], 0.0), mtime)
    return newest


def finished_at(rec: dict) -> float:
    """When a finished job ended (Unix seconds); its last update if the field is missing."""
    iso = rec.get("finished_at") or rec.get("updated_at") or rec["created_at"]
    return datetime.fromisoformat(iso).timestamp()


def sweep_once(recs: Records, store: Store, keep: Retention,
               now: float | None = None) -> SweepReport:
    """Apply the retention policy once to every job prefix in `store`. `now`: Unix
    seconds (default: the clock)."""
    now = time.time() if now is None else now
    out = SweepReport()
    for job_id, newest in sorted(job_ages(store).items()):
        prefix = job_prefix(job_id)
        rec = recs.get(job_id)  # a Redis error ends the sweep here: nothing is guessed
        if rec is None:
            if now - newest > keep.orphan_grace_s:
                out.objects_deleted += store.delete_prefix(prefix)
                out.orphans_deleted.append(job_id)
                log.info("job %s: no record; its objects are deleted", job_id)
            continue
        if rec.get("state") not in TERMINAL_STATES:
            continue
        age = now - finished_at(rec)
        if age > keep.artifact_s:
            out.objects_deleted += store.delete_prefix(prefix)
            recs.delete(job_id)
            out.jobs_deleted.append(job_id)
            log.info("job %s: finished %.0f days ago; deleted", job_id, age / 86400)
        elif age > keep.input_s:
            n = store.delete_prefix(prefix + "inputs/") + store.delete_prefix(prefix + "work/")
            if n:
                out.objects_deleted += n
                recs.forget_inputs(job_id, f"the inputs were deleted {keep.input_s / 86400:g} "
                                           "days after the job ended (storage retention)")
                out.inputs_deleted.append(job_id)
                log.info("job %s: finished %.0f days ago; inputs deleted", job_id,
                         age / 86400)
    return out


class Sweeper(threading.Thread):
    """Calls `sweep_once` every `every_s` seconds (the first time soon after start), in
    whichever process takes the Redis lock for that period, until `stop()`."""

    def __init__(self, recs: Records, store: Store, keep: Retention, every_s: float,
                 first_after_s: float = 30.0) -> None:
        super().__init__(daemon=True, name="doppel-sweeper")
        self.recs, self.store, self.keep, self.every_s = recs, store, keep, every_s
        self.first_after_s = first_after_s
        self._stop_event = threading.Event()

    def run(self) -> None:
        wait = min(self.first_after_s, self.every_s)
        while not self._stop_event.wait(wait):
            wait = self.every_s
            try:
                if self.recs.r.set(LOCK, "1", nx=True, ex=max(1, int(self.every_s) - 1)):
                    r = sweep_once(self.recs, self.store, self.keep)
                    if r.objects_deleted:
                        log.info("swept %d objects: inputs of %d jobs, %d jobs, %d orphans",
                                 r.objects_deleted, len(r.inputs_deleted),
                                 len(r.jobs_deleted), len(r.orphans_deleted))
            except redis.RedisError as e:
                log.warning("sweeper: %s", e)
            except Exception:  # a store hiccup: try again next period
                log.exception("sweep failed")

    def stop(self) -> None:
        self._stop_event.set()
