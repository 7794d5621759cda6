"""`doppel worker`: an RQ worker on the Doppel queue, with the lost-job reaper, the
retry scheduler and the storage sweeper (`doppel.sweeper`) beside it as threads.

Scale out by starting more of these, on any machine that reaches the same Redis and
object store; RQ hands each job to exactly one of them.

Redis outages: every Redis command of the worker (and of the job it runs) retries for up
to ``redis_ride_out_s`` seconds, so a shorter outage only pauses the job, which then goes
on. Should RQ's loop still give up (a longer outage), the worker waits for Redis with
backoff, lets a running job finish, and starts RQ's loop again; it never exits on its own
unless asked to (SIGTERM/SIGINT) or in ``--burst`` mode.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import uuid

import redis
from rq import Worker

from doppel import queue as q
from doppel.reaper import Reaper
from doppel.settings import Settings
from doppel.storage import open_store
from doppel.sweeper import Retention, Sweeper
from doppel.webhooks import Sender
from worker.scheduler import Scheduler

log = logging.getLogger("doppel.worker")

# Waits between tries to reach Redis again after RQ's loop gave up, seconds.
BACKOFF_S = (0.5, 1, 2, 4, 8)


def preload() -> None:
    """Import the heavy libraries once in the parent, so each forked job starts warm."""
    os.environ.setdefault("GLOG_minloglevel", "2")
    import cv2  # noqa: F401
    import mediapipe  # noqa: F401
    import torch  # noqa: F401


class DoppelWorker(Worker):
    """RQ's forking worker that remembers whether it was asked to stop (so an exit of
    RQ's loop for any other reason is known to be one)."""

    stop_asked = False

    def request_stop(self, signum, frame) -> None:  # noqa: ANN001 (RQ's signature)
        self.stop_asked = True
        super().request_stop(signum, frame)


def wait_for_redis(conn: redis.Redis, stop: threading.Event) -> bool:
    """Ping until Redis answers (backing off per BACKOFF_S); False if `stop` is set first."""
    for n in range(1_000_000):
        try:
            conn.ping()
            return True
        except redis.RedisError as e:
            wait = BACKOFF_S[min(n, len(BACKOFF_S) - 1)]
            log.warning("Redis unreachable (%s); trying again in %s s", e, wait)
            if stop.wait(wait):
                return False
    return False


def finish_horse(worker: Worker) -> None:
    """Wait for the job a dead RQ loop left running: it records its own end (its Redis
    commands ride out the outage too); a new loop must not run a second job beside it."""
    pid = worker._horse_pid
    if pid and pid > 0:
        log.warning("waiting for the running job (work horse %s) to finish", pid)
        try:
            os.waitpid(pid, 0)
        except ChildProcessError:
            pass


def work(settings: Settings, name: str | None = None, burst: bool = False) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    conn = q.connect(settings, ride_out_s=settings.redis_ride_out_s)
    recs = q.records(conn, settings)
    reaper = Reaper(recs, settings.reaper_s, grace_s=settings.heartbeat_ttl_s)
    scheduler = Scheduler(conn, settings.queue_name, settings.scheduler_lock_ttl_s)
    name = name or f"{socket.gethostname()}.{os.getpid()}.{uuid.uuid4().hex[:6]}"
    sweeper = Sweeper(recs, open_store(settings), Retention.from_settings(settings),
                      settings.sweep_s)
    reaper.start()
    Sender(recs, settings).start()  # daemon: goes with the process
    if burst:
        scheduler.tick()  # what is due now, then the queue until it is empty
    else:
        scheduler.start()
        if settings.sweep_s > 0:
            sweeper.start()
    preload()
    stop = threading.Event()
    try:
        while True:
            worker = DoppelWorker([q.queue(conn, settings)], connection=conn, name=name)
            try:
                worker.work(with_scheduler=False, burst=burst, logging_level="INFO")
            except redis.RedisError as e:
                log.warning("RQ's loop ended on a Redis error: %s", e)
            if burst or worker.stop_asked:
                return
            # RQ's loop gave up (it logs why): ride it out and start it again.
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, lambda *_: stop.set())
            finish_horse(worker)
            if not wait_for_redis(conn, stop):
                return
            try:
                worker.register_death()  # so the same name can register again
            except redis.RedisError:
                continue
            log.warning("Redis is back: restarting worker %s", name)
    finally:
        sweeper.stop()
        scheduler.stop()
        reaper.stop()
