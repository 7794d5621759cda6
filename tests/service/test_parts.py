"""The parts job through the service: a role missing, given twice or unnamed is refused at
upload with invalid_parts; a head video with no face fails with no_face, a hand photo with
no hand with no_hand; the real face clip
(a man singing) with the real self-rotation GIF as the body gives one fused avatar whose
.glb validates and carries anny's 52 facial actions as morph targets with an animation of
their weights that moves. (The face clip alone, a head avatar with the same, runs in
tests/service/test_web.py, whose viewer plays it.)"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from anny.models.facial_actions import FACIAL_ACTION_LABELS

from tests.helpers.clips import SELF_ROTATION, write_video
from tests.helpers.glb import accessor, load
from tests.servers import REAL, wait_state
from worker.export import validate

FACE_CLIP = REAL / "face_clip" / "short_hamilton_clip.mp4"
FAST = {"kind": "parts", "max_frames": 6, "head_max_frames": 8, "texture_size": 512,
        "consensus_shape": False, "frame_refinement": False}
# Measured on the shared 2-core box with FAST (`doppel run`): the face clip's held-out
# FaceMesh landmark reprojection 1.56 px at 640x360 (3.1 px scaled to 720p) with the head
# alone; a ceiling with room.
HELD_OUT_720P_CEILING_PX = 6.0


def post(client, files: dict[str, Path], options: dict):
    """POST /v1/jobs with each file uploaded under its key's name."""
    handles = {name: open(p, "rb") for name, p in files.items()}
    try:
        return client.post("/v1/jobs", files=[("files", (n, h)) for n, h in handles.items()],
                           data={"options": json.dumps(options)})
    finally:
        for h in handles.values():
            h.close()


def noise_video(path: Path, seconds: float = 2.0, fps: float = 10.0) -> Path:
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (96, 96, 3), np.uint8) for _ in range(int(seconds * fps))]
    return write_video(path, frames, fps)


def test_roles_are_checked_at_upload(client, tmp_path):
    vid = noise_video(tmp_path / "v.mp4")
    for files, options, said in (
            (["body.mp4"], {}, "head video is missing"),
            (["head.mp4", "face.mp4"], {}, "head is given twice: head.mp4, face.mp4"),
            (["head.mp4", "clip.mp4"], {}, "clip.mp4 has no role"),
            (["a.mp4", "b.mp4"], {"body": "a.mp4", "head": "c.mp4"}, "options.head names"),
    ):
        r = post(client, {n: vid for n in files}, {"kind": "parts"} | options)
        assert r.status_code == 422, r.text
        err = r.json()["error"]
        assert set(err) >= {"code", "message", "hint"} and err["code"] == "invalid_parts"
        assert said in err["message"], err["message"]
        job = client.get(f"/v1/jobs/{err['job_id']}").json()  # a failed record, files kept
        assert job["state"] == "failed" and job["error"]["code"] == "invalid_parts"


def test_a_head_video_without_a_face_fails_with_no_face(client, tmp_path):
    r = post(client, {"head.mp4": noise_video(tmp_path / "v.mp4")}, FAST)
    assert r.status_code == 202, r.text
    job = wait_state(client, r.json()["id"], {"failed"}, 120)
    assert job["error"]["code"] == "no_face" and "head video" in job["error"]["message"]


def test_a_hand_photo_without_a_hand_fails_with_no_hand(client, tmp_path):
    photo = tmp_path / "hand_left.png"
    cv2.imwrite(str(photo), np.random.default_rng(1).integers(0, 255, (320, 320, 3), np.uint8))
    r = post(client, {"body.gif": SELF_ROTATION, "hand_left.png": photo},
             FAST | {"until": "perception"})
    assert r.status_code == 202, r.text
    job = wait_state(client, r.json()["id"], {"failed"}, 120)
    assert job["error"]["code"] == "no_hand" and "left hand" in job["error"]["message"]


def _expressions(glb: Path) -> tuple[dict, np.ndarray, np.ndarray]:
    """(the morphed mesh, its morph weights (T, 52) from the animation "expressions",
    the jawOpen target's deltas (W, 3)) of a .glb."""
    g, blob = load(glb)
    meshes = [m for m in g.meshes if m.primitives[0].targets]
    assert len(meshes) == 1
    mesh = meshes[0]
    assert mesh.extras.targetNames == list(FACIAL_ACTION_LABELS)
    assert len(mesh.primitives[0].targets) == 52 and mesh.weights == [0.0] * 52
    anims = {a.name: a for a in g.animations}
    assert set(anims) == {"capture", "expressions"}
    ch = anims["expressions"].channels[0]
    node = g.nodes[ch.target.node]
    assert ch.target.path == "weights" and g.meshes[node.mesh] is mesh
    smp = anims["expressions"].samplers[ch.sampler]
    times = accessor(g, blob, smp.input)
    weights = accessor(g, blob, smp.output).reshape(len(times), 52)
    jaw = FACIAL_ACTION_LABELS.index("jawOpen")
    deltas = accessor(g, blob, mesh.primitives[0].targets[jaw]["POSITION"])
    return mesh, weights, deltas


def check_face(glb: Path, metrics: dict) -> None:
    """A parts job's .glb and metrics hold a face that moves (also the web test's head)."""
    if validate.available():
        assert validate.summary(validate.validate(glb))["errors"] == 0
    _, weights, jaw = _expressions(glb)
    assert weights.min() >= 0 and weights.max() <= 1
    assert np.abs(np.diff(weights, axis=0)).max() > 0.05  # the face moves
    assert 0.02 < np.linalg.norm(jaw, axis=1).max() < 0.05  # jawOpen: ~34 mm at the chin
    hf = metrics["head_fit"]
    assert hf["landmarks"] == 468 and hf["held_out_frames"] >= 1
    assert hf["landmark_error_px_held_out_at_720p"] < HELD_OUT_720P_CEILING_PX
    assert metrics["face_perception"]["detection_rate"] > 0.5


def download(client, job_id: str, tmp_path: Path, names: tuple[str, ...]) -> dict:
    arts = {a["name"]: a for a in client.get(f"/v1/jobs/{job_id}/artifacts").json()["items"]}
    assert set(names) <= set(arts), sorted(arts)
    out = {}
    for n in names:
        out[n] = tmp_path / n
        out[n].write_bytes(client.get(arts[n]["url"]).content)
    return out


@pytest.mark.real
def test_body_and_head_through_the_service(client, tmp_path):
    r = post(client, {"body.gif": SELF_ROTATION, "head.mp4": FACE_CLIP}, FAST)
    assert r.status_code == 202, r.text
    job = wait_state(client, r.json()["id"], {"succeeded"}, 600)
    f = download(client, job["id"], tmp_path, ("avatar.glb", "metrics.json", "turntable.png",
                                                "face_texture.png", "texture.png"))
    metrics = json.loads(f["metrics.json"].read_text())
    assert metrics["parts"]["body"] == "body.gif" and metrics["parts"]["head"] == "head.mp4"
    check_face(f["avatar.glb"], metrics)
    fu = metrics["fusion"]
    assert fu["parts"] == ["body", "head"] and fu["seam_vertices"] > 50
    assert metrics["head_fit"]["phenotype_from"] == "body video"
    tex = metrics["texture"]
    # the face's texels come from the head video, which saw it larger than the body video
    assert tex["face_pixels_head_video"] > tex["face_pixels_body_video"]
    assert tex["head_share_of_face_texels"] > 0.2
    assert metrics["export"]["glb_vertices"] > 14000  # the whole body
    tt = cv2.imread(str(f["turntable.png"]))
    assert tt.shape[1] == 4 * (tt.shape[0] // 2)  # front, side, back and the face at 2x
