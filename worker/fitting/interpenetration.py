"""Interpenetration between people (seed 003's term, with a cheap proxy instead of each
person's signed distance field): every body is approximated by capsules along anny's
limbs and torso, built on its 23 regressed keypoints; another person's surface vertices
that lie inside a capsule are pushed out.

A capsule is the set of points within `radius` of the segment between two keypoints (or
between the midpoints of two keypoint pairs). Its radius is measured once on the person's
own rest shape, as a low percentile of the distances of the vertices nearest to it, so the
capsules stay inside the body: a vertex inside one is inside the person.
"""

from __future__ import annotations

import numpy as np
import torch

# each capsule's two ends, each the mean of some of anny's 23 keypoints (COCO order:
# 0 nose, 3/4 ears, 5/6 shoulders, 7/8 elbows, 9/10 wrists, 11/12 hips, 13/14 knees,
# 15/16 ankles)
CAPSULES: tuple[tuple[tuple[int, ...], tuple[int, ...]], ...] = (
    ((5,), (7,)), ((7,), (9,)), ((6,), (8,)), ((8,), (10,)),  # arms
    ((11,), (13,)), ((13,), (15,)), ((12,), (14,)), ((14,), (16,)),  # legs
    ((5, 6), (11, 12)), ((5,), (11,)), ((6,), (12,)),  # torso: middle, left, right
    ((3,), (4,)),  # head, ear to ear
)
RADIUS_PERCENTILE = 30.0  # of the nearest vertices' distances: inside the body
MARGIN_M = 0.02  # depth scale of the penalty, metres


def capsule_ends(keypoints: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Capsule ends (..., C, 3) and (..., C, 3) from keypoints (..., 23, 3)."""
    a = torch.stack([keypoints[..., list(i), :].mean(-2) for i, _ in CAPSULES], -2)
    b = torch.stack([keypoints[..., list(j), :].mean(-2) for _, j in CAPSULES], -2)
    return a, b


def segment_distance(points: torch.Tensor, a: torch.Tensor, b: torch.Tensor
                     ) -> torch.Tensor:
    """Distance (T, N, C) of points (T, N, 3) to the segments a-b (T, C, 3)."""
    ab = b - a  # (T, C, 3)
    ap = points[:, :, None] - a[:, None]  # (T, N, C, 3)
    t = ((ap * ab[:, None]).sum(-1) / (ab * ab).sum(-1).clamp(min=1e-9)[:, None]).clamp(0, 1)
    return (ap - t[..., None] * ab[:, None]).norm(dim=-1)


def capsule_radii(rest_vertices: np.ndarray, rest_keypoints: np.ndarray) -> np.ndarray:
    """(C,) metres: each capsule's radius on a rest shape, vertices (V, 3) and keypoints
    (23, 3) metres: the `RADIUS_PERCENTILE` of the distances of the vertices nearest it."""
    v = torch.as_tensor(rest_vertices, dtype=torch.float32)[None]
    a, b = capsule_ends(torch.as_tensor(rest_keypoints, dtype=torch.float32)[None])
    d = segment_distance(v, a, b)[0]  # (V, C)
    near = d.argmin(1)
    radii = np.zeros(len(CAPSULES))
    for c in range(len(CAPSULES)):
        mine = d[near == c, c].numpy()
        radii[c] = np.percentile(mine, RADIUS_PERCENTILE) if len(mine) else 0.0
    return radii


def penetration(vertices: torch.Tensor, keypoints: torch.Tensor, radii: torch.Tensor
                ) -> torch.Tensor:
    """How deep one person's vertices (T, N, 3) sink into another's capsules (keypoints
    (T, 23, 3), radii (C,) metres): per frame the sum over vertices of the squared depth
    inside the deepest capsule, in `MARGIN_M`; (T,)."""
    a, b = capsule_ends(keypoints)
    depth = (radii[None, None] - segment_distance(vertices, a, b)).clamp(min=0).amax(-1)
    return ((depth / MARGIN_M) ** 2).sum(-1)
