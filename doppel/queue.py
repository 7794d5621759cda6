"""RQ glue: the connection, enqueueing a job, and stopping a running one."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import redis
from redis.backoff import ExponentialBackoff
from redis.retry import Retry as RedisRetry
from rq import Queue, Retry
from rq.command import send_stop_job_command
from rq.exceptions import InvalidJobOperation, NoSuchJobError
from rq.job import Job as RQJob

from doppel import defaults
from doppel.records import Records
from doppel.settings import Settings

# The one job function; it lives in the worker package and is imported by RQ by name.
JOB_FUNC = "worker.runner.run_job"


class RideOut(RedisRetry):
    """A redis-py retry policy that keeps retrying a command on connection errors and
    time-outs for up to `budget_s` seconds (backing off 0.1 s, 0.2 s, ... up to 1 s), so a
    Redis restart or network blip shorter than that only pauses the caller."""

    def __init__(self, budget_s: float) -> None:
        super().__init__(ExponentialBackoff(cap=1.0, base=0.1), retries=1_000_000)
        self.budget_s = budget_s

    def call_with_retry(self, do: Callable[[], Any], fail: Callable[..., Any],
                        is_retryable: Callable[[Exception], bool] | None = None,
                        with_failure_count: bool = False) -> Any:
        deadline = time.monotonic() + self.budget_s
        self._backoff.reset()
        failures = 0
        while True:
            try:
                return do()
            except self._supported_errors as error:
                if is_retryable is not None and not is_retryable(error):
                    raise
                failures += 1
                if with_failure_count:
                    fail(error, failures)
                else:
                    fail(error)
                delay = self._backoff.compute(failures)
                if time.monotonic() + delay > deadline:
                    raise
                time.sleep(delay)


def connect(settings: Settings, ride_out_s: float = 0.0) -> redis.Redis:
    """The Redis client for `settings.redis_url`. With `ride_out_s` > 0 every command
    retries through an outage of up to that many seconds (workers); with 0 a command fails
    after redis-py's few quick retries and within `API_SOCKET_TIMEOUT_S` (the API, which
    answers 503 instead of waiting, and whose hot routes call Redis from the event loop)."""
    if not settings.redis_url:
        raise RuntimeError("DOPPEL_REDIS_URL is not set (doppel serve starts one if empty)")
    extra: dict[str, Any] = {"socket_connect_timeout": 2.0,
                             "socket_timeout": defaults.API_SOCKET_TIMEOUT_S}
    if ride_out_s > 0:
        extra = {"retry": RideOut(ride_out_s), "socket_connect_timeout": 2.0}
    return redis.Redis.from_url(settings.redis_url, health_check_interval=30, **extra)


def records(conn: redis.Redis, settings: Settings) -> Records:
    return Records(conn, settings.record_ttl_s)


def queue(conn: redis.Redis, settings: Settings) -> Queue:
    return Queue(settings.queue_name, connection=conn)


def enqueue(conn: redis.Redis, settings: Settings, job_id: str) -> None:
    """Queue the job function for `job_id`; RQ's job id is ours."""
    queue(conn, settings).enqueue_call(
        JOB_FUNC,
        args=(job_id,),
        job_id=job_id,
        timeout=settings.job_timeout_s,
        result_ttl=settings.result_ttl_s,
        failure_ttl=settings.failure_ttl_s,
        retry=Retry(max=settings.retry_max, interval=settings.retry_intervals_s)
        if settings.retry_max
        else None,
        description=f"doppel job {job_id}",
    )


def dequeue_or_stop(conn: redis.Redis, job_id: str) -> None:
    """Take a queued job off the queue, or kill the work horse of a running one."""
    try:
        job = RQJob.fetch(job_id, connection=conn)
    except NoSuchJobError:
        return
    status = job.get_status(refresh=True)
    if status in ("queued", "deferred", "scheduled"):
        try:
            job.cancel()
        except InvalidJobOperation:
            pass
    elif status == "started":
        try:
            send_stop_job_command(conn, job_id)
        except InvalidJobOperation:
            pass


def delete_rq_job(conn: redis.Redis, job_id: str) -> None:
    try:
        RQJob.fetch(job_id, connection=conn).delete()
    except NoSuchJobError:
        pass
