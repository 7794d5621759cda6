"""Triangulation: anny's 23 keypoints in 3D from the fit views' MediaPipe detections.

RANSAC over views per joint (`worker.triangulation.ransac`), then, when its weights are
installed, the learned view scorer (`worker.scoring`) sets each view's say. A
calibration that does not belong to the views shows here: the views' detections do not
meet in 3D, and the job fails with ``inconsistent_calibration``.

Leaves ``ctx.data["skeleton"]`` ((T, 23, 3) metres, NaN where no two views agree),
``["view_keypoints"]`` ((C, T, 23, 2) px) and ``["view_confidence"]`` ((C, T, 23)), and
adds ``metrics["triangulation"]`` (reprojection error in px on the fit views and, for a
held-out view, on it).
"""

from __future__ import annotations

import numpy as np

from api_schemas.errors import DoppelError, ErrorCode
from worker import keypoints, triangulation
from worker.context import JobContext
from worker.scoring import model as scoring

INLIER_SHARE = 0.02  # RANSAC inlier radius, share of the longer image side
BAD_REPROJECTION = 0.04  # a fit view's median reprojection error (share of the longer side)
# beyond which its calibration cannot belong to it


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


def run(ctx: JobContext) -> None:
    cams = ctx.data["cameras"]
    fit = ctx.data["fit_views"]
    names = ctx.data["view_names"]
    fitted = ctx.data["fitted_frames"]
    xy, conf = view_targets(ctx.data["view_perception"], fitted)
    side = max(cams[0].width, cams[0].height)
    fit_idx = np.flatnonzero(fit)
    X, info = triangulate([cams[i] for i in fit_idx], xy[fit_idx], conf[fit_idx],
                          INLIER_SHARE * side)
    ctx.progress(0.8)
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
        "inlier_radius_px": round(INLIER_SHARE * side, 1),
    }
