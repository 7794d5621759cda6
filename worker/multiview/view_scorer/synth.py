"""Synthetic multi-view detections with ground truth, for training and scoring the view
scorer: anny bodies in random poses (`worker.body.model`, bones rotated within `worker.body.prior`'s
limits), their 23 keypoints projected into 3-8 random cameras around them, corrupted the
way MediaPipe fails: pixel noise, whole-body and leg-only left/right swaps (confidently
reported), occluded joints guessed far off with a middling confidence, and outliers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import roma
import torch

from worker.body import keypoints, prior
from worker.body import model as body
from worker.multiview.view_scorer.features import MIRROR
from worker.render.camera import look_at_camera

GOOD = 0.5  # a detection within this share of the inlier radius counts as right
LEGS = np.array([13, 14, 15, 16, 17, 18, 19, 20, 21, 22])


@dataclass
class Case:
    """One frame seen by C cameras: cams; xy (C, 1, 23, 2) px; conf (C, 1, 23); truth
    (1, 23, 3) metres; good (C, 1, 23) bool, detections within GOOD * tau px of the truth;
    tau: inlier radius px."""

    cams: list
    xy: np.ndarray
    conf: np.ndarray
    truth: np.ndarray
    good: np.ndarray
    tau: float


def random_keypoints(n: int, rng: np.random.Generator, batch: int = 64) -> np.ndarray:
    """(n, 23, 3) metres: anny keypoints of random phenotypes and poses, pelvis near 0."""
    m = body.model()
    reg = body.keypoint_regressor()
    idx = [m.bone_labels.index(b) for b in body.FIT_BONES[1:]]
    lim, _ = prior.bone_rules(list(body.FIT_BONES[1:]))
    out = []
    with torch.no_grad():
        for s in range(0, n, batch):
            b = min(batch, n - s)
            rv = rng.normal(0, 0.35, (b, len(idx), 3)) * lim[None, :, None]
            P = torch.eye(4).repeat(b, len(m.bone_labels), 1, 1)
            P[:, idx, :3, :3] = roma.rotvec_to_rotmat(torch.tensor(rv, dtype=torch.float32))
            yaw = rng.uniform(-np.pi, np.pi, b)
            root = np.stack([rng.normal(0, 0.1, b), rng.normal(0, 0.1, b), yaw], 1)
            P[:, 0, :3, :3] = roma.rotvec_to_rotmat(torch.tensor(root, dtype=torch.float32))
            pheno = torch.tensor(rng.uniform(0.15, 0.85, (b, 6)), dtype=torch.float32)
            o = m(pose_parameters=P, phenotype_kwargs=pheno)
            out.append(reg(o).numpy())
    return np.concatenate(out).astype(np.float64)


def make_case(kp: np.ndarray, rng: np.random.Generator) -> Case:
    """One corrupted multi-view observation of keypoints kp (23, 3)."""
    C = int(rng.integers(3, 9))
    portrait = rng.random() < 0.5
    W, H = (720, 1280) if portrait else (1280, 720)
    centre = kp[[11, 12]].mean(0)
    cams = []
    a0 = rng.uniform(0, 2 * np.pi)
    for c in range(C):
        a = a0 + 2 * np.pi * c / C + rng.normal(0, 0.3)
        r = rng.uniform(2.5, 5.0)
        eye = centre + np.array([r * np.cos(a), r * np.sin(a), rng.uniform(-0.3, 1.5)])
        target = centre + rng.normal(0, 0.2, 3)
        cams.append(look_at_camera(eye, target, W, H, rng.uniform(40, 65)))
    tau = 0.02 * max(W, H)
    true_xy = np.stack([c.project(kp)[0] for c in cams])  # (C, 23, 2)
    xy = true_xy + rng.normal(0, 1, true_xy.shape) * rng.uniform(1, 5, (C, 1, 1))
    conf = rng.uniform(0.7, 1.0, (C, 23))
    for c in range(C):
        u = rng.random()
        if u < 0.08:
            xy[c] = xy[c, MIRROR]
        elif u < 0.13:
            xy[c, LEGS] = xy[c, MIRROR[LEGS]]
    occ = rng.random((C, 23)) < 0.15
    xy[occ] += rng.normal(0, 40, (occ.sum(), 2))
    conf[occ] = rng.uniform(0.1, 0.9, occ.sum())
    out = rng.random((C, 23)) < 0.03
    xy[out] = rng.uniform([0, 0], [W, H], (out.sum(), 2))
    conf[out] = rng.uniform(0.3, 1.0, out.sum())
    conf = conf * keypoints.WEIGHTS[None]
    good = np.linalg.norm(xy - true_xy, axis=-1) < GOOD * tau
    return Case(cams, xy[:, None], conf[:, None], kp[None], good[:, None], tau)
