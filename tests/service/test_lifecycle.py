"""Cancel of a queued job, a worker killed mid-job, and transient-failure retries, each on
its own stack (own Redis database and queue) so the shared worker does not interfere."""

from __future__ import annotations

import json
import time

import httpx
import pytest

from tests.helpers.jobs import QUICK
from tests.helpers.stacks import stack_env
from tests.servers import Api, Worker, wait_state

pytestmark = pytest.mark.real


def submit(c: httpx.Client, path, options=None) -> dict:
    with open(path, "rb") as f:
        r = c.post("/v1/jobs", files={"files": (path.name, f)},
                   data={"options": json.dumps(options or QUICK)})
    assert r.status_code == 202, r.text
    return r.json()


@pytest.fixture()
def stack(root, redis_server, request):
    """An API with no worker yet on its own Redis database; yields (env, api, client)."""
    db = {"cancel": 2, "kill": 3, "scale": 8}[request.param]
    env = stack_env(root, request.param, redis_server.url.rsplit("/", 1)[0] + f"/{db}")
    a = Api(env, root / f"api-{request.param}.log").start()
    with httpx.Client(base_url=a.url, timeout=30) as c:
        yield env, a, c
    a.stop()


@pytest.mark.parametrize("stack", ["cancel"], indirect=True)
def test_cancel_queued_job_never_runs(stack, root, clips):
    env, _, c = stack
    job = submit(c, clips["small"])
    assert c.get(f"/v1/jobs/{job['id']}").json()["state"] == "queued"
    r = c.post(f"/v1/jobs/{job['id']}/cancel")
    assert r.status_code == 200 and r.json()["state"] == "cancelled"
    w = Worker(env, root / "worker-cancel.log", "w-cancel").start()
    try:
        after = submit(c, clips["small"])  # the worker is alive and takes new work
        wait_state(c, after["id"], {"succeeded"}, 90)
        j = c.get(f"/v1/jobs/{job['id']}").json()
        assert j["state"] == "cancelled" and j["started_at"] is None and j["worker"] is None
        assert c.get(f"/v1/jobs/{job['id']}/artifacts").json()["items"] == []
        assert c.get(f"/v1/jobs/{job['id']}/inputs/0").status_code == 200
    finally:
        w.stop()


@pytest.mark.parametrize("stack", ["kill"], indirect=True)
def test_worker_killed_mid_job_shows_worker_lost(stack, root, clips):
    env, _, c = stack
    w = Worker(env, root / "worker-kill.log", "w-doomed").start()
    job = submit(c, clips["long"], QUICK | {"max_frames": 1000})
    running = wait_state(c, job["id"], {"running"}, 90, stage="perception")
    assert running["worker"] == "w-doomed"
    w.kill()  # SIGKILL the worker and its work horse
    t0 = time.monotonic()
    lost = wait_state(c, job["id"], {"failed"}, 30)
    waited = time.monotonic() - t0
    # heartbeat TTL 4 s + reaper period 1 s in this stack
    assert waited < 4 + 1 + 3, waited
    assert lost["error"]["code"] == "worker_lost"
    assert "w-doomed" in lost["error"]["message"]
    assert c.get(f"/v1/jobs/{job['id']}/inputs/0").status_code == 200
    # a new worker picks up new work
    w2 = Worker(env, root / "worker-kill2.log", "w-after").start()
    try:
        nxt = submit(c, clips["small"])
        assert wait_state(c, nxt["id"], {"succeeded"}, 90)["worker"] == "w-after"
    finally:
        w2.stop()


@pytest.mark.parametrize("stack", ["scale"], indirect=True)
def test_two_workers_share_the_queue_each_job_runs_once(stack, root, clips):
    env, _, c = stack
    jobs = [submit(c, clips["small"]) for _ in range(4)]
    ws = [Worker(env, root / f"worker-scale{i}.log", f"w-scale{i}").start() for i in range(2)]
    try:
        done = [wait_state(c, j["id"], {"succeeded"}, 120) for j in jobs]
    finally:
        for w in ws:
            w.stop()
    assert all(d["attempt"] == 1 for d in done)
    assert {d["worker"] for d in done} <= {"w-scale0", "w-scale1"}
    for d in done:
        arts = c.get(f"/v1/jobs/{d['id']}/artifacts").json()["items"]
        assert sorted(a["name"] for a in arts) == ["keypoints.json", "metrics.json",
                                                   "preview.png"]
