"""The API against a real Redis, a real RQ worker process and real footage."""

from __future__ import annotations

import hashlib
import re

import pytest

from tests.helpers.jobs import QUICK, submit
from tests.servers import wait_state

pytestmark = pytest.mark.real

def test_round_trip_on_real_clip(client, clips):
    r = submit(client, clips["real"])
    assert r.status_code == 202, r.text
    job = r.json()
    assert r.headers["location"] == f"/v1/jobs/{job['id']}"
    assert int(r.headers["retry-after"]) >= 1
    assert job["state"] == "queued" and job["kind"] == "monocular"
    assert job["inputs"][0]["sha256"] == hashlib.sha256(clips["real"].read_bytes()).hexdigest()

    seen_stages = set()
    last = 0.0
    while True:
        j = client.get(f"/v1/jobs/{job['id']}").json()
        seen_stages.add(j["stage"])
        assert j["progress"] >= last, (j["progress"], last)  # progress never goes back
        last = j["progress"]
        if j["state"] in ("succeeded", "failed", "cancelled"):
            break
    assert j["state"] == "succeeded", j
    assert {"perception"} <= seen_stages
    assert j["worker"] == "w-main"
    assert j["progress"] == 1.0 and j["finished_at"] and j["started_at"]
    assert j["metrics"]["detection_rate"] > 0.9

    arts = {a["name"]: a for a in client.get(f"/v1/jobs/{job['id']}/artifacts").json()["items"]}
    assert {"keypoints.json", "preview.png", "metrics.json"} <= set(arts)
    kp = client.get(arts["keypoints.json"]["url"])
    assert kp.status_code == 200
    assert hashlib.sha256(kp.content).hexdigest() == arts["keypoints.json"]["sha256"]
    doc = kp.json()
    assert len(doc["frames"]) == 53 and sum(f["found"] for f in doc["frames"]) >= 50
    lm = doc["frames"][0]["landmarks"]
    assert len(lm) == 33 and all(0 <= x <= 512 and 0 <= y <= 512 for x, y, _, _ in lm[11:29])
    png = client.get(arts["preview.png"]["url"])
    assert png.content[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.headers["content-type"] == "image/png"
    metrics = client.get(arts["metrics.json"]["url"]).json()
    assert metrics["input"]["frames_sampled"] == 53
    assert set(metrics["stages"]) == {"ingest", "perception"}
    assert all(s["wall_s"] > 0 and s["peak_rss_mb"] > 0 for s in metrics["stages"].values())


def test_idempotent_resubmit(client, clips):
    h = {"Idempotency-Key": "turn-42"}
    a = submit(client, clips["small"], headers=h)
    b = submit(client, clips["small"], headers=h)
    assert a.status_code == b.status_code == 202
    assert a.json()["id"] == b.json()["id"]
    assert b.headers.get("idempotent-replayed") == "true"
    other = submit(client, clips["small"], options=QUICK | {"max_frames": 10},
                   headers=h)
    assert other.status_code == 409
    assert other.json()["error"]["code"] == "conflict"
    fresh = submit(client, clips["small"], headers={"Idempotency-Key": "turn-43"})
    assert fresh.json()["id"] != a.json()["id"]


def test_cancel_running_job_stops_within_seconds(client, clips, api):
    job = submit(client, clips["long"], options=QUICK | {"max_frames": 1000}).json()
    wait_state(client, job["id"], {"running"}, 60, stage="perception")
    r = client.post(f"/v1/jobs/{job['id']}/cancel")
    assert r.status_code == 200 and r.json()["state"] == "cancelled"
    import time

    time.sleep(3)  # the work horse is gone: the record stays cancelled, progress frozen
    a = client.get(f"/v1/jobs/{job['id']}").json()
    time.sleep(1)
    b = client.get(f"/v1/jobs/{job['id']}").json()
    assert a["state"] == b["state"] == "cancelled"
    assert a["progress"] == b["progress"] < 1.0
    assert a["error"]["code"] == "cancelled"
    # inputs are kept
    inp = client.get(f"/v1/jobs/{job['id']}/inputs/0")
    assert inp.status_code == 200 and len(inp.content) == job["inputs"][0]["size"]
    # a cancelled job cannot be cancelled again
    again = client.post(f"/v1/jobs/{job['id']}/cancel")
    assert again.status_code == 409


@pytest.mark.parametrize(
    "clip, status, code",
    [
        ("empty", 422, "empty_file"),
        ("truncated", 422, "undecodable_media"),
        ("png_as_mp4", 415, "unsupported_media"),
    ],
)
def test_bad_upload_is_refused_with_its_code_and_inputs_kept(client, clips, clip, status, code):
    r = submit(client, clips[clip], name="clip.mp4")
    assert r.status_code == status, r.text
    err = r.json()["error"]
    assert err["code"] == code and err["message"] and err["hint"]
    job = client.get(f"/v1/jobs/{err['job_id']}").json()
    assert job["state"] == "failed" and job["error"]["code"] == code
    assert job["inputs"][0]["size"] == clips[clip].stat().st_size
    kept = client.get(f"/v1/jobs/{err['job_id']}/inputs/0")
    assert kept.status_code == 200 and kept.content == clips[clip].read_bytes()


def test_over_size_limit_is_413(client):
    big = b"\x00\x00\x00\x18ftypmp42" + b"\x00" * (41 * 2**20)
    r = client.post("/v1/jobs", files={"files": ("big.mp4", big)})
    assert r.status_code == 413
    assert r.json()["error"]["code"] == "payload_too_large"


def test_no_person_fails_in_the_worker_with_inputs_kept(client, clips):
    r = submit(client, clips["no_person"])
    assert r.status_code == 202
    j = wait_state(client, r.json()["id"], {"failed", "succeeded"}, 60)
    assert j["state"] == "failed"
    assert j["error"]["code"] == "no_person"
    assert j["attempt"] == 1  # bad input is never retried
    assert re.fullmatch(r"no person found in (\d+) of \1 frames", j["error"]["message"])
    assert "lighting" in j["error"]["hint"]
    kept = client.get(f"/v1/jobs/{j['id']}/inputs/0")
    assert kept.content == clips["no_person"].read_bytes()


def test_too_short_video_fails_with_its_code(client, clips):
    r = submit(client, clips["too_short"])
    assert r.status_code == 202
    j = wait_state(client, r.json()["id"], {"failed"}, 60)
    assert j["error"]["code"] == "video_too_short" and "0.40 s" in j["error"]["message"]


def test_wrong_options_name_the_field(client, clips):
    r = submit(client, clips["small"], options={"kind": "monocular", "max_frames": -3})
    assert r.status_code == 422
    err = r.json()["error"]
    assert err["code"] == "invalid_options" and err["field"] == "options.max_frames"
    r = submit(client, clips["small"], options={"kind": "monocular", "colour": "red"})
    assert r.status_code == 422 and "colour" in r.json()["error"]["field"]
    r = submit(client, clips["small"], options={"kind": "monocular", "until": "nap"})
    assert r.status_code == 422 and r.json()["error"]["field"] == "options.until"
    # a stage these very options switch off is refused here, not failed in the worker
    r = submit(client, clips["small"], options={"kind": "monocular", "until": "consensus shape",
                                                "consensus_shape": False})
    err = r.json()["error"]
    assert r.status_code == 422 and err["field"] == "options.until"
    assert "switched off" in err["message"]
    r = client.post("/v1/jobs", files={"files": ("a.mp4", b"x")}, data={"options": "{not json"})
    assert r.status_code == 422 and r.json()["error"]["field"] == "options"


def test_unknown_job_is_404_in_the_error_shape(client):
    r = client.get("/v1/jobs/doesnotexist")
    assert r.status_code == 404
    assert r.json() == {"error": {"code": "not_found", "message": "no job doesnotexist",
                                  "hint": ""}}
    r = client.get("/v1/nothing-here")
    assert r.status_code == 404 and r.json()["error"]["code"] == "not_found"


def test_list_is_paged_and_delete_removes_objects(client, clips, local_env):
    from pathlib import Path

    ids = [submit(client, clips["small"]).json()["id"] for _ in range(3)]
    page = client.get("/v1/jobs", params={"limit": 2}).json()
    assert len(page["items"]) == 2 and page["total"] >= 3 and page["next_offset"] == 2
    assert page["items"][0]["id"] == ids[-1]  # newest first
    nxt = client.get("/v1/jobs", params={"limit": 2, "offset": 2}).json()
    assert nxt["items"][0]["id"] == ids[0]
    for i in ids:
        wait_state(client, i, {"succeeded", "failed"}, 90)
    store = Path(local_env["DOPPEL_STORAGE_DIR"]) / "jobs" / ids[0]
    assert store.is_dir()
    assert client.delete(f"/v1/jobs/{ids[0]}").status_code == 204
    assert not store.exists()
    assert client.get(f"/v1/jobs/{ids[0]}").status_code == 404


def test_health_ready_metrics_and_openapi(client):
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz").json()
    assert ready["checks"] == {"redis": "ok", "storage": "ok"}
    m = client.get("/metrics").text
    assert 'doppel_jobs{state="succeeded"}' in m
    assert "doppel_queue_depth" in m
    assert 'doppel_stage_duration_seconds_count{stage="perception"}' in m
    spec = client.get("/openapi.json").json()
    assert "/v1/jobs" in spec["paths"] and "/v1/jobs/{job_id}/artifacts/{name}" in spec["paths"]
    assert "multipart/form-data" in spec["paths"]["/v1/jobs"]["post"]["requestBody"]["content"]


def zip_of(path, members: dict[str, bytes], level: int = 1):
    import zipfile

    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=level) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return path


def test_zip_bomb_is_refused_by_its_declared_size(client, tmp_path):
    """A 200 KB zip declaring a 200 MiB frame is refused before the frame is inflated."""
    bomb = zip_of(tmp_path / "bomb.zip", {"frame_0001.png": b"\0" * (200 * 2**20)})
    assert bomb.stat().st_size < 2**20
    r = client.post("/v1/jobs", files={"files": ("bomb.zip", bomb.read_bytes())})
    assert r.status_code == 413, r.text
    assert r.json()["error"]["code"] == "payload_too_large"


def test_an_empty_frame_in_a_multi_file_upload_is_422_with_every_file_kept(client, clips,
                                                                         tmp_path):
    bad = zip_of(tmp_path / "frames.zip", {"frame_0001.png": b""})
    r = client.post("/v1/jobs", files=[("files", ("clip.mp4", clips["small"].read_bytes())),
                                       ("files", ("frames.zip", bad.read_bytes()))])
    assert r.status_code == 422, r.text
    err = r.json()["error"]
    assert err["code"] == "empty_file" and "frame_0001.png" in err["message"]
    job = client.get(f"/v1/jobs/{err['job_id']}").json()
    assert [i["name"] for i in job["inputs"]] == ["clip.mp4", "frames.zip"]
    for i in (0, 1):
        assert client.get(f"/v1/jobs/{err['job_id']}/inputs/{i}").status_code == 200


def test_hostile_parameters_get_4xx_not_500(client, clips):
    deep = "[" * 1000 + "]" * 1000
    r = client.post("/v1/jobs", files={"files": ("a.mp4", b"x")}, data={"options": deep})
    assert r.status_code == 422 and r.json()["error"]["field"] == "options", r.text
    r = client.get("/v1/jobs", params={"offset": 9223372036854775807})
    assert r.status_code == 422 and r.json()["error"]["field"] == "offset", r.text
    job = submit(client, clips["png_as_mp4"], name="a.mp4").json()["error"]["job_id"]
    for name in ("%00", "a" * 5000, "%2e%2e%2fsecret"):
        r = client.get(f"/v1/jobs/{job}/artifacts/{name}")
        assert r.status_code in (404, 422), (name, r.status_code, r.text)
        assert r.json()["error"]["code"] in ("invalid_request", "not_found")
    r = client.get(f"/v1/jobs/{job}/inputs/99999999999999999999999")
    assert r.status_code == 422, r.text


def test_a_405_says_what_is_allowed(client):
    r = client.delete("/v1/jobs")
    assert r.status_code == 405 and r.headers["allow"] == "GET, POST"
    assert r.json()["error"]["code"] == "invalid_request"
    r = client.put("/v1/jobs/abc")
    assert r.status_code == 405 and r.headers["allow"] == "GET, DELETE"


def test_multipart_must_be_whole_and_hold_a_file(client, clips):
    data = clips["small"].read_bytes()
    cut = (b"--xyz\r\nContent-Disposition: form-data; name=\"files\"; filename=\"a.mp4\"\r\n"
           b"Content-Type: video/mp4\r\n\r\n" + data + b"\r\n")  # no closing --xyz--
    r = client.post("/v1/jobs", content=cut,
                    headers={"Content-Type": "multipart/form-data; boundary=xyz"})
    assert r.status_code == 400, r.text
    assert "closing boundary" in r.json()["error"]["message"]
    # the schema asks for at least one file, and a body without one is refused
    files = client.get("/openapi.json").json()["paths"]["/v1/jobs"]["post"]["requestBody"][
        "content"]["multipart/form-data"]["schema"]["properties"]["files"]
    assert files["minItems"] == 1
    r = client.post("/v1/jobs", files={"x": (None, "")}, data={"options": "{}"})
    assert r.status_code == 422 and r.json()["error"]["code"] == "no_files"


def test_a_refused_upload_replays_its_refusal(client, clips):
    h = {"Idempotency-Key": "refused-once"}
    a = submit(client, clips["png_as_mp4"], name="clip.mp4", headers=h)
    b = submit(client, clips["png_as_mp4"], name="clip.mp4", headers=h)
    assert a.status_code == b.status_code == 415, (a.text, b.text)
    assert a.json()["error"]["job_id"] == b.json()["error"]["job_id"]
    assert b.json()["error"]["code"] == "unsupported_media"
