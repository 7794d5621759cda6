"""How far round the person a set of views goes, from the fitted body's root yaw.

For photos taken around a standing person the camera is fixed in the fit and the body
turns instead; the root's heading in each photo (its rotation about the up axis, anny's
Z) says from where that photo saw the person. The coverage is the share of the circle the
headings span: 360 degrees less the widest gap between neighbouring headings.
"""

from __future__ import annotations

import numpy as np

from worker.body.avatar import Avatar


def root_yaw_deg(avatar: Avatar) -> np.ndarray:
    """(T,) degrees in [0, 360): each frame's root heading about anny's up axis (Z),
    relative to the rest pose."""
    root = int(np.flatnonzero(np.asarray(avatar.bone_parents) < 0)[0])
    rest = np.asarray(avatar.rest_bone_poses, np.float64)[root, :3, :3]
    R = np.asarray(avatar.bone_poses, np.float64)[:, root, :3, :3] @ rest.T
    return np.degrees(np.arctan2(R[:, 1, 0], R[:, 0, 0])) % 360.0


def coverage_deg(yaw_deg: np.ndarray) -> float:
    """Degrees of the circle that headings `yaw_deg` (N,) span: 360 less the widest gap
    between neighbours (0 for one heading)."""
    a = np.sort(np.asarray(yaw_deg, np.float64) % 360.0)
    if len(a) < 2:
        return 0.0
    gaps = np.diff(np.concatenate([a, a[:1] + 360.0]))
    return float(360.0 - gaps.max())
