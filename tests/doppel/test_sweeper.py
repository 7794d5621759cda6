"""Storage retention against the real local store and the real SeaweedFS S3, with job
records in the real Redis: what the sweeper deletes, and what it must never delete."""

from __future__ import annotations

import time
from datetime import UTC, datetime

import pytest

from doppel import queue as q
from doppel.settings import Settings
from doppel.storage import artifact_key, input_key, job_prefix
from doppel.storage.local import LocalStore
from doppel.storage.s3 import S3Store
from doppel.sweeper import Retention, sweep_once

DAY = 86400.0
KEEP = Retention(input_s=7 * DAY, artifact_s=30 * DAY, orphan_grace_s=DAY)


@pytest.fixture(params=["local", "s3"])
def store(request, tmp_path):
    if request.param == "local":
        return LocalStore(tmp_path / "store")
    sw = request.getfixturevalue("seaweed")
    return S3Store(endpoint_url=sw.endpoint, bucket=f"sweep{time.time_ns()}",
                   region="us-east-1", access_key=sw.ACCESS, secret_key=sw.SECRET)


@pytest.fixture()
def recs(redis_server):
    settings = Settings(redis_url=redis_server.url.rsplit("/", 1)[0] + "/9")
    conn = q.connect(settings)
    conn.flushdb()
    return q.records(conn, settings)


def iso(t: float) -> str:
    return datetime.fromtimestamp(t, UTC).isoformat()


def put_job(store, recs, job_id: str, state: str | None, ended_days_ago: float = 0.0,
            created_days_ago: float = 0.0) -> None:
    """A job's input, intermediate and artifact objects; its record unless `state` is None."""
    store.put_bytes(input_key(job_id, 0, "me.mp4"), b"footage" * 100, "video/mp4")
    store.put_bytes(job_prefix(job_id) + "work/mask.png", b"mask", "image/png")
    store.put_bytes(artifact_key(job_id, "avatar.glb"), b"glTF", "model/gltf-binary")
    if state is None:
        return
    now = time.time()
    rec = {"id": job_id, "kind": "monocular", "state": state, "owner": "o",
           "created_at": iso(now - created_days_ago * DAY),
           "updated_at": iso(now - ended_days_ago * DAY), "inputs_bytes": 700,
           "warnings": []}
    if state in ("succeeded", "failed", "cancelled"):
        rec["finished_at"] = iso(now - ended_days_ago * DAY)
    recs.create(rec)


def keys(store, job_id: str) -> list[str]:
    return sorted(k.split("/", 2)[2] for k in store.modified(job_prefix(job_id)))


ALL = ["artifacts/avatar.glb", "inputs/00_me.mp4", "work/mask.png"]


def test_retention_by_state_and_age(store, recs):
    put_job(store, recs, "queued-old", "queued", created_days_ago=400)
    put_job(store, recs, "running-old", "running", ended_days_ago=400, created_days_ago=400)
    put_job(store, recs, "done-fresh", "succeeded", ended_days_ago=1)
    put_job(store, recs, "done-10d", "succeeded", ended_days_ago=10)
    put_job(store, recs, "failed-10d", "failed", ended_days_ago=10)
    put_job(store, recs, "done-40d", "cancelled", ended_days_ago=40)
    assert recs.usage_bytes("o") == 6 * 700

    # a year from now by the objects' clock: only the records' ages decide
    report = sweep_once(recs, store, KEEP, now=time.time() + 0.5 * DAY)

    # never the inputs of a job that can still run, however old
    assert keys(store, "queued-old") == ALL and keys(store, "running-old") == ALL
    assert keys(store, "done-fresh") == ALL
    for job_id in ("done-10d", "failed-10d"):  # past the input retention: inputs go
        assert keys(store, job_id) == ["artifacts/avatar.glb"]
        rec = recs.get(job_id)
        assert rec["inputs_bytes"] == 0 and "storage retention" in rec["warnings"][0]
    assert keys(store, "done-40d") == [] and recs.get("done-40d") is None
    assert sorted(report.inputs_deleted) == ["done-10d", "failed-10d"]
    assert report.jobs_deleted == ["done-40d"]
    assert recs.usage_bytes("o") == 3 * 700  # queued, running, fresh

    again = sweep_once(recs, store, KEEP, now=time.time() + 0.5 * DAY)
    assert again.objects_deleted == 0  # a second sweep finds nothing more to do


def test_orphans_go_only_after_the_grace(store, recs):
    put_job(store, recs, "orphan", None)  # objects written, record not (yet, or expired)
    put_job(store, recs, "kept", "succeeded", ended_days_ago=1)

    assert sweep_once(recs, store, KEEP).orphans_deleted == []  # being created, maybe
    assert keys(store, "orphan") == ALL

    report = sweep_once(recs, store, KEEP, now=time.time() + KEEP.orphan_grace_s + 60)
    assert report.orphans_deleted == ["orphan"] and keys(store, "orphan") == []
    assert keys(store, "kept") == ALL


def test_records_lost_with_redis_leave_orphans_that_are_swept(store, recs):
    """The embedded Redis keeps nothing over a restart: every job becomes an orphan."""
    put_job(store, recs, "before-restart", "succeeded", ended_days_ago=0)
    recs.r.flushdb()  # what a restart without persistence leaves
    report = sweep_once(recs, store, KEEP, now=time.time() + KEEP.orphan_grace_s + 60)
    assert report.orphans_deleted == ["before-restart"]
    assert store.modified("jobs/") == {}
