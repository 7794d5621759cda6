"""The wrinkle stage on a synthetic avatar's textured renders, then the texture and export
stages on its finer mesh: both glb files valid, the texture seen as before."""

from __future__ import annotations

import numpy as np

from api_schemas.jobs import MonocularOptions
from doppel.settings import Settings
from tests.helpers.avatars import synthetic_avatar
from tests.helpers.reporters import Recorder
from tests.helpers.textures import stage_inputs
from worker.context import JobContext
from worker.export import validate
from worker.stages import export
from worker.stages.monocular import MonocularState, texture, wrinkles
from worker.texture.bake import bake_texture


def test_wrinkles_then_texture_and_export_on_the_finer_mesh(tmp_path, monkeypatch):
    monkeypatch.setattr(wrinkles, "ITERATIONS", 8)  # the solve itself: tests/worker/wrinkles
    av = synthetic_avatar(frames=2)
    images, masks, frames, per = stage_inputs(av)
    rec = Recorder()
    opts = MonocularOptions(texture_size=512, wrinkles=True)
    ctx = JobContext("job", opts, [], tmp_path, Settings(), rec,
                     plan=[("wrinkles", 1.0), ("texture", 1.0), ("export", 1.0)])
    ctx.begin_stage(0)
    state = wrinkles.run(ctx, MonocularState(opts, frames=frames, perception=per, avatar=av))
    m = ctx.metrics["wrinkles"]
    assert m["vertices_before"] == 13718 and m["vertices"] == len(state.avatar.rest_vertices)
    assert m["vertices"] > 3.9 * 13718 and m["frames_used"] == [0, 1] and m["iterations"] == 8
    assert m["normal_term_after"] < m["normal_term_before"]
    assert 0 < m["displacement_mm_mean"] < m["displacement_mm_max"] <= 15
    assert m["wall_s"] >= m["solve_s"] > 0
    ctx.begin_stage(1)
    state = texture.run(ctx, state)
    coarse = bake_texture(av, images, masks, size=512, max_views=24)
    seen = ctx.metrics["texture"]["texels_seen_share"]
    assert abs(seen - coarse.seen_share) < 0.04  # the finer mesh's visibility is finer
    # the texture maps the same: the finer mesh's bake matches the coarse mesh's where
    # both saw the surface
    both = coarse.weight > 0
    diff = np.abs(coarse.texture.astype(int) - state.avatar.texture.astype(int))[both]
    assert np.median(diff) <= 6
    ctx.begin_stage(2)
    export.run(ctx, state)
    e = ctx.metrics["export"]
    assert e["glb_vertices"] > m["vertices"]  # split along the UV seams
    if validate.available():
        assert e["validation"]["avatar.glb"]["errors"] == 0
        assert e["validation"]["frames.glb"]["errors"] == 0
    assert all("of the texture was seen" in w for w in rec.warnings)  # two frames only
