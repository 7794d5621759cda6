"""Training evidence for the learned start: retargeted CMU poses on random anny bodies,
turned to a random heading, seen by a random perspective camera, with MediaPipe's errors:
pixel noise, occluded points (low confidence, far off), limb pairs swapped left/right and
noisy world landmarks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import roma
import torch

from worker.body import keypoints
from worker.body import model as body

# anny keypoint left/right pairs (23-ordering) and the legs' and arms' points
_PAIRS = ((1, 2), (3, 4), (5, 6), (7, 8), (9, 10), (11, 12), (13, 14), (15, 16), (17, 18),
          (19, 20), (21, 22))
MIRROR = np.arange(23)
for _a, _b in _PAIRS:
    MIRROR[_a], MIRROR[_b] = _b, _a
LEGS = np.array([13, 14, 15, 16, 17, 18, 19, 20, 21, 22])
ARMS = np.array([7, 8, 9, 10])


@dataclass(frozen=True)
class Batch:
    """xy (N, 23, 2) px, conf (N, 23), world (N, 23, 3) camera axes (noisy evidence);
    rotvecs (N, 35, 3) and root_cam (N, 3, 3) the truth; kp_cam (N, 23, 3) the true
    keypoints in camera axes (metres)."""

    xy: np.ndarray
    conf: np.ndarray
    world: np.ndarray
    rotvecs: np.ndarray
    root_cam: np.ndarray
    kp_cam: np.ndarray


def pose_keypoints(rotvecs: np.ndarray, root: np.ndarray, phenotype: np.ndarray) -> np.ndarray:
    """anny's 23 keypoints (N, 23, 3) metres, anny world, for poses (N, 35, 3) and root
    rotation vectors (N, 3) of one phenotype (6,), the root at anny's origin."""
    m = body.model()
    idx = [m.bone_labels.index(b) for b in body.FIT_BONES[1:]]
    sub = body.vertex_subset(torch.zeros(0, dtype=torch.int64))
    P = torch.eye(4).repeat(len(rotvecs), len(m.bone_labels), 1, 1)
    P[:, idx, :3, :3] = roma.rotvec_to_rotmat(torch.tensor(rotvecs, dtype=torch.float32))
    P[:, 0, :3, :3] = roma.rotvec_to_rotmat(torch.tensor(root, dtype=torch.float32))
    with torch.no_grad():
        out = body.pose_subset(P, torch.tensor(phenotype, dtype=torch.float32), sub.ids)
        return sub.keypoints(out["vertices"]).numpy()


def make_batch(rotvecs: np.ndarray, roots: np.ndarray, rng: np.random.Generator,
               chunk: int = 256) -> Batch:
    """Evidence for poses (N, 35, 3) with their mocap root rotation vectors (N, 3)."""
    n = len(rotvecs)
    yaw = rng.uniform(-np.pi, np.pi, n)
    Rz = roma.rotvec_to_rotmat(torch.tensor(np.stack([0 * yaw, 0 * yaw, yaw], 1)))
    R_root = (Rz @ roma.rotvec_to_rotmat(torch.tensor(roots, dtype=torch.float64))).numpy()
    root_rv = roma.rotmat_to_rotvec(torch.tensor(R_root)).numpy()
    kp = np.concatenate([pose_keypoints(rotvecs[s:s + chunk], root_rv[s:s + chunk],
                                        rng.uniform(0.1, 0.9, 6))
                         for s in range(0, n, chunk)])
    A = body.ANNY_TO_CAMERA
    kc = kp @ A.T  # camera axes, hips near the origin
    hips = kc[:, [11, 12]].mean(1)
    portrait = rng.random(n) < 0.5
    W = np.where(portrait, 720, 1280)
    H = np.where(portrait, 1280, 720)
    f = 0.5 * np.maximum(W, H) / np.tan(np.radians(rng.uniform(35, 70, n)) / 2)
    z = rng.uniform(2.0, 7.0, n)
    # the hips somewhere in the middle half of the image
    px = rng.uniform(0.3, 0.7, n) * W
    py = rng.uniform(0.35, 0.65, n) * H
    t = np.stack([(px - W / 2) * z / f, (py - H / 2) * z / f, z], 1) - hips
    Xc = kc + t[:, None]
    xy = f[:, None, None] * Xc[..., :2] / Xc[..., 2:3] + np.stack([W / 2, H / 2], 1)[:, None]
    side = np.ptp(xy, axis=1).max(-1)
    xy = xy + rng.normal(0, 1, xy.shape) * (side * rng.uniform(0.005, 0.02, n))[:, None, None]
    world = kc - hips[:, None] + rng.normal(0, 0.03, kc.shape)
    world[..., 2] *= rng.uniform(0.7, 1.3, n)[:, None]  # MediaPipe's depth is the weakest
    conf = rng.uniform(0.6, 1.0, (n, 23))
    occ = rng.random((n, 23)) < 0.12
    xy[occ] += rng.normal(0, 1, (occ.sum(), 2)) * 0.1 * np.repeat(side, 23)[occ.ravel()][:, None]
    world[occ] += rng.normal(0, 0.1, (occ.sum(), 3))
    conf[occ] = rng.uniform(0.02, 0.5, occ.sum())
    u = rng.random(n)
    for sel, part in ((u < 0.07, LEGS), ((u >= 0.07) & (u < 0.11), ARMS)):
        xy[np.ix_(sel, part)] = xy[sel][:, MIRROR[part]]
        world[np.ix_(sel, part)] = world[sel][:, MIRROR[part]]
    conf = conf * keypoints.WEIGHTS[None]
    root_cam = A[None] @ R_root
    return Batch(xy.astype(np.float32), conf.astype(np.float32), world.astype(np.float32),
                 rotvecs.astype(np.float32), root_cam.astype(np.float32), kc.astype(np.float32))
