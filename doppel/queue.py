"""RQ glue: the connection, enqueueing a job, and stopping a running one."""

from __future__ import annotations

import redis
from rq import Queue, Retry
from rq.command import send_stop_job_command
from rq.exceptions import InvalidJobOperation, NoSuchJobError
from rq.job import Job as RQJob

from doppel.records import Records
from doppel.settings import Settings

# The one job function; it lives in the worker package and is imported by RQ by name.
JOB_FUNC = "worker.runner.run_job"


def connect(settings: Settings) -> redis.Redis:
    if not settings.redis_url:
        raise RuntimeError("DOPPEL_REDIS_URL is not set (doppel serve starts one if empty)")
    return redis.Redis.from_url(settings.redis_url, health_check_interval=30)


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
