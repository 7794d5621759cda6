"""The texture and export stages on a synthetic avatar, with a reporter that records."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np

from api_schemas.jobs import MonocularOptions
from doppel.media import sniff
from doppel.settings import Settings
from tests.helpers.avatars import synthetic_avatar
from tests.helpers.reporters import Recorder
from tests.helpers.textures import stage_inputs
from worker.context import JobContext
from worker.export import validate
from worker.stages import export
from worker.stages.monocular import MonocularState, texture


def test_texture_then_export(tmp_path):
    av = dataclasses.replace(synthetic_avatar())
    images, masks, frames, per = stage_inputs(av)
    n = len(images)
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
