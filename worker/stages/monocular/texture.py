"""Texture stage: bake the avatar's UV texture from the frames (see `worker.texture`).

Returns the state with the avatar's ``texture`` ((S, S, 3) uint8 RGB, S =
``options.texture_size``); publishes ``texture.png`` and adds ``metrics["texture"]``.
"""

from __future__ import annotations

import time
from dataclasses import replace

from worker.context import JobContext
from worker.export.preview import write_png
from worker.parallel import stage_workers
from worker.stages.monocular.state import MonocularState
from worker.stages.state import need
from worker.texture.bake import bake_texture

MAX_VIEWS = 24  # frames used for baking, spread over the clip
LOW_COVERAGE = 0.5  # warn below this share of texels seen


def run(ctx: JobContext, state: MonocularState) -> MonocularState:
    avatar = need(state.avatar, "fitted body")
    frames = need(state.frames, "frames")
    per = need(state.perception, "perception")
    size = state.options.texture_size
    t0 = time.perf_counter()
    bake = bake_texture(avatar, frames.images, per.masks, size=size, max_views=MAX_VIEWS,
                        found=per.found, progress=lambda f: ctx.progress(0.95 * f),
                        workers=stage_workers(ctx.settings))
    avatar = replace(avatar, texture=bake.texture)
    path = write_png(ctx.workdir / "texture.png", bake.texture)
    ctx.publish("texture.png", path, "image/png")
    seen = bake.seen_share
    w = bake.weight[bake.island]
    ctx.metrics["texture"] = {
        "size": size,
        "texels_seen_share": round(seen, 4),
        "views_used": int(len(bake.views)),
        "frames_available": avatar.num_frames,
        "max_views": MAX_VIEWS,
        "subsampled": bool(avatar.num_frames > len(bake.views)),
        "mean_view_weight_seen": round(float(w[w > 0].mean()) if (w > 0).any() else 0.0, 4),
        "png_bytes": path.stat().st_size,
        "bake_wall_s": round(bake.wall_s, 3),
        "wall_s": round(time.perf_counter() - t0, 3),
    }
    if seen < LOW_COVERAGE:
        ctx.warn(f"only {100 * seen:.0f}% of the texture was seen in the video; the rest is "
                 "filled in from neighbouring colours")
    return replace(state, avatar=avatar)
