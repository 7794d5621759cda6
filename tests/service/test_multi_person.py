"""The multi_person job through the service on real footage of two people (3DPW's couple
walking up and shaking hands): both found and tracked without an identity switch, one
valid animated avatar each plus the scene of both, and per-person held-out IoU over the
floors measured on this clip; a video with nobody in it is refused."""

from __future__ import annotations

import json

import pytest

from tests.servers import REAL, wait_state
from tests.service.test_jobs import submit
from tests.worker.export.test_gltf import load
from worker.export import validate

pytestmark = pytest.mark.real

CLIP = REAL / "clips_3dpw" / "multi_person_demo.mp4"
OPTIONS = {"kind": "multi_person", "max_frames": 8, "texture_size": 512,
           "formats": ["glb", "fbx", "bvh", "vrm"]}
# Measured on this 2-core machine with OPTIONS (`doppel run`, README's multi_person job):
# held-out IoU per person 0.896 and 0.891; soles 7.7 and -8.3 mm from the shared floor
# (62 and -46 mm before the slide); 8 of 8 frames found for both.
FLOORS = {"iou_held_out": 0.85, "sole_to_floor_mm": 40.0}
ARTIFACTS = {"person_0.glb", "person_1.glb", "scene.glb", "people.json", "overlay.mp4",
             "texture_0.png", "texture_1.png", "metrics.json", "keypoints.json",
             "preview.png"} | {f"person_{k}.{f}" for k in (0, 1) for f in ("fbx", "bvh", "vrm")}


def test_two_people_through_the_service(client, tmp_path):
    r = submit(client, CLIP, options=OPTIONS)
    assert r.status_code == 202, r.text
    job = wait_state(client, r.json()["id"], {"succeeded"}, 1500)
    arts = {a["name"]: a for a in client.get(f"/v1/jobs/{job['id']}/artifacts").json()["items"]}
    assert ARTIFACTS <= set(arts), sorted(arts)
    files = {}
    for name in ("person_0.glb", "person_1.glb", "scene.glb", "metrics.json", "people.json",
                 "person_0.fbx", "person_0.bvh", "person_0.vrm"):
        files[name] = tmp_path / name
        files[name].write_bytes(client.get(arts[name]["url"]).content)
    metrics = json.loads(files["metrics.json"].read_text())

    per = metrics["perception"]
    assert per["people"] == 2 and per["people_left_out"] == 0
    assert per["identity_switches_by_colour"] == 0
    assert all(p["frames_found"] == 8 for p in per["per_person"]), per["per_person"]

    if validate.available():
        for name in ("person_0.glb", "person_1.glb", "scene.glb"):
            assert validate.summary(validate.validate(files[name]))["errors"] == 0, name
    scene, _ = load(files["scene.glb"])
    assert [m.name for m in scene.meshes] == ["person_0", "person_1"]
    assert len(scene.skins) == 2 and len(scene.animations) == 1
    one, _ = load(files["person_0.glb"])
    assert len(one.meshes) == 1 and len(one.skins) == 1
    # each person's FBX, BVH and VRM (issue 20), read back by Blender, a BVH parser and the
    # validator
    from tests.service.test_formats import check_person_files

    people = json.loads(files["people.json"].read_text())["people"]
    check_person_files(tmp_path, 0, people[0])

    # one floor: nobody's soles far off it after the slide
    for p in metrics["body_fit"]["per_person"]:
        assert abs(p["sole_to_floor_mm_after"]) < FLOORS["sole_to_floor_mm"], p
    cs = metrics["consensus_shape"]["per_person"]
    for p in cs:
        assert p["held_out_frames"] and p["iou_held_out"] >= FLOORS["iou_held_out"], cs
    assert len(metrics["texture"]["per_person"]) == 2
    assert job["metrics"]["iou_held_out"] == pytest.approx(min(p["iou_held_out"] for p in cs),
                                                           abs=1e-4)


def test_nobody_in_view_is_no_person(client, clips):
    r = submit(client, clips["no_person"], options={"kind": "multi_person", "max_frames": 8})
    assert r.status_code == 202, r.text
    job = wait_state(client, r.json()["id"], {"failed"}, 600)
    assert job["error"]["code"] == "no_person", job["error"]
