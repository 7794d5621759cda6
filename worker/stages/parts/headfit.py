"""Head fit stage: anny's face to the head video's FaceMesh landmarks, on the body's own
phenotype (anny's average one for a head alone): per-frame head pose and 52 facial-action
weights, one set of head shape offsets (`worker.fitting.head`). Every other found frame
shapes the head; the rest are held out and scored.

Returns the state with ``head``; adds ``metrics["head_fit"]`` (landmark reprojection in
pixels of the sampled frames and scaled to a 720-pixel-high frame).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from worker.context import JobContext
from worker.fitting.head import fit_head, rest_body
from worker.fitting.monocular import camera_for
from worker.stages.parts.state import PartsState
from worker.stages.state import need

REFERENCE_HEIGHT_PX = 720  # errors are also given as if the frames were this high
ACTIVE = 0.2  # an action weight above this counts as used in a frame


def run(ctx: JobContext, state: PartsState) -> PartsState:
    if state.head_frames is None:
        ctx.metrics.setdefault("parts", {}).setdefault("skipped", []).append("head fit")
        return state
    frames = state.head_frames
    face = need(state.face, "face landmarks")
    cam = camera_for(frames, state.options.head_focal_length_px)
    base = state.body.avatar if state.body is not None else None
    if base is None:
        base = rest_body(cam)
    t0 = time.perf_counter()
    fit = fit_head(face, cam, base.rest_vertices, base.faces,
                   progress=lambda f: ctx.progress(0.98 * f))
    k = REFERENCE_HEIGHT_PX / frames.size[1]
    per_frame = fit.error_px.mean(1)
    held = fit.held_out_error_px()
    used = fit.weights > ACTIVE
    top = np.argsort(-fit.weights.mean(0))[:8]
    mag = np.linalg.norm(fit.offsets, axis=1)
    ctx.metrics["head_fit"] = {
        "frames_fitted": int(len(fit.used)),
        "key_frames": int(fit.key.sum()),
        "held_out_frames": int((~fit.key).sum()),
        "landmarks": int(fit.error_px.shape[1]),
        "landmark_error_px_key": float(fit.error_px[fit.key].mean()),
        "landmark_error_px_held_out": held,
        "landmark_error_px_held_out_at_720p": None if held is None else held * k,
        "landmark_error_px_per_frame": [round(float(x), 3) for x in per_frame],
        "frame_height_px": frames.size[1],
        "phenotype_from": "body video" if state.body is not None else "anny average",
        "focal_px": float(cam.K[0, 0]),
        "shape_offset_mm_mean": float(mag[fit.coverage > 0.5].mean() * 1000),
        "shape_offset_mm_max": float(mag.max() * 1000),
        "face_vertices": int((fit.coverage > 0.5).sum()),
        "actions_active_per_frame": float(used.sum(1).mean()),
        "actions_mean_weight": {fit.names[i]: round(float(fit.weights[:, i].mean()), 4)
                                for i in top},
        "wall_s": round(time.perf_counter() - t0, 3),
    }
    return replace(state, head=fit)
