"""Body fit stage: one anny phenotype for the video, a pose and root translation per
frame, and a perspective camera (`worker.fitting.monocular`).

Returns the state with ``avatar`` (the naked fitted body); adds ``metrics["body_fit"]``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from worker.context import JobContext
from worker.fitting.model import to_avatar
from worker.fitting.monocular import DEFAULT_FOV_DEG, camera_for, config_for, fit, frame_metrics
from worker.fitting.motion import jitter_mm
from worker.stages.monocular.state import MonocularState
from worker.stages.state import need


def run(ctx: JobContext, state: MonocularState) -> MonocularState:
    frames = need(state.frames, "frames")
    per = need(state.perception, "perception")
    focal = state.options.focal_length_px
    used = np.flatnonzero(per.found)
    cam = camera_for(frames, focal)
    model, info = fit(frames, per, used, cam, config_for(state.options.solver),
                      progress=lambda f: ctx.progress(0.95 * f))
    avatar = to_avatar(model, frames, used, cam)
    fm = frame_metrics(avatar, per, model, cam, *info["targets"])
    ctx.progress(1.0)
    err = np.array(fm["keypoint_error_px"])
    ctx.metrics["body_fit"] = {
        "frames_used": int(len(used)),
        "frames_turned_back": int(info["flips"].sum()),
        "frames_dropped": int(len(per.found) - len(used)),
        "focal_px": float(cam.K[0, 0]),
        "focal_source": "options" if focal
        else f"assumed {DEFAULT_FOV_DEG:.0f} deg field of view",
        "keypoint_error_px_mean": float(np.nanmean(err)),
        "keypoint_error_px_p90": float(np.nanpercentile(err, 90)),
        "naked_mask_iou_mean": float(np.mean(fm["mask_iou"])),
        "phenotype": dict(zip(("gender", "age", "muscle", "weight", "height", "proportions"),
                              avatar.phenotype.round(3).tolist(), strict=True)),
        "joint_jitter_mm_per_frame": jitter_mm(avatar, frames.times_s[used],
                                                frames.source_fps),
        "energy": info["energy"],
        "per_frame": fm,
    }
    return replace(state, avatar=avatar)
