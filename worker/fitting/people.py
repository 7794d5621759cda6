"""Several fitted people in one camera's world (seed 003): a shared ground plane and the
depth order it implies
(`worker.perception.instances`).

One camera cannot tell a small near person from a large far one; each person's own fit
settles its size from anny's phenotype and its distance from that. People standing on one
floor tie those distances together: `ground_people` fits a plane to everyone's soles and
slides each person along the camera ray through their root (which keeps their image
where it is) until their soles lie on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from worker.body.avatar import Avatar

MAX_SLIDE = 0.25  # a person's distance changes by at most this share
MAX_TILT_DEG = 30.0  # a fitted floor tilted further from anny's up is not trusted


@dataclass(frozen=True)
class Ground:
    """normal: (3,) unit, the floor's up in anny's world; height: the floor's offset
    (normal . x = height, metres); slide: (P,) each person's distance factor;
    sole_gap_mm_before / after: (P,) each person's median sole distance from the floor."""

    normal: np.ndarray
    height: float
    slide: np.ndarray
    sole_gap_mm_before: np.ndarray
    sole_gap_mm_after: np.ndarray


def soles(av: Avatar) -> np.ndarray:
    """(T, 3) metres: the lowest vertex (anny Z) of the naked body in each frame."""
    v = av.posed(refined=False, with_offsets=False)
    return v[np.arange(len(v)), v[..., 2].argmin(1)]


def _plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane through points (N, 3): (unit normal with +Z, offset); anny's
    up when the points are too few or too flat to say, or tilted beyond MAX_TILT_DEG."""
    up = np.array([0.0, 0.0, 1.0])
    c = points.mean(0)
    if len(points) >= 3:
        _, sv, vt = np.linalg.svd(points - c)
        n = vt[2] * np.sign(vt[2][2] or 1.0)
        if sv[1] > 0.1 * np.sqrt(len(points)) and np.degrees(np.arccos(min(1.0, n[2]))) \
                <= MAX_TILT_DEG:
            return n, float(n @ c)
    return up, float(up @ c)


def ground_people(avatars: list[Avatar], iters: int = 3) -> tuple[list[Avatar], Ground]:
    """The avatars moved along their camera rays (the camera is at the world origin) so
    that everyone's soles lie on one floor; each person's factor is one for the whole clip,
    within 1 -/+ `MAX_SLIDE`. One person: the floor is fitted, nobody moves."""
    sole = [soles(a) for a in avatars]
    root = [a.bone_poses[:, 0, :3, 3] for a in avatars]
    slide = np.ones(len(avatars))
    for _ in range(iters):
        pts = np.concatenate([f + (s - 1) * r for f, r, s in zip(sole, root, slide,
                                                                  strict=True)])
        n, h = _plane(pts)
        if len(avatars) < 2:
            break
        for k, (f, r) in enumerate(zip(sole, root, strict=True)):
            nr = r @ n
            ds = -((f @ n - h) * nr).sum() / max(float((nr**2).sum()), 1e-9)
            slide[k] = np.clip(1 + ds, 1 - MAX_SLIDE, 1 + MAX_SLIDE)
    n, h = _plane(np.concatenate([f + (s - 1) * r for f, r, s in zip(sole, root, slide,
                                                                     strict=True)]))
    before = np.array([np.median(f @ n - h) * 1000 for f in sole])
    after = np.array([np.median((f + (s - 1) * r) @ n - h) * 1000
                      for f, r, s in zip(sole, root, slide, strict=True)])
    moved = [a.with_root_shifts((s - 1) * r) if s != 1 else a
             for a, r, s in zip(avatars, root, slide, strict=True)]
    return moved, Ground(n, h, slide, before, after)
