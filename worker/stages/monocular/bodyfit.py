"""Body fit stage: one anny phenotype for the video, a pose and root translation per
frame, and a perspective camera (`worker.fitting.monocular`).

For photos around a person (`Frames.stills`) the smoothness over time is off, and
``metrics["body_fit"]["coverage_deg"]`` says how far round them the photos go
(`worker.fitting.coverage`), with a warning under 180 degrees.

Returns the state with ``avatar`` (the naked fitted body); adds ``metrics["body_fit"]``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from worker.context import JobContext
from worker.fitting.coverage import coverage_deg, root_yaw_deg
from worker.fitting.model import to_avatar
from worker.fitting.monocular import DEFAULT_FOV_DEG, camera_for, config_for, fit, frame_metrics
from worker.fitting.motion import jitter_mm
from worker.stages.monocular.state import MonocularState
from worker.stages.state import need

# Photos around a person that span less than this (degrees, from the fitted root yaw)
# leave a side unseen: warned about.
STILLS_MIN_COVERAGE_DEG = 180.0


def run(ctx: JobContext, state: MonocularState) -> MonocularState:
    frames = need(state.frames, "frames")
    per = need(state.perception, "perception")
    focal = state.options.focal_length_px
    used = np.flatnonzero(per.found)
    cam = camera_for(frames, focal)
    config = config_for(state.options.solver)
    if frames.stills:  # photos around the person: no motion between them to smooth
        config = replace(config, weights=replace(config.weights, accel=0.0),
                         polish_weights=replace(config.polish_weights, accel=0.0))
    model, info = fit(frames, per, used, cam, config=config,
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
        "joint_jitter_mm_per_frame": None if frames.stills else
        jitter_mm(avatar, frames.times_s[used], frames.source_fps),
        "energy": info["energy"],
        "per_frame": fm,
    }
    if frames.stills:
        yaw = root_yaw_deg(avatar)
        cov = coverage_deg(yaw)
        ctx.metrics["body_fit"] |= {"coverage_deg": round(cov, 1),
                                    "root_yaw_deg": yaw.round(1).tolist()}
        if cov < STILLS_MIN_COVERAGE_DEG:
            ctx.warn(f"the photos cover {cov:.0f} degrees around the person (less than "
                     f"{STILLS_MIN_COVERAGE_DEG:.0f}): the sides not seen are guessed")
    return replace(state, avatar=avatar)
