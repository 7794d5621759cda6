"""Head fit stage: anny's face to the head video's FaceMesh landmarks, on the body's own
phenotype (anny's average one for a head alone): per-frame head pose and 52 facial-action
weights, one set of head shape offsets (`worker.fitting.head`). Every other found frame
shapes the head; the rest are held out and scored.

Identity: with a body video whose face FaceMesh finds (at least `MIN_BODY_FACE_PX` high),
the face's shape is fitted on the body video alone as well, and the two shapes compared:
the RMS distance between them over the face's vertices (``identity_mismatch_mm``); above
`MISMATCH_WARN_MM` the job warns that the parts may show different people.

Returns the state with ``head``; adds ``metrics["head_fit"]`` (landmark reprojection in
pixels of the sampled frames and scaled to a 720-pixel-high frame, over the landmarks
whose surface faces the camera in the fitted pose).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from worker.context import JobContext
from worker.fitting.head import HeadFit, fit_head, rest_body, shape_mismatch_mm
from worker.fitting.monocular import camera_for
from worker.perception.face import FACE_OVAL
from worker.stages.parts.state import PartsState
from worker.stages.state import need

REFERENCE_HEIGHT_PX = 720  # errors are also given as if the frames were this high
ACTIVE = 0.2  # an action weight above this counts as used in a frame
MIN_BODY_FACE_PX = 40.0  # smaller faces in the body video are not compared
MISMATCH_WARN_MM = 6.0  # face shapes further apart than this: a warning. Measured with
# `shape_mismatch_mm` on anny's average head, the shape free of similarity motions: the same
# person 2.2 mm (the real face clip's two halves), 2.5 mm (a bench subject's 720p body and
# head videos), 5.3-6.2 mm (bench subjects seen at other turns of the head); different people
# 2.1-5.0 mm (27 pairs of real faces: the face clip and 6 photos; the face clip against the
# others 2.9-4.7 mm) and 1.2-8.8 mm with the bench cast, whose faces are anny's own. The
# ranges overlap: this measure does not tell people apart, and the threshold is not
# calibrated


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
    # without the face oval's 36 contour points, which slide over the cheek as the head turns
    rest = np.setdiff1d(np.arange(fit.error_px.shape[1]), FACE_OVAL)
    inner = float(fit.error_px[~fit.key][:, rest].mean()) if (~fit.key).any() else None
    used = fit.weights > ACTIVE
    top = np.argsort(-fit.weights.mean(0))[:8]
    mag = np.linalg.norm(fit.offsets, axis=1)
    ctx.metrics["head_fit"] = {
        "frames_fitted": int(len(fit.used)),
        "key_frames": int(fit.key.sum()),
        "held_out_frames": int((~fit.key).sum()),
        "landmarks": int(fit.error_px.shape[1]),
        "landmark_error_px_key": float(fit.error_px[fit.key][fit.visible[fit.key]].mean()),
        "landmarks_visible_share": float(fit.visible.mean()),
        "landmark_error_px_held_out": held,
        "landmark_error_px_held_out_at_720p": None if held is None else held * k,
        "landmark_error_px_held_out_inner": inner,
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
    if state.body is not None and state.body_face is not None:
        ctx.metrics["head_fit"] |= identity_check(ctx, state, base.rest_vertices, base.faces,
                                                  fit)
    ctx.progress(1.0)
    return replace(state, head=fit)


def identity_check(ctx: JobContext, state: PartsState, rest: np.ndarray, faces: np.ndarray,
                   fit: HeadFit) -> dict:
    """The face's shape fitted on the body video alone, against the head video's: the
    ``identity_*`` metrics, and a warning when they differ (see the module docstring)."""
    bf = need(state.body_face, "body video face")
    frames = need(state.body, "body").frames
    big = bf.found & (np.nan_to_num(bf.face_height_px()) >= MIN_BODY_FACE_PX)
    out: dict = {"identity_body_frames_with_face": int(bf.found.sum()),
                 "identity_body_face_px_median": float(np.nanmedian(bf.face_height_px()))
                 if bf.found.any() else None}
    if big.sum() < 2:
        out["identity_mismatch_mm"] = None
        out["identity_note"] = (f"not measured: the body video shows the face at under "
                                f"{MIN_BODY_FACE_PX:.0f} px in all but {int(big.sum())} "
                                "frames")
        return out
    track = replace(bf, found=big)
    other = fit_head(track, camera_for(frames, state.options.focal_length_px), rest, faces,
                     iters=(150, 1))
    mm = shape_mismatch_mm(fit, other)
    out |= {"identity_mismatch_mm": mm, "identity_body_frames_used": int(big.sum()),
            "identity_warn_above_mm": MISMATCH_WARN_MM}
    if mm > MISMATCH_WARN_MM:
        ctx.warn(f"the head video's face and the body video's differ by {mm:.1f} mm RMS in "
                 "shape: they may show different people (the head video's face is used)")
    return out
