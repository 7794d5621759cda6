"""API keys: hashed at rest, jobs private to their key, per-key limits, and no listening
beyond loopback without keys."""

from __future__ import annotations

import json
import subprocess
import sys

import httpx
import pytest

from service.keys import hash_token
from tests.helpers.stacks import stack_env
from tests.servers import ROOT, Api

pytestmark = pytest.mark.real

SETTINGS_TOKEN = "dpl_from-settings-0123456789"


def cli(env: dict, *args: str) -> str:
    import os

    out = subprocess.run([sys.executable, "-m", "cli", *args], env={**os.environ, **env},
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


@pytest.fixture(scope="module")
def keyed(root, redis_server):
    env = stack_env(root, "keys", redis_server.url.rsplit("/", 1)[0] + "/4")
    env["DOPPEL_API_KEY_HASHES"] = json.dumps([hash_token(SETTINGS_TOKEN)])
    tokens = {
        "alice": cli(env, "keys", "create", "--name", "alice"),
        "bob": cli(env, "keys", "create", "--name", "bob", "--max-jobs-in-flight", "1"),
        "carol": cli(env, "keys", "create", "--name", "carol",
                     "--max-stored-upload-bytes", "1000"),
    }
    a = Api(env, root / "api-keys.log").start()  # no worker: jobs stay queued
    yield env, a, tokens
    a.stop()


def client(api: Api, token: str | None) -> httpx.Client:
    h = {"Authorization": f"Bearer {token}"} if token else {}
    return httpx.Client(base_url=api.url, headers=h, timeout=30)


def post(c: httpx.Client, path) -> httpx.Response:
    with open(path, "rb") as f:
        return c.post("/v1/jobs", files={"files": (path.name, f)})


def test_keys_are_stored_hashed(keyed, redis_server):
    import redis

    env, _, tokens = keyed
    r = redis.Redis.from_url(env["DOPPEL_REDIS_URL"])
    stored = r.hkeys("doppel:keys")
    assert hash_token(tokens["alice"]).encode() in stored
    dump = b"".join(stored) + b"".join(r.hvals("doppel:keys"))
    assert all(t.encode() not in dump for t in tokens.values())
    listed = cli(env, "keys", "list")
    assert "alice" in listed and tokens["alice"] not in listed
    assert cli(env, "keys", "hash", "abc") == hash_token("abc")


def test_requests_without_a_valid_key_get_401(keyed, clips):
    _, api, _ = keyed
    for tok in (None, "dpl_wrong"):
        with client(api, tok) as c:
            r = c.get("/v1/jobs")
            assert r.status_code == 401
            assert r.json()["error"]["code"] == "unauthorized"
            assert r.headers["www-authenticate"] == "Bearer"
    with client(api, None) as c:
        assert c.get("/healthz").status_code == 200  # probes need no key


def test_a_job_is_invisible_to_other_keys(keyed, clips):
    _, api, tokens = keyed
    with client(api, tokens["alice"]) as a, client(api, SETTINGS_TOKEN) as other:
        job = post(a, clips["small"]).json()
        jid = job["id"]
        assert a.get(f"/v1/jobs/{jid}").status_code == 200
        for method, path in [("GET", f"/v1/jobs/{jid}"), ("GET", f"/v1/jobs/{jid}/artifacts"),
                             ("GET", f"/v1/jobs/{jid}/inputs/0"),
                             ("GET", f"/v1/jobs/{jid}/artifacts/metrics.json"),
                             ("POST", f"/v1/jobs/{jid}/cancel"), ("DELETE", f"/v1/jobs/{jid}")]:
            r = other.request(method, path)
            assert r.status_code == 404, (method, path, r.text)
            assert r.json()["error"]["code"] == "not_found"
        assert jid not in [j["id"] for j in other.get("/v1/jobs").json()["items"]]
        assert jid in [j["id"] for j in a.get("/v1/jobs").json()["items"]]
        assert a.get(f"/v1/jobs/{jid}/inputs/0").status_code == 200


def test_per_key_limits(keyed, clips):
    _, api, tokens = keyed
    with client(api, tokens["bob"]) as b:
        assert post(b, clips["small"]).status_code == 202
        r = post(b, clips["small"])
        assert r.status_code == 429 and r.json()["error"]["code"] == "too_many_jobs"
    with client(api, tokens["carol"]) as c:
        r = post(c, clips["small"])
        assert r.status_code == 413 and r.json()["error"]["code"] == "quota_exceeded"


def test_serve_refuses_a_public_address_without_keys(root, redis_server):
    import os

    env = stack_env(root, "public", redis_server.url.rsplit("/", 1)[0] + "/5")
    out = subprocess.run([sys.executable, "-m", "cli", "serve", "--host", "0.0.0.0",
                          "--port", "1", "--no-embedded-worker"], env={**os.environ, **env},
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "without API keys" in out.stderr


def test_idempotency_keys_of_two_api_keys_never_meet(keyed, clips):
    """Key "t" sending Idempotency-Key "x:k" must not reach key "t:x"'s "k"."""
    env, api, _ = keyed
    t, tx = (cli(env, "keys", "create", "--name", n) for n in ("t", "t:x"))
    with client(api, tx) as b, client(api, t) as a:
        first = b.post("/v1/jobs", files={"files": ("a.mp4", clips["small"].read_bytes())},
                       headers={"Idempotency-Key": "k"})
        other = a.post("/v1/jobs", files={"files": ("a.mp4", clips["small"].read_bytes())},
                       headers={"Idempotency-Key": "x:k"})
        assert first.status_code == other.status_code == 202, (first.text, other.text)
        assert other.json()["id"] != first.json()["id"]
        assert "idempotent-replayed" not in other.headers


def test_metrics_need_a_key_when_keys_are_required(keyed):
    _, api, tokens = keyed
    with client(api, None) as c:
        r = c.get("/metrics")
        assert r.status_code == 401 and r.json()["error"]["code"] == "unauthorized"
    with client(api, tokens["alice"]) as c:
        assert "doppel_jobs" in c.get("/metrics").text
