"""Triangulation: anny's 23 keypoints in 3D from the fit views' MediaPipe detections.

RANSAC over views per joint (`worker.multiview.triangulation.ransac`), then, when its weights are
installed, the learned view scorer (`worker.multiview.view_scorer`) sets each view's say. A
calibration that does not belong to the views shows here: the views' detections do not
meet in 3D, and the job fails with ``inconsistent_calibration``.

Leaves ``ctx.data["skeleton"]`` ((T, 23, 3) metres, NaN where no two views agree),
``["view_keypoints"]`` ((C, T, 23, 2) px) and ``["view_confidence"]`` ((C, T, 23)), and
adds ``metrics["triangulation"]`` (reprojection error in px on the fit views and, for a
held-out view, on it). A view's detection in a frame that does not meet the triangulated
person (`other_person`: its tracker followed a bystander) is dropped, its mask cleared
in ``["view_masks"]``, and counted in ``frames_of_another_person``.
"""

from __future__ import annotations

import numpy as np

from api_schemas.errors import DoppelError, ErrorCode
from worker.body import keypoints
from worker.context import JobContext
from worker.multiview import triangulation
from worker.multiview.view_scorer import model as scoring

INLIER_SHARE = 0.02  # RANSAC inlier radius, share of the longer image side
BAD_REPROJECTION = 0.04  # a fit view's median reprojection error (share of the longer side)
# beyond which its calibration cannot belong to it
# a view's detection in a frame is of somebody else when fewer than this share of its
# confident joints land within AGREEMENT_RADIUS inlier radii of the triangulated skeleton
MIN_AGREEMENT = 0.4
AGREEMENT_RADIUS = 2.0
MIN_JOINTS = 4  # confident joints needed to judge a detection


def view_targets(pers, fitted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """anny-ordered 2D keypoints (C, T, 23, 2) px and confidences (C, T, 23) per view."""
    xy, conf = zip(*(keypoints.targets(p.landmarks[fitted]) for p in pers), strict=True)
    conf = np.stack(conf)
    found = np.stack([p.found[fitted] for p in pers])
    return np.stack(xy), np.where(found[..., None], conf, 0.0)


def triangulate(cams, xy: np.ndarray, conf: np.ndarray, thresh_px: float
                ) -> tuple[np.ndarray, dict]:
    """The skeleton (T, J, 3) from the views' detections: RANSAC, then the learned view
    scorer's weights when its weights file is installed."""
    scorer = scoring.load_default()
    X, inl, w = scoring.triangulate(cams, xy, conf, thresh_px, scorer)
    ok = conf > 0.1
    info = {"method": "ransac" if scorer is None else "ransac + learned view scorer",
            "inlier_share": float(inl[ok].mean()) if ok.any() else 0.0,
            "kept_share": float((w[ok] > 0).mean()) if ok.any() else 0.0}
    return X, info


def reprojection_px(cams, X: np.ndarray, xy: np.ndarray, conf: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Per view, the mean and the median reprojection error (px) of the confident
    detections: (C,), (C,); NaN for a view without any."""
    r = triangulation.residuals(cams, X, xy)
    ok = (conf > 0.5 * keypoints.WEIGHTS) & np.isfinite(r)
    mean = np.array([r[c][ok[c]].mean() if ok[c].any() else np.nan for c in range(len(cams))])
    med = np.array([np.median(r[c][ok[c]]) if ok[c].any() else np.nan
                    for c in range(len(cams))])
    return mean, med


def other_person(cams, X: np.ndarray, xy: np.ndarray, conf: np.ndarray, radius_px: float
                 ) -> np.ndarray:
    """(C, T) bool: view detections that do not belong to the triangulated person X
    (T, J, 3) (a bystander the view's tracker followed). xy: (C, T, J, 2) px; conf:
    (C, T, J)."""
    r = triangulation.residuals(cams, X, xy)
    ok = (conf > 0.5 * keypoints.WEIGHTS) & np.isfinite(r)
    n = ok.sum(-1)
    share = (ok & (r < radius_px)).sum(-1) / np.maximum(n, 1)
    return (n >= MIN_JOINTS) & (share < MIN_AGREEMENT)


def run(ctx: JobContext) -> None:
    cams = ctx.data["cameras"]
    fit = ctx.data["fit_views"]
    names = ctx.data["view_names"]
    fitted = ctx.data["fitted_frames"]
    xy, conf = view_targets(ctx.data["view_perception"], fitted)
    side = max(cams[0].width, cams[0].height)
    fit_idx = np.flatnonzero(fit)
    tau = INLIER_SHARE * side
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
    other = other_person(cams, X, xy, conf, AGREEMENT_RADIUS * tau)
    conf = np.where(other[..., None], 0.0, conf)
    if other[fit_idx].any():  # once more without them: they may have pulled some joints
        X, info = triangulate([cams[i] for i in fit_idx], xy[fit_idx], conf[fit_idx], tau)
        valid = np.isfinite(X).all(-1)
    if other.any():
        ctx.data["view_masks"] = ctx.data["view_masks"] & ~other[..., None, None]
        ctx.warn("a view's tracker followed somebody else in " + ", ".join(
            f"{names[c]} ({int(k)} frames)" for c, k in enumerate(other.sum(1)) if k) +
            ": those detections and masks are not used")
        err, med = reprojection_px(cams, X, xy, conf)
    ctx.progress(0.8)
    ctx.data.update(skeleton=X, view_keypoints=xy, view_confidence=conf)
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
    }
