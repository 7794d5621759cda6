"""The hands of a parts job's avatar: each hand close-up's fit (`worker.fitting.hands`, on
the body's own phenotype, so at the body's scale) written into the body.

Geometry: the hand region's rest-pose offsets replace the body's there, over a seam: the
region's indicator smoothed over the mesh graph (`SEAM_ROUNDS` rounds of neighbour
averaging), so the blend weight ramps across the wrist instead of cutting. Pose: the body
fit leaves the fingers at rest, so every body frame takes the fingers of the hand video's
best-fitted frame (lowest landmark reprojection): each finger bone keeps its pose relative
to the wrist from anny posed with those fingers.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import torch

from worker.body import model as body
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


def best_frame(fit: HandFit) -> int:
    """The hand fit's frame with the lowest landmark reprojection."""
    return int(np.argmin(fit.reprojection_px))


def finger_poses(avatar: Avatar, fit: HandFit, frame: int) -> np.ndarray:
    """(T, B, 4, 4) the avatar's bone poses with the finger bones of `fit` posed as in its
    frame `frame`, relative to each body frame's wrist."""
    m = body.model()
    labels = list(avatar.bone_labels)
    P = torch.tensor(fit.pose_parameters(frame))[None]
    with torch.no_grad():
        posed = m(pose_parameters=P, phenotype_kwargs=torch.tensor(
            avatar.phenotype, dtype=torch.float32)[None])["bone_poses"][0].double().numpy()
    wrist = labels.index(f"wrist.{fit.side}")
    rel = np.linalg.inv(posed[wrist]) @ posed  # every bone relative to the wrist
    out = avatar.bone_poses.copy()
    for name in fit.bone_labels:
        b = labels.index(name)
        out[:, b] = avatar.bone_poses[:, wrist] @ rel[b]
    return out


def fuse_hand(avatar: Avatar, fit: HandFit) -> tuple[Avatar, np.ndarray]:
    """`avatar` with the fitted hand's offsets blended in and its fingers posed; returns
    (it, the (V,) blend weight)."""
    from dataclasses import replace

    n = len(avatar.rest_vertices)
    w = seam_weight(avatar.faces, n, fit.vertex_ids)
    hand = np.zeros((n, 3), np.float32)
    hand[fit.vertex_ids] = fit.offsets
    offsets = ((1.0 - w[:, None]) * avatar.offsets + w[:, None] * hand).astype(np.float32)
    frame_offsets = None
    if avatar.frame_offsets is not None:
        frame_offsets = (avatar.frame_offsets * (1.0 - w)[None, :, None]).astype(np.float32)
    return replace(avatar, offsets=offsets, frame_offsets=frame_offsets,
                   bone_poses=finger_poses(avatar, fit, best_frame(fit))), w
