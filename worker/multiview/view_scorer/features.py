"""Per-joint, per-view features for the learned view scorer (seed 002's ScoreGCN idea:
how much each view's detection of each joint should count in the triangulation).

For view c, frame t, joint j (pixels scaled by the RANSAC inlier radius `tau`):
0 confidence; 1 the detection's residual against the triangulation from the *other* views
(leave-one-out), 2 its residual against the RANSAC point, 3 the mean leave-one-out residual
of the joint's skeleton neighbours in the same view, 4 the view's median leave-one-out
residual over all joints of the frame (a whole-view fault: a left/right swap), 5 the
residual against the RANSAC point of the mirrored joint (a swapped limb lands there),
6 RANSAC's inlier flag, 7 the share of the views that saw the joint confidently; then a
one-hot of the joint (23). Residuals are clipped at 10 tau and divided by 10.
"""

from __future__ import annotations

import numpy as np

from worker.multiview import triangulation

# anny keypoint neighbours along the skeleton (face, arms, torso, legs, feet)
LINKS = ((0, 1), (0, 2), (1, 3), (2, 4), (0, 5), (0, 6), (5, 6), (5, 7), (7, 9), (6, 8),
         (8, 10), (5, 11), (6, 12), (11, 12), (11, 13), (13, 15), (12, 14), (14, 16),
         (15, 17), (15, 21), (16, 18), (16, 22), (15, 19), (16, 20))
# left/right pairs of anny's 23 keypoints
MIRROR = np.array([0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15, 18, 17, 20, 19,
                   22, 21])
J = 23
NUM_FEATURES = 8 + J


def _neighbours() -> np.ndarray:
    A = np.zeros((J, J))
    for a, b in LINKS:
        A[a, b] = A[b, a] = 1.0
    return A / np.maximum(A.sum(1, keepdims=True), 1.0)


NEIGHBOURS = _neighbours()


def _scaled(r: np.ndarray, tau: float) -> np.ndarray:
    return np.clip(np.nan_to_num(r / tau, nan=10.0), 0.0, 10.0) / 10.0


def features(cams, xy: np.ndarray, conf: np.ndarray, X: np.ndarray, inliers: np.ndarray,
             tau: float, min_conf: float = 0.1) -> np.ndarray:
    """xy: (C, T, J, 2) px; conf: (C, T, J); X: (T, J, 3) RANSAC points; inliers: (C, T, J)
    bool; tau: inlier radius px. Returns (C, T, J, NUM_FEATURES) float32."""
    C, T, _ = conf.shape
    w = np.where(conf > min_conf, conf, 0.0)
    loo = _scaled(triangulation.loo_residuals(cams, xy, w), tau)
    res = _scaled(triangulation.residuals(cams, X, xy), tau)
    mir = _scaled(triangulation.residuals(cams, X[:, MIRROR], xy), tau)
    nb = loo @ NEIGHBOURS.T
    view = np.repeat(np.median(loo, axis=-1, keepdims=True), J, -1)
    seen = np.repeat((conf > min_conf).mean(0, keepdims=True), C, 0)
    onehot = np.broadcast_to(np.eye(J), (C, T, J, J))
    f = np.concatenate([np.stack([conf, loo, res, nb, view, mir, inliers.astype(float), seen],
                                 -1), onehot], -1)
    return f.astype(np.float32)
