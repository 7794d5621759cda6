"""The monocular job in full, through the service, on real footage: a valid, skinned,
textured avatar whose skin replays the fitted frames, and a held-out silhouette IoU above
the floor measured on these clips."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.helpers.glb import accessor, animated_locals, load, skin_cpu, world_matrices
from tests.helpers.jobs import submit
from tests.servers import wait_state
from worker.export import validate

pytestmark = pytest.mark.real

# Floors measured on this machine kind (issue notes): held-out IoU 0.892 on the
# self-rotation clip with 24 of its 53 frames (0.90 with all of them), 0.856 on the walk
# (40 frames sampled, 20 of them the walker, in profile); the walk shows one side only, so
# less texture is seen. Both run on few frames and a 512 px texture to keep the suite
# short; the walk skips the frame refinement, which the self-rotation clip runs.
# Ceilings on the body fit, about 1.5 x what it measured on the shared 2-core box (one
# torch thread): keypoint error p90 9.2 px and joint jitter 10.6 mm/frame on the
# self-rotation clip, 6.3 px and 5.7 mm/frame on the walk.
# The 3DPW single-person clip (a man dribbling, hand-held camera, 12 fps, 1080x1920), 10
# of its 40 frames (0.9 s apart), without refinement: held-out IoU 0.872, texels seen
# 0.667, keypoint error p90 23.6 px (one frame of the ten 97 px off: the fast dribble),
# jitter 28.7 mm/frame (the frames lie 0.9 s apart); 28 s for the job on the shared box.
FLOORS = {"real": {"iou_held_out": 0.87, "texels_seen": 0.5},
          "walk": {"iou_held_out": 0.80, "texels_seen": 0.2},
          "3dpw": {"iou_held_out": 0.85, "texels_seen": 0.6}}
CEILINGS = {"real": {"keypoint_p90_px": 14.0, "jitter_mm": 16.0},
            "walk": {"keypoint_p90_px": 10.0, "jitter_mm": 9.0},
            "3dpw": {"keypoint_p90_px": 35.0, "jitter_mm": 43.0}}
ARTIFACTS = {"avatar.glb", "frames.glb", "body.json", "overlay.mp4", "turntable.png",
             "texture.png", "metrics.json", "keypoints.json", "preview.png"}


@pytest.mark.parametrize("clip, options", [
    ("real", {"kind": "monocular", "max_frames": 24, "texture_size": 512}),
    ("walk", {"kind": "monocular", "max_frames": 40, "texture_size": 512,
              "frame_refinement": False}),
    ("3dpw", {"kind": "monocular", "max_frames": 10, "texture_size": 512,
              "frame_refinement": False}),
])
def test_avatar_through_the_service(client, clips, clip, options, tmp_path):
    path = clips[clip]
    r = submit(client, path, options=options)
    assert r.status_code == 202, r.text
    job = wait_state(client, r.json()["id"], {"succeeded"}, 1500)
    arts = {a["name"]: a for a in client.get(f"/v1/jobs/{job['id']}/artifacts").json()["items"]}
    assert ARTIFACTS <= set(arts)
    assert arts["avatar.glb"]["media_type"] == "model/gltf-binary"
    files = {}
    for name in ("avatar.glb", "frames.glb", "metrics.json", "body.json"):
        files[name] = tmp_path / name
        files[name].write_bytes(client.get(arts[name]["url"]).content)
    metrics = json.loads(files["metrics.json"].read_text())
    body = json.loads(files["body.json"].read_text())

    # Khronos validator: no errors
    for name in ("avatar.glb", "frames.glb"):
        assert validate.summary(validate.validate(files[name]))["errors"] == 0, name

    # the avatar's skin, driven by its animation, replays the fitted frames: it lands on the
    # refined per-frame surfaces up to their own (small) refinement offsets
    g, blob = load(files["avatar.glb"])
    fg, fblob = load(files["frames.glb"])
    frame_meshes = [n.mesh for n in fg.nodes if n.mesh is not None]
    T = len(frame_meshes)
    assert T == metrics["body_fit"]["frames_used"] == len(body["frame_indices"]["value"])
    prim = g.meshes[0].primitives[0]
    for t in (0, T // 2, T - 1):
        world = world_matrices(g, animated_locals(g, blob, 0, t))
        skinned = skin_cpu(g, blob, prim, 0, world)
        refined = accessor(fg, fblob, fg.meshes[frame_meshes[t]].primitives[0].attributes.POSITION)
        gap = np.linalg.norm(skinned - refined, axis=1)
        assert gap.mean() < 0.012 and gap.max() < 0.08, (t, gap.mean(), gap.max())

    # honest numbers are there, and the held-out IoU clears the floor
    cs = metrics["consensus_shape"]
    # metrics.json says which clothing solver ran (the default: classical) and how long
    assert cs["solver"] == "classical" and cs["iterations"] >= 1, cs
    refinement = options.get("frame_refinement", True)
    if refinement:
        assert metrics["frame_refinement"]["solver"] == "classical"
    floor = FLOORS[clip]
    assert cs["held_out_frames"] and cs["iou_held_out"] >= floor["iou_held_out"], cs
    assert metrics["texture"]["texels_seen_share"] > floor["texels_seen"]
    bf, ceil = metrics["body_fit"], CEILINGS[clip]
    # the p90 is a tail: above the mean (measured 1.4 x), under its measured ceiling
    assert bf["keypoint_error_px_mean"] < bf["keypoint_error_px_p90"] < ceil["keypoint_p90_px"]
    assert 0 < bf["joint_jitter_mm_per_frame"] < ceil["jitter_mm"], bf
    stages = ("body fit", "consensus shape", "frame refinement", "texture", "export")
    for stage in stages if refinement else stages[:2] + stages[3:]:
        assert metrics["stages"][stage]["wall_s"] > 0
    assert job["metrics"]["iou_held_out"] == pytest.approx(cs["iou_held_out"], abs=1e-4)
    if clip == "walk":  # the tracker hands over to the man on the box once the walker left
        assert metrics["perception"]["frames_of_another_person"] > 0
        assert any("somebody else" in w for w in metrics["warnings"])
