"""The anny body model, loaded once per process, and the fixed frames we use with it.

anny is Z-up, metres, front facing -Y, the model's left at +X. Fits and avatars live in
anny's world; `ANNY_TO_CAMERA` maps it into the OpenCV camera frame of a person facing the
camera (x right, y down, z forward) and `ANNY_TO_GLTF` into glTF's Y-up frame.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

# cam = ANNY_TO_CAMERA @ anny: up (+Z) -> -y, back (+Y) -> +z (away from the camera).
ANNY_TO_CAMERA = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], np.float64)
# glTF: (x, y, z) -> (x, z, -y); the body then faces +Z with its left at +X.
ANNY_TO_GLTF = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], np.float64)

# The bones a body fit moves (the rest follow their parents): spine, limbs, neck, head.
FIT_BONES = (
    "root", "pelvis.L", "pelvis.R", "upperleg01.L", "upperleg02.L", "lowerleg01.L",
    "lowerleg02.L", "foot.L", "upperleg01.R", "upperleg02.R", "lowerleg01.R", "lowerleg02.R",
    "foot.R", "spine05", "spine04", "spine03", "spine02", "spine01", "clavicle.L",
    "shoulder01.L", "upperarm01.L", "upperarm02.L", "lowerarm01.L", "lowerarm02.L",
    "wrist.L", "clavicle.R", "shoulder01.R", "upperarm01.R", "upperarm02.R", "lowerarm01.R",
    "lowerarm02.R", "wrist.R", "neck01", "neck02", "neck03", "head",
)


@functools.lru_cache(maxsize=4)
def model(device: str = "cpu"):
    """anny's default rig and topology (13718 vertices), float32, linear blend skinning."""
    import anny

    m = anny.Anny(skinning_method="lbs").to(dtype=torch.float32, device=device)
    return m


@functools.lru_cache(maxsize=1)
def keypoint_regressor():
    """anny's COCO regressor: 17 COCO keypoints + 6 foot points per body, (B, 23, 3)."""
    import anny

    return anny.KeypointsRegressor.coco(model())


def lbs(rest_vertices: np.ndarray, skin_indices: np.ndarray, skin_weights: np.ndarray,
        bone_poses: np.ndarray, rest_bone_poses: np.ndarray) -> np.ndarray:
    """Linear blend skinning of rest-pose points.

    rest_vertices: (V, 3) metres; skin_indices, skin_weights: (V, K); bone_poses: (B, 4, 4)
    or (T, B, 4, 4) world transforms of the bones; rest_bone_poses: (B, 4, 4).
    Returns (V, 3) or (T, V, 3) metres.
    """
    rel = np.asarray(bone_poses, np.float64) @ np.linalg.inv(rest_bone_poses)
    single = rel.ndim == 3
    rel = rel[None] if single else rel
    hom = np.concatenate([rest_vertices, np.ones((len(rest_vertices), 1))], 1)
    out = np.zeros((rel.shape[0], len(rest_vertices), 3))
    for k in range(skin_indices.shape[1]):
        m = rel[:, skin_indices[:, k]]  # (T, V, 4, 4)
        out += skin_weights[None, :, k, None] * np.einsum("tvij,vj->tvi", m[..., :3, :], hom)
    return (out[0] if single else out).astype(np.float32)
