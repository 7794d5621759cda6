"""The person's skeleton in 3D from the fit views' detections: anny-ordered 2D targets per
view, RANSAC triangulation re-weighted by the learned view scorer, reprojection errors,
and the check that a view's detection belongs to the triangulated person (not to a
bystander its tracker followed). Shapes: C views, T frames, J = 23 anny keypoints."""

from __future__ import annotations

import numpy as np

from worker.body import keypoints
from worker.multiview import triangulation
from worker.multiview.view_scorer import model as scoring
from worker.render.camera import Camera

INLIER_SHARE = 0.02  # RANSAC inlier radius, share of the longer image side

BAD_REPROJECTION = 0.04  # a fit view's median reprojection error (share of the longer side)

# beyond which its calibration cannot belong to it
# a view's detection in a frame is of somebody else when fewer than this share of its
# confident joints land within AGREEMENT_RADIUS inlier radii of the triangulated skeleton
MIN_AGREEMENT = 0.4

AGREEMENT_RADIUS = 2.0

MIN_JOINTS = 4  # confident joints needed to judge a detection


def view_targets(pers: list, fitted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """anny-ordered 2D keypoints (C, T, 23, 2) px and confidences (C, T, 23) per view."""
    xy, conf = zip(*(keypoints.targets(p.landmarks[fitted]) for p in pers), strict=True)
    conf = np.stack(conf)
    found = np.stack([p.found[fitted] for p in pers])
    return np.stack(xy), np.where(found[..., None], conf, 0.0)


def triangulate(cams: list[Camera], xy: np.ndarray, conf: np.ndarray, thresh_px: float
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


def reprojection_px(cams: list[Camera], X: np.ndarray, xy: np.ndarray, conf: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Per view, the mean and the median reprojection error (px) of the confident
    detections: (C,), (C,); NaN for a view without any."""
    r = triangulation.residuals(cams, X, xy)
    ok = (conf > 0.5 * keypoints.WEIGHTS) & np.isfinite(r)
    mean = np.array([r[c][ok[c]].mean() if ok[c].any() else np.nan for c in range(len(cams))])
    med = np.array([np.median(r[c][ok[c]]) if ok[c].any() else np.nan
                    for c in range(len(cams))])
    return mean, med


def other_person(cams: list[Camera], X: np.ndarray, xy: np.ndarray, conf: np.ndarray,
                 radius_px: float) -> np.ndarray:
    """(C, T) bool: view detections that do not belong to the triangulated person X
    (T, J, 3) (a bystander the view's tracker followed). xy: (C, T, J, 2) px; conf:
    (C, T, J)."""
    r = triangulation.residuals(cams, X, xy)
    ok = (conf > 0.5 * keypoints.WEIGHTS) & np.isfinite(r)
    n = ok.sum(-1)
    share = (ok & (r < radius_px)).sum(-1) / np.maximum(n, 1)
    return (n >= MIN_JOINTS) & (share < MIN_AGREEMENT)
