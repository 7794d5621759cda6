"""Triangulating a skeleton from 2D detections in several calibrated views.

- `dlt`: weighted direct linear transform per joint (exact for perfect 2D);
- `ransac`: per joint, the view subset whose triangulation the most views agree with
  (reprojection within a threshold), re-triangulated from those inliers: one wrong view
  (a left/right swap, an occluded joint MediaPipe guessed) does not pull the point;
- `loo_residuals`: each view's reprojection residual against the triangulation from the
  *other* views, the consistency feature the learned view scorer
  (`worker.multiview.view_scorer`) uses.

Shapes: C views, J joints. Pixels are undistorted (pinhole `Camera`), metres in the world.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np

from worker.render.camera import Camera


def projections(cams: Sequence[Camera]) -> np.ndarray:
    """(C, 3, 4) projection matrices K [R | t]."""
    return np.stack([c.K @ np.concatenate([c.R, c.t[:, None]], 1) for c in cams])


def dlt(P: np.ndarray, xy: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted DLT. P: (C, 3, 4); xy: (..., C, 2) pixels; w: (..., C) weights >= 0.

    Returns (..., 3) metres; NaN where fewer than two views have weight > 0. Each view's
    two rows are normalised (so the weight is the view's say, not its distance)."""
    xy = np.asarray(xy, np.float64)
    w = np.asarray(w, np.float64)
    batch = xy.shape[:-2]
    C = P.shape[0]
    x = xy.reshape(-1, C, 2)
    ww = w.reshape(-1, C)
    rows = np.concatenate([x[..., 0:1, None] * P[None, :, 2:3] - P[None, :, 0:1],
                           x[..., 1:2, None] * P[None, :, 2:3] - P[None, :, 1:2]], 2)
    rows = rows / np.maximum(np.linalg.norm(rows, axis=-1, keepdims=True), 1e-12)
    A = (rows * ww[..., None, None]).reshape(len(x), 2 * C, 4)  # (N, 2C, 4)
    # the right singular vector of A's least singular value is the eigenvector of A^T A's
    # least eigenvalue: the same point (1e-8 m apart) at half the cost of the SVD
    _, v = np.linalg.eigh(np.einsum("nki,nkj->nij", A, A))
    X = v[:, :, 0]
    out = X[:, :3] / np.where(np.abs(X[:, 3:]) < 1e-12, np.nan, X[:, 3:])
    out[(ww > 0).sum(-1) < 2] = np.nan
    return out.reshape(*batch, 3)


def reproject(cams: Sequence[Camera], X: np.ndarray) -> np.ndarray:
    """World points (..., 3) -> pixels in every view (C, ..., 2)."""
    return np.stack([c.project(X)[0] for c in cams])


def residuals(cams: Sequence[Camera], X: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Reprojection error (px) of points X (T, J, 3) against detections xy (C, T, J, 2):
    (C, T, J); NaN where X is NaN."""
    return np.linalg.norm(reproject(cams, X) - xy, axis=-1)


def ransac(cams: Sequence[Camera], xy: np.ndarray, conf: np.ndarray, thresh_px: float,
           min_conf: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Robust triangulation of every joint.

    xy: (C, T, J, 2) pixels; conf: (C, T, J) 0..1; thresh_px: inlier reprojection radius.
    For each joint every pair of confident views is triangulated (all pairs: C is small);
    the pair with most inliers (ties: the least summed inlier residual) wins and its
    inliers are re-triangulated by confidence-weighted DLT. Returns (X (T, J, 3) metres,
    NaN where no pair exists; inliers (C, T, J) bool)."""
    P = projections(cams)
    C, T, J = conf.shape
    ok = conf > min_conf
    xyt = np.moveaxis(xy, 0, 2)  # (T, J, C, 2)
    conft = np.moveaxis(np.where(ok, conf, 0.0), 0, 2)  # (T, J, C)
    best_n = np.full((T, J), -1.0)
    best_in = np.zeros((T, J, C), bool)
    for a, b in itertools.combinations(range(C), 2):
        w = np.zeros_like(conft)
        w[..., a] = conft[..., a]
        w[..., b] = conft[..., b]
        X = dlt(P, xyt, w)  # (T, J, 3)
        r = np.moveaxis(residuals(cams, X, xy), 0, 2)  # (T, J, C)
        inl = (r < thresh_px) & (conft > 0)
        front = np.stack([c.project(X)[1] > 0 for c in cams], -1)
        inl &= front
        score = inl.sum(-1) - 1e-3 * np.where(inl, r, 0).sum(-1) / thresh_px
        score = np.where(np.isnan(X).any(-1), -1.0, score)
        better = score > best_n
        best_n = np.where(better, score, best_n)
        best_in = np.where(better[..., None], inl, best_in)
    use = best_in & (best_in.sum(-1, keepdims=True) >= 2)
    X = dlt(P, xyt, np.where(use, np.maximum(conft, 1e-3), 0.0))
    return X, np.moveaxis(use, 2, 0)


def loo_residuals(cams: Sequence[Camera], xy: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Each view's residual (px) against the DLT of the other views with weights w.

    xy: (C, T, J, 2); w: (C, T, J). Returns (C, T, J), NaN where the others are < 2."""
    P = projections(cams)
    xyt = np.moveaxis(xy, 0, 2)
    wt = np.moveaxis(w, 0, 2)
    out = np.full(w.shape, np.nan)
    for c in range(len(cams)):
        wc = wt.copy()
        wc[..., c] = 0.0
        X = dlt(P, xyt, wc)
        out[c] = np.linalg.norm(cams[c].project(X)[0] - xy[c], axis=-1)
    return out
