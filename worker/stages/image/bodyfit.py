"""Body fit stage: anny fitted to the photo's landmarks and mask (`worker.fitting.monocular`
on one frame, whose smoothness terms then vanish), seen by a perspective camera; the
classical solver runs the one-photo schedule `PHOTO`.

Returns the state with ``avatar`` (the naked fitted body, one frame); adds
``metrics["body_fit"]``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from worker.context import JobContext
from worker.fitting.model import to_avatar
from worker.fitting.monocular import (
    CONFIG,
    DEFAULT_FOV_DEG,
    FitConfig,
    FitWeights,
    camera_for,
    config_for,
    fit,
    frame_metrics,
)
from worker.stages.image.state import ImageState
from worker.stages.state import need

PHOTO = FitConfig(weights=FitWeights(sil=0.0, cover=0.0, prior=0.3),
                  polish_weights=FitWeights(sil=1.0, cover=0.6, prior=0.3))
"""The classical solver's schedule for one photo: the video fit's (`CONFIG`), but its
middle stage without the silhouette terms (the keypoints place the limbs; the silhouette
only polishes them) and the pose prior 30 times as strong in both later stages (one view
leaves a limb's depth to the prior). Bench single-image case, seeds 0 and 1 of the small
preset, 4 photos: PA-MPJPE 43.4 -> 15.6 mm, the implicit surface's P2S / Chamfer after ICP
18.1 / 18.6 -> 12.7 / 12.1 mm. With the video's silhouette weight in the middle stage, the
silhouette pulled one photo's raised arm down onto the dress (its wrist 57 cm off); a
term on MediaPipe's world landmarks (root-aligned, scale-fitted) made it worse (PA-MPJPE
15.6 -> 17.5 mm at weight 0.3)."""


def config_for_photo(solver: str) -> FitConfig:
    """The one-photo fit's config for the job's `solver` option: `PHOTO` for the
    classical solver, the video's for the learned one."""
    config = config_for(solver)
    return PHOTO if config is CONFIG else config


def run(ctx: JobContext, state: ImageState) -> ImageState:
    frames = need(state.frames, "frames")
    per = need(state.perception, "perception")
    focal = state.options.focal_length_px
    used = np.array([0])
    cam = camera_for(frames, focal)
    model, info = fit(frames, per, used, cam, config_for_photo(state.options.solver),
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
