"""Multi-view body fit stage: one anny phenotype, a pose and root translation per fitted
frame, against the triangulated skeleton and every fit view at once
(`worker.fitting.multiview`).

Returns the state with ``avatar`` (T fitted frames, offsets zero, the camera the first fit
view's); adds ``metrics["body_fit"]`` with the silhouette IoU and keypoint reprojection
error per view, fit views and held-out view apart, and each fit view's weight in the fit
(``view_weights``: its agreement with the triangulated skeleton).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from worker.context import JobContext
from worker.fitting.model import to_avatar
from worker.fitting.motion import jitter_mm
from worker.fitting.multiview import CONFIG, fit, view_scores
from worker.stages.multiview.state import MultiviewState
from worker.stages.state import need


def run(ctx: JobContext, state: MultiviewState) -> MultiviewState:
    views = need(state.views, "views")
    det = need(state.detections, "detections")
    sk = need(state.skeleton, "skeleton")
    cams, fit_v, names, fitted = views.cameras, views.fit, views.names, det.fitted
    xy, conf, masks = sk.keypoints, sk.confidence, det.masks
    idx = np.flatnonzero(fit_v)
    model, info = fit([cams[i] for i in idx], xy[idx], conf[idx], masks[idx], sk.points,
                      replace(CONFIG, solver=state.options.solver),
                      progress=lambda f: ctx.progress(0.9 * f))
    first = views.first_fit
    frames = views.frames[first]
    avatar = to_avatar(model, frames, fitted, cams[first])
    iou, err, med = view_scores(avatar, cams, xy, conf, masks, model)
    held = ~fit_v
    ctx.metrics["body_fit"] = {
        "frames_used": int(len(fitted)),
        "views_fitted": [names[i] for i in idx],
        "views_held_out": [names[i] for i in np.flatnonzero(held)],
        "mask_iou_per_view": {n: round(float(np.nanmean(iou[c])), 4) for c, n in enumerate(names)},
        "keypoint_error_px_per_view": {n: round(float(err[c]), 2)
                                       for c, n in enumerate(names)},
        "keypoint_error_px_median_per_view": {n: round(float(med[c]), 2)
                                              for c, n in enumerate(names)},
        "mask_iou_fit_views": round(float(np.nanmean(iou[fit_v])), 4),
        "mask_iou_held_out": round(float(np.nanmean(iou[held])), 4) if held.any() else None,
        "keypoint_error_px_fit_views": round(float(np.nanmean(err[fit_v])), 2),
        "keypoint_error_px_mean": round(float(np.nanmean(err[fit_v])), 2),  # job headline
        "keypoint_error_px_held_out": round(float(np.nanmean(err[held])), 2)
        if held.any() else None,
        "phenotype": dict(zip(("gender", "age", "muscle", "weight", "height", "proportions"),
                              avatar.phenotype.round(3).tolist(), strict=True)),
        "joint_jitter_mm_per_frame": jitter_mm(avatar, frames.times_s[fitted],
                                               frames.source_fps),
        "energy": info["energy"],
        "lbfgs_polish_kept": info["lbfgs_kept"],
        "keyframes": info.get("keyframes"),  # None: every frame had the full schedule
        "view_weights": dict(zip([names[i] for i in idx], info["view_weights"], strict=True)),
    }
    ctx.progress(1.0)
    return replace(state, avatar=avatar)
