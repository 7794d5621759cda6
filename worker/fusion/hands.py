"""The hands of a parts job's avatar: each hand close-up's fit (`worker.fitting.hands`, on
the body's own phenotype, so at the body's scale) written into the body.

Geometry: the hand region's rest-pose offsets replace the body's there, over a seam: the
region's indicator smoothed over the mesh graph (`SEAM_ROUNDS` rounds of neighbour
averaging), so the blend weight ramps across the wrist instead of cutting. Pose: the body
frames keep the body fit's own fingers. The hand video's finger pose is of another moment,
not of the body video's: put on every body frame (as this module once did, from the hand
video's best-fitted frame) it moved the hands away from what the body video showed and the
bench's whole-body P2S up by 0.05 mm (26.96 -> 27.00).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import scipy.sparse as sp

from worker.body.avatar import Avatar
from worker.fitting.hands import HandFit

SEAM_ROUNDS = 6  # neighbour-averaging rounds of the hand's blend weight (~1.5 cm at the wrist)


def _adjacency(faces: np.ndarray, n: int) -> sp.csr_matrix:
    f = np.asarray(faces, np.int64)
    i = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    j = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    a = sp.csr_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    a.data[:] = 1.0
    return a


def seam_weight(faces: np.ndarray, n: int, region: np.ndarray,
                rounds: int = SEAM_ROUNDS) -> np.ndarray:
    """(n,) float32 in 0..1: the indicator of `region` ((S,) vertex ids) smoothed over the
    mesh graph `rounds` times, then rescaled so the region's core is 1."""
    w = np.zeros(n)
    w[region] = 1.0
    a = _adjacency(faces, n) + sp.identity(n, format="csr")
    deg = np.asarray(a.sum(1)).ravel()
    for _ in range(rounds):
        w = (a @ w) / deg
    w = np.clip(2.0 * w - 0.5, 0.0, 1.0)  # 1 well inside the hand, 0 well outside
    return w.astype(np.float32)


def fuse_hand(avatar: Avatar, fit: HandFit) -> tuple[Avatar, np.ndarray]:
    """`avatar` with the fitted hand's offsets blended in (its poses as they are); returns
    (it, the (V,) blend weight)."""
    n = len(avatar.rest_vertices)
    w = seam_weight(avatar.faces, n, fit.vertex_ids)
    hand = np.zeros((n, 3), np.float32)
    hand[fit.vertex_ids] = fit.offsets
    offsets = ((1.0 - w[:, None]) * avatar.offsets + w[:, None] * hand).astype(np.float32)
    frame_offsets = None
    if avatar.frame_offsets is not None:
        frame_offsets = (avatar.frame_offsets * (1.0 - w)[None, :, None]).astype(np.float32)
    return replace(avatar, offsets=offsets, frame_offsets=frame_offsets), w
