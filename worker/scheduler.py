"""Moving due jobs (retries waiting out their interval) onto the queue, from a thread of
every worker.

RQ's own scheduler is a forked child that dies on the first Redis error and holds a lock
for 61 s that only the worker which started it refreshes; its worker restarts it every
10 minutes at best. This one is a thread that rides out Redis outages, ticks once a
second, and takes the queue's scheduler lock (RQ's key, so RQ tools still show who
schedules) with a TTL of ``scheduler_lock_ttl_s``: when its worker dies, another worker
takes over within that many seconds.
"""

from __future__ import annotations

import logging
import threading

import redis
from rq.scheduler import RQScheduler
from rq.scripts import acquire_or_refresh_lock, release_lock

log = logging.getLogger("doppel.scheduler")


class Scheduler(threading.Thread):
    """Every `every_s` seconds: hold the lock of `queue_name` (TTL `lock_ttl_s` seconds)
    if no live scheduler holds it, and if held, enqueue every job whose time has come."""

    def __init__(self, conn: redis.Redis, queue_name: str, lock_ttl_s: int,
                 every_s: float = 1.0) -> None:
        super().__init__(daemon=True, name="doppel-scheduler")
        self.queue_name, self.lock_ttl_s, self.every_s = queue_name, lock_ttl_s, every_s
        self.rq = RQScheduler([queue_name], connection=conn)
        self.lock_key = RQScheduler.get_locking_key(queue_name)
        self._stop_event = threading.Event()
        self.holds_lock = False

    def tick(self) -> bool:
        """One round; True when this worker holds the lock (and so scheduled)."""
        outcome = acquire_or_refresh_lock(self.rq.connection, self.lock_key, self.rq.name,
                                          self.lock_ttl_s)
        if outcome == "taken":
            if self.holds_lock:
                log.info("scheduler lock of %s taken over by another worker", self.queue_name)
            self.holds_lock = False
            return False
        if not self.holds_lock:
            log.info("scheduling the jobs of %s", self.queue_name)
        self.holds_lock = True
        self.rq._acquired_locks = {self.queue_name}  # what enqueue_scheduled_jobs reads
        self.rq.enqueue_scheduled_jobs()
        return True

    def run(self) -> None:
        while not self._stop_event.is_set():
            try:
                self.tick()
            except redis.RedisError as e:  # the connection rode out what it could
                log.warning("scheduler: %s", e)
            except Exception:  # never let the thread die: scheduling must go on
                log.exception("scheduler round failed")
            self._stop_event.wait(self.every_s)

    def stop(self) -> None:
        """Stop ticking and hand the lock back, so another worker takes over at once."""
        self._stop_event.set()
        if self.is_alive():
            self.join(timeout=5)
        if self.holds_lock:
            try:
                release_lock(self.rq.connection, self.lock_key, self.rq.name)
            except redis.RedisError:
                pass  # it expires by itself within lock_ttl_s
            self.holds_lock = False
