"""Triangulation stage: anny's 23 keypoints in 3D from the fit views' MediaPipe detections
(`worker.multiview.skeleton`).

RANSAC over views per joint, then, when its weights are installed, the learned view
scorer (`worker.multiview.view_scorer`) sets each view's say. A calibration that does not
belong to the views shows here: the views' detections do not meet in 3D, and the job
fails with ``inconsistent_calibration``.

A fit view whose left and right labels disagree with the others (MediaPipe swaps the sides
of a person seen from behind) has them exchanged first (`unswap`; a held-out view against
the fit views' skeleton, so that it is scored on the same labels): counted per view in
``left_right_swapped`` (frame x group).

Returns the state with ``skeleton`` (`Skeleton`) and adds ``metrics["triangulation"]``
(reprojection error in px on the fit views and, for a held-out view, on it). A view's
detection in a frame that does not meet the triangulated person (its tracker followed a
bystander) is looked at again for everyone in it (`worker.multiview.association.redetect`):
the person found where the triangulated skeleton projects replaces it (counted in
``frames_found_again``); otherwise it is dropped, its mask cleared in
``detections.masks``, and counted in ``frames_of_another_person``. With three or more fit
views, a bundle adjustment of their cameras (pose, principal point, focal length, near
the file's) to the detections is estimated (`worker.multiview.refinement`) and reported in
``camera_refinement``; with ``DOPPEL_MULTIVIEW_REAIM_CAMERAS`` it is applied (when it
lowers the disagreement on held-back frames) and the later stages use the moved cameras.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from api_schemas.errors import DoppelError, ErrorCode
from worker.body import keypoints
from worker.context import JobContext
from worker.multiview import association, refinement
from worker.multiview.skeleton import (
    AGREEMENT_RADIUS,
    BAD_REPROJECTION,
    INLIER_SHARE,
    MIN_AGREEMENT,
    other_person,
    reprojection_px,
    triangulate,
    unswap,
    unswap_against,
    view_targets,
)
from worker.stages.multiview.state import MultiviewState, Skeleton
from worker.stages.state import need


def run(ctx: JobContext, state: MultiviewState) -> MultiviewState:
    views = need(state.views, "views")
    det = need(state.detections, "detections")
    cams, fit, names, fitted = views.cameras, views.fit, views.names, det.fitted
    xy, conf = view_targets(det.per_view, fitted)
    side = max(cams[0].width, cams[0].height)
    fit_idx = np.flatnonzero(fit)
    tau = INLIER_SHARE * side
    # the fit views' left/right labels made to agree before anything is triangulated
    swaps = np.zeros((len(cams), len(fitted), 2), bool)
    xy[fit_idx], conf[fit_idx], swaps[fit_idx] = unswap(
        [cams[i] for i in fit_idx], xy[fit_idx], conf[fit_idx], AGREEMENT_RADIUS * tau)
    X, info = triangulate([cams[i] for i in fit_idx], xy[fit_idx], conf[fit_idx], tau)
    ctx.progress(0.5)
    # the calibration check first, on every detection: a wrong calibration would make
    # every view's detections look like somebody else's
    err, med = reprojection_px(cams, X, xy, conf)
    valid = np.isfinite(X).all(-1)
    fm = med[fit_idx]
    worst = int(fit_idx[np.nanargmax(fm)]) if np.isfinite(fm).any() else int(fit_idx[0])
    if valid.mean() < 0.3 or not med[worst] <= BAD_REPROJECTION * side:
        raise DoppelError(
            ErrorCode.inconsistent_calibration,
            f"the views' detections do not meet in 3D: view {names[worst]}'s median "
            f"reprojection error is {med[worst]:.1f} px, {100 * valid.mean():.0f}% of the "
            "joints triangulated",
            "check that the calibration belongs to these views (camera names, order, units)")
    # re-aim the fit views from their own detections (`worker.multiview.refinement`)
    reaim = ctx.settings.multiview_reaim_cameras
    moves, refined = refinement.refine([cams[i] for i in fit_idx], xy[fit_idx],
                                       conf[fit_idx], tau, final=reaim)
    med_calibrated = med
    if refined["applied"] and not reaim:
        refined |= {"applied": False, "reason": "reported only (DOPPEL_MULTIVIEW_REAIM_CAMERAS "
                    "is off): on the real capture it did not lower the held-out view's "
                    "error"}
    if refined["applied"]:
        cams, records = list(cams), list(views.records)
        for k, i in enumerate(fit_idx):
            cams[i] = refinement.adjusted(cams[i], moves[k])
            records[i] = records[i] | {"K": cams[i].K.tolist(), "R": cams[i].R.tolist(),
                                       "t": cams[i].t.tolist(),
                                       "refined": refinement.camera_move(moves[k])}
        views = replace(views, cameras=cams, records=records)
        X, info = triangulate([cams[i] for i in fit_idx], xy[fit_idx], conf[fit_idx], tau)
        err, med = reprojection_px(cams, X, xy, conf)
        valid = np.isfinite(X).all(-1)
    refined["moves"] = {names[i]: refinement.camera_move(moves[k])
                        for k, i in enumerate(fit_idx)}
    refined["reprojection_px_median_as_calibrated"] = {
        n: round(float(e), 2) for n, e in zip(names, med_calibrated, strict=True)}
    ctx.progress(0.65)
    held = np.flatnonzero(~fit)
    if len(held):  # a held-out view's labels against the fit views' skeleton, to score it
        xy[held], conf[held], swaps[held] = unswap_against(
            [cams[i] for i in held], X, xy[held], conf[held], AGREEMENT_RADIUS * tau)
    other = other_person(cams, X, xy, conf, AGREEMENT_RADIUS * tau)
    found_again = 0
    if other.any():  # the tracker followed somebody else: look for the person themselves
        cs, ts = np.nonzero(other)
        ok_t = np.isfinite(X).all(-1).any(-1)
        pick = [(c, t) for c, t in zip(cs, ts, strict=True) if ok_t[t]]
        again = association.redetect([det.images[c, t] for c, t in pick],
                                     [cams[c] for c, _ in pick], [X[t] for _, t in pick],
                                     ctx.settings.min_visible_landmarks,
                                     AGREEMENT_RADIUS * tau, MIN_AGREEMENT)
        masks = det.masks.copy()
        for (c, t), d in zip(pick, again, strict=True):
            if d is None:
                continue
            kx, kc = keypoints.targets(d.landmarks[None])
            xy[c, t], conf[c, t], masks[c, t] = kx[0], kc[0], d.mask
            other[c, t] = False
            found_again += 1
        det = replace(det, masks=masks)
    conf = np.where(other[..., None], 0.0, conf)
    if other[fit_idx].any():  # once more without them: they may have pulled some joints
        X, info = triangulate([cams[i] for i in fit_idx], xy[fit_idx], conf[fit_idx], tau)
        valid = np.isfinite(X).all(-1)
    if other.any():
        det = replace(det, masks=det.masks & ~other[..., None, None])
        ctx.warn("a view's tracker followed somebody else in " + ", ".join(
            f"{names[c]} ({int(k)} frames)" for c, k in enumerate(other.sum(1)) if k) +
            ": those detections and masks are not used")
        err, med = reprojection_px(cams, X, xy, conf)
    ctx.progress(0.8)
    ctx.metrics["triangulation"] = info | {
        "frames": int(len(fitted)),
        "joints_triangulated_share": round(float(valid.mean()), 4),
        "reprojection_px": {n: round(float(e), 2) for n, e in zip(names, err, strict=True)},
        "reprojection_px_median": {n: round(float(e), 2)
                                   for n, e in zip(names, med, strict=True)},
        "reprojection_px_fit_views": round(float(np.nanmean(err[fit_idx])), 2),
        "reprojection_px_held_out": round(float(np.nanmean(err[~fit])), 2)
        if (~fit).any() else None,
        "inlier_radius_px": round(tau, 1),
        "frames_of_another_person": {n: int(k) for n, k in zip(names, other.sum(1),
                                                                strict=True)},
        "frames_found_again": found_again,
        "left_right_swapped": {n: int(k) for n, k in zip(names, swaps.sum((1, 2)),
                                                          strict=True)},
        "camera_refinement": refined,
    }
    return replace(state, views=views, detections=det, skeleton=Skeleton(X, xy, conf))
