"""Workers under Redis outages: a real `doppel worker`, a real redis-server that the test
stops and starts again (same port, same data: append-only file), and a real job."""

from __future__ import annotations

import os
import subprocess
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
import redis
from rq.job import Job as RQJob
from rq.scheduler import RQScheduler

from doppel import queue as q
from doppel.records import now_iso
from doppel.redis_server import find_redis_server, free_port
from doppel.settings import Settings
from doppel.storage import input_key, open_store
from tests.conftest import stack_env
from tests.servers import Worker, wait_port


class PersistentRedis:
    """redis-server on a fixed port with an fsync-always append-only file in `root`."""

    def __init__(self, root: Path) -> None:
        self.root, self.port = root, free_port()
        self.proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> PersistentRedis:
        self.root.mkdir(parents=True, exist_ok=True)
        self.proc = subprocess.Popen(
            [find_redis_server(), "--port", str(self.port), "--bind", "127.0.0.1",
             "--save", "", "--appendonly", "yes", "--appendfsync", "always",
             "--dir", str(self.root)],
            stdout=open(self.root / "redis.log", "ab"), stderr=subprocess.STDOUT)
        wait_port(self.port, 10, self.proc)
        return self

    def stop(self) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.terminate()  # SIGTERM: Redis flushes the AOF and exits
            self.proc.wait(10)
        # the port must be free before the next start
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                wait_port(self.port, 0.01)
            except TimeoutError:
                return
            time.sleep(0.05)


@pytest.fixture()
def outage_redis(tmp_path):
    r = PersistentRedis(tmp_path / "redis").start()
    yield r
    r.stop()


def settings_for(env: dict[str, str]) -> Settings:
    """The settings a process started with `env` reads."""
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        return Settings()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k)
            else:
                os.environ[k] = v


def make_job(settings: Settings, job_id: str, clip: Path, options: dict) -> None:
    """A job as the API would leave it: its input in the store and a queued record."""
    store = open_store(settings)
    store.put_file(input_key(job_id, 0, clip.name), clip, "video/mp4")
    recs = q.records(q.connect(settings), settings)
    now = now_iso()
    recs.create({
        "id": job_id, "kind": "monocular", "state": "queued", "created_at": now,
        "updated_at": now, "attempt": 0, "options": options,
        "inputs": [{"name": clip.name, "media_type": "video/mp4", "size": clip.stat().st_size,
                    "sha256": "0"}],
        "owner": "local", "inputs_bytes": clip.stat().st_size, "warnings": [], "metrics": {},
        "stage_progress": 0.0, "progress": 0.0,
    })


def get_quietly(recs, job_id: str) -> dict | None:
    try:
        return recs.get(job_id)
    except redis.RedisError:
        return None


def wait_for(what, timeout_s: float, every_s: float = 0.1):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            got = what()
        except redis.RedisError:
            got = None
        if got:
            return got
        time.sleep(every_s)
    raise TimeoutError(f"not within {timeout_s} s")


def scheduled_status(conn: redis.Redis, job_id: str) -> str | None:
    """The RQ job's status once it has left the scheduled registry, else None."""
    status = RQJob.fetch(job_id, connection=conn).get_status(refresh=True)
    value = getattr(status, "value", status)
    return None if value == "scheduled" else value


@pytest.mark.real
def test_a_running_job_and_a_due_retry_ride_out_a_redis_restart(tmp_path, outage_redis, clips):
    env = stack_env(tmp_path, "outage", outage_redis.url)
    settings = settings_for(env)
    conn = q.connect(settings)
    recs = q.records(conn, settings)
    make_job(settings, "outage-run", clips["long"], {"kind": "monocular", "until": "perception"})
    q.enqueue(conn, settings, "outage-run")
    worker = Worker(env, tmp_path / "worker.log", "w-outage").start()
    try:
        wait_for(lambda: (get_quietly(recs, "outage-run") or {}).get("stage") == "perception"
                 and recs.get("outage-run")["stage_progress"] > 0, 120)
        # a retry (RQ's scheduled registry, as Retry(interval=...) leaves it) due mid-outage
        due = datetime.now(UTC) + timedelta(seconds=2)
        q.queue(conn, settings).enqueue_at(due, q.JOB_FUNC, args=("outage-retry",),
                                           job_id="outage-retry")
        outage_redis.stop()
        time.sleep(3)
        outage_redis.start()
        back = datetime.now(UTC)
        # the retry leaves the registry soon after Redis is back (it was due during it)
        wait_for(lambda: scheduled_status(conn, "outage-retry"), 15)
        rq_retry = RQJob.fetch("outage-retry", connection=conn)
        assert rq_retry.enqueued_at.replace(tzinfo=UTC) < max(back, due) + timedelta(seconds=8)
        rec = wait_for(lambda: (r := get_quietly(recs, "outage-run"))
                       and r["state"] not in ("queued", "running") and r, 180)
        assert rec["state"] == "succeeded", (rec, (tmp_path / "worker.log").read_text()[-3000:])
        assert rec["attempt"] == 1  # it went on, it did not start again
        assert worker.proc.poll() is None, "the worker quit"
        # and the worker still takes new work
        q.queue(conn, settings).enqueue_at(datetime.now(UTC), q.JOB_FUNC, args=("after",),
                                           job_id="after")
        assert wait_for(lambda: scheduled_status(conn, "after") == "finished", 30)
    finally:
        worker.stop()


def test_a_new_worker_takes_over_scheduling_from_a_killed_one(tmp_path, outage_redis):
    env = stack_env(tmp_path, "takeover", outage_redis.url) | {
        "DOPPEL_SCHEDULER_LOCK_TTL_S": "3"}
    settings = settings_for(env)
    conn = q.connect(settings)
    lock = RQScheduler.get_locking_key(settings.queue_name)
    first = Worker(env, tmp_path / "w1.log", "w-first").start()
    try:
        holder = wait_for(lambda: conn.get(lock), 60)
        first.kill()  # SIGKILL: no chance to hand the lock back
        assert conn.get(lock) == holder
    finally:
        first.stop()
    second = Worker(env, tmp_path / "w2.log", "w-second").start()
    try:
        due = datetime.now(UTC) + timedelta(seconds=1)
        q.queue(conn, settings).enqueue_at(due, q.JOB_FUNC, args=("takeover",),
                                           job_id="takeover")
        wait_for(lambda: scheduled_status(conn, "takeover"), 40)
        enqueued = RQJob.fetch("takeover", connection=conn).enqueued_at.replace(tzinfo=UTC)
        # within the lock's TTL (3 s) and the new worker's start-up, not RQ's 61 s + 10 min
        assert enqueued < due + timedelta(seconds=20), (enqueued, due)
        assert conn.get(lock) != holder
    finally:
        second.stop()
