"""Body fit stage: anny fitted to the photo's landmarks and mask (`worker.fitting.monocular`
on one frame, whose smoothness terms then vanish), seen by a perspective camera.

Returns the state with ``avatar`` (the naked fitted body, one frame); adds
``metrics["body_fit"]``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from worker.context import JobContext
from worker.fitting.model import to_avatar
from worker.fitting.monocular import DEFAULT_FOV_DEG, camera_for, config_for, fit, frame_metrics
from worker.stages.image.state import ImageState
from worker.stages.state import need


def run(ctx: JobContext, state: ImageState) -> ImageState:
    frames = need(state.frames, "frames")
    per = need(state.perception, "perception")
    focal = state.options.focal_length_px
    used = np.array([0])
    cam = camera_for(frames, focal)
    model, info = fit(frames, per, used, cam, config_for(state.options.solver),
                      progress=lambda f: ctx.progress(0.95 * f))
    avatar = to_avatar(model, frames, used, cam)
    fm = frame_metrics(avatar, per, model, cam, *info["targets"])
    ctx.progress(1.0)
    ctx.metrics["body_fit"] = {
        "turned_back": bool(info["flips"][0]),
        "focal_px": float(cam.K[0, 0]),
        "focal_source": "options" if focal
        else f"assumed {DEFAULT_FOV_DEG:.0f} deg field of view",
        "keypoint_error_px_mean": float(fm["keypoint_error_px"][0]),
        "naked_mask_iou": float(fm["mask_iou"][0]),
        "phenotype": dict(zip(("gender", "age", "muscle", "weight", "height", "proportions"),
                              avatar.phenotype.round(3).tolist(), strict=True)),
        "energy": info["energy"],
    }
    return replace(state, avatar=avatar)
