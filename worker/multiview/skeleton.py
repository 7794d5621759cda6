"""The person's skeleton in 3D from the fit views' detections: anny-ordered 2D targets per
view, left/right labels made to agree across views (`unswap`), RANSAC triangulation
re-weighted by the learned view scorer, reprojection errors, and the check that a view's
detection belongs to the triangulated person (not to a bystander its tracker followed).
Shapes: C views, T frames, J = 23 anny keypoints."""

from __future__ import annotations

import itertools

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

# anny keypoint index -> its mirror (the person's left <-> right)
MIRROR = np.arange(23)
for _a, _b in ((1, 2), (3, 4), (5, 6), (7, 8), (9, 10), (11, 12), (13, 14), (15, 16),
               (17, 18), (19, 20), (21, 22)):
    MIRROR[_a], MIRROR[_b] = _b, _a

# the groups whose left and right MediaPipe swaps as one (in a view seen from behind or
# in a crossed pose, all of a group's labels at once): face and arms; hips and legs
SWAP_GROUPS = (np.arange(1, 11), np.arange(11, 23))

SWAP_GAIN = 0.8  # a swap is taken when it lowers the disagreement below this share

MAX_EXHAUSTIVE_VIEWS = 6  # more fit views: one view's swap at a time (greedy)


def view_targets(pers: list, fitted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """anny-ordered 2D keypoints (C, T, 23, 2) px and confidences (C, T, 23) per view."""
    xy, conf = zip(*(keypoints.targets(p.landmarks[fitted]) for p in pers), strict=True)
    conf = np.stack(conf)
    found = np.stack([p.found[fitted] for p in pers])
    return np.stack(xy), np.where(found[..., None], conf, 0.0)


def _disagreement(cams: list[Camera], xy: np.ndarray, conf: np.ndarray, joints: np.ndarray,
                  cap_px: float) -> np.ndarray:
    """(T,) mean reprojection residual (px, each capped at cap_px) of `joints` against their
    DLT from all C views. xy: (C, T, J, 2); conf: (C, T, J)."""
    P = triangulation.projections(cams)
    x, w = xy[:, :, joints], np.where(conf[:, :, joints] > 0.1, conf[:, :, joints], 0.0)
    X = triangulation.dlt(P, np.moveaxis(x, 0, 2), np.moveaxis(w, 0, 2))
    r = np.minimum(np.nan_to_num(triangulation.residuals(cams, X, x), nan=cap_px), cap_px)
    return (r * (w > 0)).sum((0, 2)) / np.maximum((w > 0).sum((0, 2)), 1)


def _flipped(xy: np.ndarray, conf: np.ndarray, group: np.ndarray, flip: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """xy (C, T, J, 2), conf (C, T, J) with `group`'s left and right exchanged where
    flip (C, T) is True."""
    src = np.arange(xy.shape[2])
    src[group] = MIRROR[group]
    f = flip[..., None]
    return (np.where(f[..., None], xy[:, :, src], xy), np.where(f, conf[:, :, src], conf))


def unswap(cams: list[Camera], xy: np.ndarray, conf: np.ndarray, cap_px: float
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Make the views' left/right labels agree: per frame and per `SWAP_GROUPS` group, the
    views whose labels to exchange so that the views' detections meet best in 3D (all
    combinations for up to `MAX_EXHAUSTIVE_VIEWS` views, else one view at a time; fewer
    exchanges win a tie, so the majority's labels stay). MediaPipe swaps a person's sides
    in a view that sees them from behind or in a crossed pose, and a swapped view pulls
    every triangulated joint of the group (Pose2Sim's Demo_SinglePerson, cam04 held out:
    cam02's labels are swapped in 3 of 6 frames, its residual 59 -> 12 px).

    xy: (C, T, 23, 2) px; conf: (C, T, 23); cap_px: a residual's cap. Returns (xy, conf,
    swapped (C, T, G) bool)."""
    C, T = conf.shape[:2]
    swapped = np.zeros((C, T, len(SWAP_GROUPS)), bool)
    if C < 3:  # two views always meet: nothing tells which labels are right
        return xy, conf, swapped
    for g, group in enumerate(SWAP_GROUPS):
        if C <= MAX_EXHAUSTIVE_VIEWS:
            combos = [np.array(f, bool) for f in itertools.product((0, 1), repeat=C)]
        else:
            combos = [np.zeros(C, bool)] + [np.eye(C, dtype=bool)[c] for c in range(C)]
        base = _disagreement(cams, xy, conf, group, cap_px)
        best, best_s = np.zeros((T, C), bool), base.copy()
        for f in combos[1:]:
            x, w = _flipped(xy, conf, group, np.repeat(f[:, None], T, 1))
            s = _disagreement(cams, x, w, group, cap_px) + 1e-3 * cap_px * f.sum()
            take = (s < best_s) & (s < SWAP_GAIN * base)
            best[take], best_s[take] = f, s[take]
        xy, conf = _flipped(xy, conf, group, best.T)
        swapped[..., g] = best.T
    return xy, conf, swapped


def unswap_against(cams: list[Camera], X: np.ndarray, xy: np.ndarray, conf: np.ndarray,
                   cap_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Labels of views the skeleton was not triangulated from (a held-out view) made to
    agree with it: a group's left and right exchanged where the exchange lowers its
    residual against X (T, 23, 3) below `SWAP_GAIN` of what it was. xy: (C, T, 23, 2);
    conf: (C, T, 23). Returns (xy, conf, swapped (C, T, G))."""
    swapped = np.zeros((*conf.shape[:2], len(SWAP_GROUPS)), bool)
    uv = triangulation.reproject(cams, X)  # (C, T, 23, 2)

    def residual(labels: np.ndarray, group: np.ndarray) -> np.ndarray:
        """(C, T) mean capped residual of the detections `labels` against X's `group`."""
        r = np.linalg.norm(uv[:, :, group] - xy[:, :, labels], axis=-1)
        w = conf[:, :, labels] > 0.1
        r = np.minimum(np.nan_to_num(r, nan=cap_px), cap_px)
        return (r * w).sum(-1) / np.maximum(w.sum(-1), 1)

    for g, group in enumerate(SWAP_GROUPS):
        enough = (conf[:, :, group] > 0.1).sum(-1) >= MIN_JOINTS
        flip = enough & (residual(MIRROR[group], group) < SWAP_GAIN * residual(group, group))
        xy, conf = _flipped(xy, conf, group, flip)
        swapped[..., g] = flip
    return xy, conf, swapped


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
