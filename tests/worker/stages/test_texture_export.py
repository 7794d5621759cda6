"""The texture and export stages on a synthetic avatar, with a reporter that records."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np

from api_schemas.jobs import MonocularOptions
from doppel.media import Frames, sniff
from doppel.settings import Settings
from tests.helpers.avatars import synthetic_avatar
from tests.helpers.textures import known_texture, render_frames
from worker.context import JobContext, Reporter
from worker.export import validate
from worker.perception.pose import Perception
from worker.stages import export
from worker.stages.monocular import MonocularState, texture


class Recorder(Reporter):
    def __init__(self) -> None:
        self.artifacts: dict[str, tuple[Path, str]] = {}
        self.warnings: list[str] = []
        self.last = 0.0

    def progress(self, stage, stage_progress, progress, eta_s):
        self.last = stage_progress

    def artifact(self, name, path, media_type):
        self.artifacts[name] = (Path(path), media_type)

    def warn(self, message):
        self.warnings.append(message)


def test_texture_then_export(tmp_path):
    av = dataclasses.replace(synthetic_avatar())
    images, masks = render_frames(av, known_texture(256))
    n = len(images)
    frames = Frames(images, np.arange(n) * 2, 12.0, 24.0, (256, 384), 1.0, 2 * n)
    per = Perception(np.zeros((n, 33, 4), np.float32), np.zeros((n, 33, 3), np.float32),
                     masks, np.ones(n, bool))
    rec = Recorder()
    opts = MonocularOptions(texture_size=512)
    ctx = JobContext("job", opts, [], tmp_path, Settings(), rec,
                     plan=[("texture", 1.0), ("export", 1.0)])
    ctx.begin_stage(0)
    state = texture.run(ctx, MonocularState(opts, frames=frames, perception=per, avatar=av))
    assert av.texture is None  # the stage returns a new avatar
    av = state.avatar
    assert av.texture.shape == (512, 512, 3)
    m = ctx.metrics["texture"]
    assert m["size"] == 512 and m["views_used"] == n and 0.75 < m["texels_seen_share"] < 0.9
    path, media = rec.artifacts["texture.png"]
    assert media == "image/png"
    np.testing.assert_array_equal(cv2.imread(str(path))[..., ::-1], av.texture)

    ctx.begin_stage(1)
    assert export.run(ctx, state) is state
    want = {"avatar.glb": "model/gltf-binary", "frames.glb": "model/gltf-binary",
            "body.json": "application/json", "overlay.mp4": "video/mp4",
            "turntable.png": "image/png"}
    for name, media in want.items():
        p, mt = rec.artifacts[name]
        assert mt == media and p.stat().st_size > 0
        assert sniff(p) == media or name.endswith(".glb")
    assert rec.artifacts["avatar.glb"][0].read_bytes()[:4] == b"glTF"
    assert "metrics.json" not in rec.artifacts
    e = ctx.metrics["export"]
    assert set(e["bytes"]) == set(want) and e["glb_vertices"] == 14898
    if validate.available():
        assert e["validation"]["avatar.glb"]["errors"] == 0
        assert e["validation"]["frames.glb"]["errors"] == 0
    body = json.loads(rec.artifacts["body.json"][0].read_text())
    assert body["frames"] == n and body["fps"] == av.fps
    assert body["frame_indices"]["value"] == av.frame_indices.tolist()
    bp = np.array(body["bone_poses"]["value"])
    assert bp.shape == (n, 104, 4, 4)
    np.testing.assert_allclose(bp, av.bone_poses, atol=1e-6)
    np.testing.assert_allclose(np.array(body["camera"]["K"]), av.camera.K)
    assert body["phenotype"]["gender"] == 0.5 and body["units"]["length"] == "metres"
    assert rec.warnings == []
