"""CMU motion on anny's bones: per frame, the local rotations (anny's 'local-ref' deltas,
rotation vectors) of the fitted bones `worker.body.model.FIT_BONES[1:]` and the root's
world rotation, such that each anny segment points where its CMU bone points.

Each mapped anny bone (`SEGMENTS`) takes its CMU bone's world rotation times the smallest
rotation turning anny's rest segment onto the CMU rest bone (both in anny's world); the
bones in between (anny splits a thigh, an upper arm, the spine and neck in several) keep
their parent's rotation, as do bones CMU does not move (the pelvis, shoulder01).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from worker.body import model as body
from worker.body.motion_prior import asfamc

# ASF world (Y up, left +X, facing +Z) -> anny world (Z up, left +X, facing -Y)
ASF_TO_ANNY = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], np.float64)

# anny bone -> (CMU bone, anny bone whose head ends the segment; None: the bone's own axis)
SEGMENTS: dict[str, tuple[str, str | None]] = {
    "upperleg01.L": ("lfemur", "lowerleg01.L"), "lowerleg01.L": ("ltibia", "foot.L"),
    "foot.L": ("lfoot", None),
    "upperleg01.R": ("rfemur", "lowerleg01.R"), "lowerleg01.R": ("rtibia", "foot.R"),
    "foot.R": ("rfoot", None),
    "spine05": ("lowerback", "spine03"), "spine03": ("upperback", "spine01"),
    "spine01": ("thorax", "neck01"),
    "neck01": ("lowerneck", "neck03"), "neck03": ("upperneck", "head"), "head": ("head", None),
    "clavicle.L": ("lclavicle", "upperarm01.L"), "upperarm01.L": ("lhumerus", "lowerarm01.L"),
    "lowerarm01.L": ("lradius", "wrist.L"), "wrist.L": ("lhand", None),
    "clavicle.R": ("rclavicle", "upperarm01.R"), "upperarm01.R": ("rhumerus", "lowerarm01.R"),
    "lowerarm01.R": ("rradius", "wrist.R"), "wrist.R": ("rhand", None),
}


@dataclass(frozen=True)
class Retargeted:
    """rotvecs: (F, N, 3) local rotations of FIT_BONES[1:] (radians); root: (F, 3) the
    root's world rotation vector (anny world); fps of the frames kept."""

    rotvecs: np.ndarray
    root: np.ndarray
    fps: float


@functools.lru_cache(maxsize=1)
def _rest() -> tuple[list[str], list[int], np.ndarray]:
    m = body.model()
    with torch.no_grad():
        rest = m(pose_parameters=torch.eye(4).repeat(1, len(m.bone_labels), 1, 1))
    return list(m.bone_labels), list(m.bone_parents), rest["rest_bone_poses"][0].double().numpy()


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking unit a onto unit b."""
    v = np.cross(a, b)
    s, c = np.linalg.norm(v), float(a @ b)
    if s < 1e-9:
        return np.eye(3)
    return Rotation.from_rotvec(v / s * np.arctan2(s, c)).as_matrix()


def retarget(sk: asfamc.Skeleton, motion: dict[str, np.ndarray], step: int = 1,
             fps: float = 120.0) -> Retargeted:
    """Every `step`-th frame of an AMC motion on anny's fitted bones."""
    labels, parents, rest = _rest()
    G_cmu = asfamc.world_rotations(sk, {k: v[::step] for k, v in motion.items()})
    C = ASF_TO_ANNY
    n = len(G_cmu["root"])
    G: dict[int, np.ndarray] = {0: C @ G_cmu["root"] @ C.T}
    fit = [labels.index(b) for b in body.FIT_BONES[1:]]
    for i in sorted(fit, key=lambda i: _depth(parents, i)):
        name = labels[i]
        p = parents[i]
        if name in SEGMENTS:
            cmu, end = SEGMENTS[name]
            d_anny = rest[labels.index(end), :3, 3] - rest[i, :3, 3] if end else rest[i, :3, 1]
            d_anny = d_anny / np.linalg.norm(d_anny)
            A = _align(d_anny, C @ sk.bones[cmu].direction)
            G[i] = C @ G_cmu[cmu] @ C.T @ A
        else:
            G[i] = G[p]
    # 'local-ref': a bone's world rotation from rest is its parent's times its delta
    D = np.stack([np.swapaxes(G[parents[i]], -1, -2) @ G[i] for i in fit], 1)
    rv = Rotation.from_matrix(D.reshape(-1, 3, 3)).as_rotvec().reshape(n, len(fit), 3)
    root = Rotation.from_matrix(G[0]).as_rotvec()
    return Retargeted(rv.astype(np.float32), root.astype(np.float32), fps / step)


def _depth(parents: list[int], i: int) -> int:
    d = 0
    while parents[i] >= 0:
        i, d = parents[i], d + 1
    return d


def motions(root: Path) -> list[tuple[str, Path, Path]]:
    """(motion name, its ASF, its AMC) for every AMC under root (subjects/NN/NN_MM.amc)."""
    out = []
    for amc in sorted(Path(root).glob("subjects/*/*.amc")):
        out.append((amc.stem, amc.parent / f"{amc.parent.name}.asf", amc))
    return out
