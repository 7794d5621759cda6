"""The job function under a real RQ worker: transient failures are retried, then fail."""

from __future__ import annotations

import os
import socket
import subprocess
import sys

import pytest

from doppel import queue as q
from doppel.records import now_iso
from doppel.settings import Settings
from tests.helpers.stacks import stack_env
from tests.servers import ROOT


def test_transient_storage_failure_is_retried_then_fails(root, redis_server):
    # a port bound but never listened on: every connection is refused at once. (A port
    # merely found free once can be taken by one of the worker's own outgoing connections,
    # which then connects to itself and waits out the 60 s read timeout: 73 s in one CI run.)
    closed = socket.socket()
    closed.bind(("127.0.0.1", 0))
    try:
        _fails_after_retries(root, redis_server, closed.getsockname()[1])
    finally:
        closed.close()


def _fails_after_retries(root, redis_server, port: int) -> None:
    env = stack_env(root, "transient", redis_server.url.rsplit("/", 1)[0] + "/6")
    env |= {
        "DOPPEL_STORAGE_BACKEND": "s3",
        "DOPPEL_S3_ENDPOINT_URL": f"http://127.0.0.1:{port}",  # nothing listens
        "DOPPEL_S3_ACCESS_KEY": "x", "DOPPEL_S3_SECRET_KEY": "y",
        "DOPPEL_RETRY_MAX": "2", "DOPPEL_RETRY_INTERVALS_S": "[0]",
    }
    os.environ.update(env)
    try:
        settings = Settings()  # read from the environment, as the worker does
    finally:
        for k in env:
            os.environ.pop(k)
    conn = q.connect(settings)
    recs = q.records(conn, settings)
    now = now_iso()
    recs.create({
        "id": "transient1", "kind": "monocular", "state": "queued", "created_at": now,
        "updated_at": now, "attempt": 0, "options": {"kind": "monocular"},
        "inputs": [{"name": "a.mp4", "media_type": "video/mp4", "size": 1, "sha256": "0"}],
        "owner": "local", "inputs_bytes": 1, "warnings": [], "metrics": {},
    })
    q.enqueue(conn, settings, "transient1")
    out = subprocess.run([sys.executable, "-m", "cli", "worker", "--burst", "--name", "wt"],
                         env={**os.environ, **env}, cwd=ROOT, capture_output=True, text=True,
                         timeout=180)
    assert out.returncode == 0, out.stderr[-2000:]
    rec = recs.get("transient1")
    assert rec["state"] == "failed", rec
    assert rec["error"]["code"] == "transient_failure"
    assert rec["attempt"] == 3  # the first try and two retries
    assert any("retrying" in w for w in rec["warnings"])


@pytest.mark.parametrize("state", ["cancelled", "succeeded"])
def test_a_finished_record_is_never_overwritten(redis_server, state):
    settings = Settings(redis_url=redis_server.url.rsplit("/", 1)[0] + "/7")
    recs = q.records(q.connect(settings), settings)
    now = now_iso()
    recs.create({"id": f"t-{state}", "kind": "monocular", "state": state, "created_at": now,
                 "updated_at": now, "owner": "o", "inputs_bytes": 0})
    assert recs.update(f"t-{state}", state="running", progress=0.5) is None
    assert recs.get(f"t-{state}")["state"] == state
    assert f"t-{state}" not in recs.running_ids()
    assert recs.update(f"t-{state}", force=True, state="failed")["state"] == "failed"


def test_a_multiview_headline_carries_each_views_scores():
    from worker.runner import headline

    metrics = {
        "input": {"views": ["cam01", "cam02"], "held_out_view": 1},
        "perception": {"detection_rate": 1.0, "frames": 6},
        "triangulation": {"reprojection_px_median": {"cam01": 8.2, "cam02": 12.3}},
        "body_fit": {"keypoint_error_px_mean": 9.5, "views_held_out": ["cam02"],
                     "mask_iou_per_view": {"cam01": 0.81, "cam02": 0.66},
                     "keypoint_error_px_per_view": {"cam01": 7.0, "cam02": 14.5},
                     "keypoint_error_px_median_per_view": {"cam01": 5.5, "cam02": 12.0}},
    }
    pv = headline(metrics)["per_view"]
    assert pv == {
        "cam01": {"held_out": False, "mask_iou": 0.81, "keypoint_error_px": 7.0,
                  "keypoint_error_px_median": 5.5, "reprojection_px_median": 8.2},
        "cam02": {"held_out": True, "mask_iou": 0.66, "keypoint_error_px": 14.5,
                  "keypoint_error_px_median": 12.0, "reprojection_px_median": 12.3}}
    del metrics["body_fit"]  # stopped after the triangulation
    assert headline(metrics)["per_view"]["cam02"] == {
        "held_out": True, "reprojection_px_median": 12.3, "mask_iou": None,
        "keypoint_error_px": None, "keypoint_error_px_median": None}
    del metrics["input"]  # a one-camera job has none
    assert "per_view" not in headline(metrics)
