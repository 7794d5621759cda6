"""Webhooks against a real receiver on 127.0.0.1: signed, retried, recorded, for every way
a job ends (its worker, the API at upload or on cancel, the reaper)."""

from __future__ import annotations

import hashlib
import hmac
import json
import threading
import time
import uuid
from datetime import UTC, datetime, timedelta
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest
import redis

from doppel.records import Records
from tests.helpers.jobs import QUICK, submit
from tests.helpers.stacks import WEBHOOK_SECRET
from tests.servers import wait_state


class Receiver:
    """An HTTP server on 127.0.0.1 that keeps every POST and answers each path with the
    statuses given for it, in turn (200 once they run out)."""

    def __init__(self) -> None:
        self.calls: dict[str, list[tuple[dict, bytes]]] = {}
        self.script: dict[str, list[int]] = {}
        recv = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # noqa: N802 (http.server's name)
                body = self.rfile.read(int(self.headers["Content-Length"]))
                recv.calls.setdefault(self.path, []).append((dict(self.headers), body))
                todo = recv.script.get(self.path) or []
                self.send_response(todo.pop(0) if todo else 200)
                self.end_headers()

            def log_message(self, *args) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def url(self, path: str, statuses: list[int] | None = None) -> str:
        self.script[path] = list(statuses or [])
        return f"http://127.0.0.1:{self.server.server_port}{path}"

    def wait(self, path: str, n: int, timeout_s: float = 30) -> list[tuple[dict, bytes]]:
        deadline = time.monotonic() + timeout_s
        while len(self.calls.get(path, [])) < n:
            assert time.monotonic() < deadline, f"{path}: {len(self.calls.get(path, []))}/{n}"
            time.sleep(0.05)
        return self.calls[path]


@pytest.fixture(scope="module")
def receiver():
    r = Receiver()
    yield r
    r.server.shutdown()


def signed_job(headers: dict, body: bytes) -> dict:
    """The delivered job, once its signature (HMAC-SHA256 of "<timestamp>." + body under
    the stack's secret) and its timestamp (within 5 minutes) are checked."""
    ts = headers["Doppel-Timestamp"]
    want = hmac.new(WEBHOOK_SECRET.encode(), f"{ts}.".encode() + body,
                    hashlib.sha256).hexdigest()
    assert headers["Doppel-Signature"] == f"v1={want}"
    assert abs(time.time() - int(ts)) < 300
    return json.loads(body)


def deliveries(client, job_id: str, n: int, timeout_s: float = 30) -> list[dict]:
    deadline = time.monotonic() + timeout_s
    while True:
        got = client.get(f"/v1/jobs/{job_id}").json()["webhook_deliveries"]
        if len(got) >= n or time.monotonic() > deadline:
            return got
        time.sleep(0.1)


def test_a_failed_upload_is_delivered_and_retried_until_received(client, clips, receiver):
    url = receiver.url("/flaky", [500])
    r = submit(client, clips["empty"], QUICK | {"webhook": url})
    assert r.status_code == 422
    job_id = r.json()["error"]["job_id"]
    (h1, b1), (h2, b2) = receiver.wait("/flaky", 2)
    first, second = signed_job(h1, b1), signed_job(h2, b2)
    assert first["id"] == second["id"] == job_id and first["state"] == "failed"
    assert first["error"]["code"] == "empty_file"
    assert h1["Doppel-Delivery"] == f"{job_id}.1" and h2["Doppel-Delivery"] == f"{job_id}.2"
    assert "webhook_secret" not in first and "owner" not in first
    assert [d["attempt"] for d in second["webhook_deliveries"]] == [1]  # as it stood
    got = deliveries(client, job_id, 2)
    assert [(d["attempt"], d["status_code"]) for d in got] == [(1, 500), (2, 200)]
    assert "500" in got[0]["error"] and got[1]["error"] is None
    assert datetime.fromisoformat(got[0]["at"]) <= datetime.fromisoformat(got[1]["at"])
    time.sleep(1.0)
    assert len(receiver.calls["/flaky"]) == 2  # received: no more tries


def test_succeeded_and_cancelled_jobs_are_delivered(client, clips, receiver):
    ok = submit(client, clips["small"], QUICK | {"webhook": receiver.url("/done")}).json()
    gone = submit(client, clips["small"], QUICK | {"webhook": receiver.url("/gone")}).json()
    assert client.post(f"/v1/jobs/{gone['id']}/cancel").status_code == 200
    wait_state(client, ok["id"], {"succeeded"}, 120)
    (h, b), = receiver.wait("/done", 1)
    job = signed_job(h, b)
    assert job["id"] == ok["id"] and job["state"] == "succeeded" and job["metrics"]
    (h, b), = receiver.wait("/gone", 1)
    assert signed_job(h, b)["state"] == "cancelled"
    assert deliveries(client, ok["id"], 1)[0]["status_code"] == 200


def test_a_job_the_reaper_fails_is_delivered(client, local_env, receiver):
    # a running job whose worker is gone (no heartbeat): the API's reaper fails it
    recs = Records(redis.Redis.from_url(local_env["DOPPEL_REDIS_URL"]), 3600)
    job_id = uuid.uuid4().hex
    old = (datetime.now(UTC) - timedelta(seconds=60)).isoformat()
    recs.create({"id": job_id, "kind": "monocular", "state": "queued", "created_at": old,
                 "updated_at": old, "owner": "local", "inputs": [], "warnings": [],
                 "options": QUICK | {"webhook": receiver.url("/lost")},
                 "webhook_secret": WEBHOOK_SECRET})
    recs.update(job_id, state="running", worker="w-gone")
    recs.r.hset(f"doppel:job:{job_id}", "updated_at", json.dumps(old))
    (h, b), = receiver.wait("/lost", 1)
    job = signed_job(h, b)
    assert job["state"] == "failed" and job["error"]["code"] == "worker_lost"
    recs.delete(job_id)


@pytest.mark.parametrize("url", ["ftp://127.0.0.1/x", "file:///etc/passwd", "127.0.0.1:9/x",
                                 "http://"])
def test_a_webhook_that_is_not_http_is_refused(client, clips, url):
    r = submit(client, clips["small"], QUICK | {"webhook": url})
    assert r.status_code == 422
    err = r.json()["error"]
    assert err["code"] == "invalid_options" and err["field"] == "options.webhook"
    assert "http" in err["message"] and "job_id" not in err
