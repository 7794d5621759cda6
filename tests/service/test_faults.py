"""The API under outages: Redis stopped and started (and its keyring lost with it), the
S3 store stopped and started. Every answer is 503 with Retry-After in the error shape, keys
never switch off, and an Idempotency-Key whose request failed can be retried."""

from __future__ import annotations

import httpx
import pytest

from doppel.redis_server import EmbeddedRedis
from tests.conftest import stack_env
from tests.servers import Api, SeaweedS3
from tests.service.test_access import cli

pytestmark = pytest.mark.real


def routes(job_id: str) -> list[tuple[str, str]]:
    return [("GET", "/v1/jobs"), ("POST", "/v1/jobs"), ("GET", f"/v1/jobs/{job_id}"),
            ("POST", f"/v1/jobs/{job_id}/cancel"), ("DELETE", f"/v1/jobs/{job_id}"),
            ("GET", f"/v1/jobs/{job_id}/artifacts"),
            ("GET", f"/v1/jobs/{job_id}/artifacts/metrics.json"),
            ("GET", f"/v1/jobs/{job_id}/inputs/0")]


def call(c: httpx.Client, method: str, path: str, clip) -> httpx.Response:
    if method == "POST" and path == "/v1/jobs":
        return c.post(path, files={"files": (clip.name, clip.read_bytes())})
    return c.request(method, path)


def assert_unavailable(r: httpx.Response, what: str) -> None:
    assert r.status_code == 503, (what, r.status_code, r.text)
    assert r.json()["error"]["code"] == "unavailable", what
    assert int(r.headers["retry-after"]) >= 1, what


@pytest.fixture(scope="module")
def own_redis(root):
    r = EmbeddedRedis(data_dir=root / "redis-faults").start()
    yield r
    r.stop()


@pytest.fixture(scope="module")
def keyed_api(root, own_redis):
    """An API whose keyring lives in a Redis the tests may stop and restart (empty)."""
    env = stack_env(root, "faults", own_redis.url)
    token = cli(env, "keys", "create", "--name", "ops")
    a = Api(env, root / "api-faults.log").start()
    yield env, a, token
    a.stop()


def restart(r: EmbeddedRedis) -> None:
    r.stop()
    r.start()  # same port, no persistence: an empty Redis, the keyring gone


def test_keys_stay_required_when_the_keyring_vanishes(keyed_api, own_redis, clips):
    env, api, token = keyed_api
    with httpx.Client(base_url=api.url, timeout=30) as c:
        assert c.get("/v1/jobs").status_code == 401
        restart(own_redis)
        for r in (c.get("/v1/jobs"), c.get("/v1/jobs", headers={"Authorization":
                                                                  f"Bearer {token}"}),
                  c.post("/v1/jobs", files={"files": ("a.mp4", clips["small"].read_bytes())})):
            assert_unavailable(r, "empty keyring")
            assert "keyring" in r.json()["error"]["message"]
        fresh = cli(env, "keys", "create", "--name", "ops-again")
        assert c.get("/v1/jobs").status_code == 401
        assert c.get("/v1/jobs", headers={"Authorization": f"Bearer {token}"}).status_code == 401
        assert c.get("/v1/jobs", headers={"Authorization": f"Bearer {fresh}"}).status_code == 200


def test_every_v1_route_answers_503_while_redis_is_down(keyed_api, own_redis, clips):
    env, api, _ = keyed_api
    restart(own_redis)
    token = cli(env, "keys", "create", "--name", "ops-down")
    with httpx.Client(base_url=api.url, timeout=30,
                      headers={"Authorization": f"Bearer {token}"}) as c:
        job = c.post("/v1/jobs", files={"files": ("a.mp4", clips["small"].read_bytes())})
        assert job.status_code == 202, job.text
        own_redis.stop()
        try:
            for method, path in routes(job.json()["id"]):
                assert_unavailable(call(c, method, path, clips["small"]), f"{method} {path}")
            assert c.get("/healthz").status_code == 200
            assert c.get("/readyz").status_code == 503
        finally:
            own_redis.start()
        again = cli(env, "keys", "create", "--name", "ops-down")  # the restart emptied it
        assert c.get("/v1/jobs", headers={"Authorization": f"Bearer {again}"}).status_code == 200


@pytest.fixture(scope="module")
def own_s3(root):
    s = SeaweedS3(root / "seaweed-faults").start()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def s3_fault_api(root, redis_server, own_s3):
    env = stack_env(root, "s3faults", redis_server.url.rsplit("/", 1)[0] + "/7")
    a = Api(env | own_s3.env("faults"), root / "api-s3faults.log").start()  # no worker
    yield a
    a.stop()


def test_s3_outage_answers_503_and_a_failed_idempotent_post_can_be_retried(
        s3_fault_api, own_s3, clips):
    body = clips["small"].read_bytes()
    idem = {"Idempotency-Key": "upload-during-outage"}
    with httpx.Client(base_url=s3_fault_api.url, timeout=60) as c:
        job = c.post("/v1/jobs", files={"files": ("a.mp4", body)})
        assert job.status_code == 202, job.text
        jid = job.json()["id"]
        before = c.get("/v1/jobs").json()["total"]
        own_s3.stop()
        try:
            for method, path in [("GET", f"/v1/jobs/{jid}/artifacts"),
                                 ("GET", f"/v1/jobs/{jid}/artifacts/metrics.json"),
                                 ("GET", f"/v1/jobs/{jid}/inputs/0")]:
                assert_unavailable(c.request(method, path), path)
            r = c.post("/v1/jobs", files={"files": ("a.mp4", body)}, headers=idem)
            assert_unavailable(r, "POST")
            assert c.get("/v1/jobs").json()["total"] == before  # no record without files
        finally:
            own_s3.start()
        again = c.post("/v1/jobs", files={"files": ("a.mp4", body)}, headers=idem)
        assert again.status_code == 202, again.text
        replay = c.post("/v1/jobs", files={"files": ("a.mp4", body)}, headers=idem)
        assert replay.json()["id"] == again.json()["id"]
        kept = c.get(f"/v1/jobs/{again.json()['id']}/inputs/0", follow_redirects=True)
        assert kept.content == body
