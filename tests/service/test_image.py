"""The image job through the service: a real photo of one standing person gives a valid,
skinned, textured avatar whose silhouette matches the photo's mask; a photo too small is
refused with its own code."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from tests.helpers.jobs import submit
from tests.servers import REAL, wait_state
from worker.export import validate

STANDING = REAL / "photos_icon" / "slack_trial2-000150.png"
# Floors below what this photo measured on the shared 2-core box (`doppel run`, classical,
# texture 512 px): clothed silhouette IoU 0.935 against the photo's mask (the naked fitted
# body 0.865); texels seen in the photo 0.274. Session 9's one-photo body fit (texture
# 256 px): clothed 0.941, naked 0.827 (its pose prior is stronger), texels seen 0.286.
FLOORS = {"iou": 0.90, "iou_naked": 0.80, "texels_seen": 0.22}
ARTIFACTS = {"avatar.glb", "frames.glb", "body.json", "overlay.mp4", "turntable.png",
             "texture.png", "metrics.json", "keypoints.json", "preview.png"}


@pytest.mark.real
def test_a_photo_through_the_service(client, tmp_path):
    r = submit(client, STANDING, options={"kind": "image", "texture_size": 256})
    assert r.status_code == 202, r.text
    job = wait_state(client, r.json()["id"], {"succeeded"}, 600)
    arts = {a["name"]: a for a in client.get(f"/v1/jobs/{job['id']}/artifacts").json()["items"]}
    assert ARTIFACTS <= set(arts)
    glb = tmp_path / "avatar.glb"
    glb.write_bytes(client.get(arts["avatar.glb"]["url"]).content)
    metrics = json.loads(client.get(arts["metrics.json"]["url"]).content)
    if validate.available():
        assert validate.summary(validate.validate(glb))["errors"] == 0
    cs = metrics["clothed_shape"]
    assert cs["method"] == "classical"
    assert cs["iou"] >= FLOORS["iou"] and cs["iou"] > cs["iou_naked"] >= FLOORS["iou_naked"]
    tex = metrics["texture"]
    assert tex["size"] == 256 and tex["texels_seen_share"] >= FLOORS["texels_seen"]
    assert "guess" in tex["back"] and "mirrored" in tex["back"]
    assert metrics["body_fit"]["keypoint_error_px_mean"] == pytest.approx(
        job["metrics"]["keypoint_error_px"], abs=0.01)
    assert metrics["export"]["frames"] == 1 and metrics["export"]["joints"] > 50


def test_a_photo_too_small_fails_with_its_code(client, tmp_path):
    path = tmp_path / "small.jpg"
    cv2.imwrite(str(path), np.random.default_rng(1).integers(0, 255, (200, 320, 3), np.uint8))
    r = submit(client, path, options={"kind": "image"})
    assert r.status_code == 202, r.text
    job = wait_state(client, r.json()["id"], {"failed"}, 120)
    assert job["error"]["code"] == "image_too_small" and "256" in job["error"]["message"]
