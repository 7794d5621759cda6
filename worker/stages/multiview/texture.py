"""Multi-view texture stage: bake the avatar's UV texture from every view of the fitted
frames (`worker.texture.bake.bake_shots`), each picture with its own calibrated camera.

Uses every view, a held-out one too (it is held out of the fit, not of the colours).
Returns the state with the avatar's ``texture``; publishes ``texture.png``, adds
``metrics["texture"]``.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from worker.context import JobContext
from worker.export.preview import write_png
from worker.stages.multiview.state import MultiviewState
from worker.stages.state import need
from worker.texture.bake import Shot, bake_shots, pick_views

MAX_FRAMES = 6  # fitted frames baked from, spread over the sequence (each in every view)


def run(ctx: JobContext, state: MultiviewState) -> MultiviewState:
    avatar = need(state.avatar, "fitted body")
    cams = need(state.views, "views").cameras
    det = need(state.detections, "detections")
    images, masks = det.images, det.masks
    size = state.options.texture_size
    t0 = time.perf_counter()
    frames = pick_views(avatar.num_frames, MAX_FRAMES)
    shots = [Shot(int(t), images[c, t], masks[c, t].astype(np.uint8), cams[c])
             for t in frames for c in range(len(cams))]
    erode = max(2, round(min(cams[0].width, cams[0].height) / 200))
    bake = bake_shots(avatar, shots, size, erode, progress=lambda f: ctx.progress(0.95 * f))
    avatar = replace(avatar, texture=bake.texture)
    path = write_png(ctx.workdir / "texture.png", bake.texture)
    ctx.publish("texture.png", path, "image/png")
    ctx.metrics["texture"] = {
        "size": size,
        "texels_seen_share": round(bake.seen_share, 4),
        "frames_used": int(len(frames)),
        "views_used": len(cams),
        "shots": len(shots),
        "png_bytes": path.stat().st_size,
        "wall_s": round(time.perf_counter() - t0, 3),
    }
    return replace(state, avatar=avatar)
