"""``body.json``: what the fit found (phenotype, skeleton, per-frame bone poses, camera),
JSON-ready, with its units and conventions stated inside."""

from __future__ import annotations

import numpy as np

from worker.body.avatar import Avatar
from worker.body.model import ANNY_TO_GLTF

PHENOTYPE_LABELS = ("gender", "age", "muscle", "weight", "height", "proportions")


def body_record(avatar: Avatar, decimals: int = 6) -> dict:
    """body.json: what the fit found, JSON-ready (units and conventions stated inside)."""

    def r(a: np.ndarray) -> list:
        return np.round(np.asarray(a, np.float64), decimals).tolist()

    return {
        "units": {"length": "metres", "angles": "rotation matrices", "time": "seconds",
                  "camera_K": "pixels", "frames": "indices"},
        "axes": "anny world: Z up, the body faces -Y at rest, its left is +X. glTF files use "
                "Y up: p_gltf = gltf_from_anny @ p_anny",
        "gltf_from_anny": ANNY_TO_GLTF.tolist(),
        "phenotype": dict(zip(PHENOTYPE_LABELS, r(avatar.phenotype), strict=True)),
        "bones": {"labels": list(avatar.bone_labels),
                  "parents": [int(p) for p in avatar.bone_parents]},
        "rest_bone_poses": {
            "doc": "(B, 4, 4) world transforms of each bone at rest (head at [:3, 3])",
            "value": r(avatar.rest_bone_poses)},
        "bone_poses": {
            "doc": "(T, B, 4, 4) world transforms of each bone in each used frame; the "
                   "skinning transform of a bone is bone_poses[t, b] @ inv(rest_bone_poses[b])"
                   "; the root's translation is bone_poses[t, 0, :3, 3]",
            "value": r(avatar.bone_poses)},
        "camera": avatar.camera.to_dict("video") | {
            "convention": "OpenCV pinhole: x_cam = R @ x_world + t (metres); x right, y down, "
                          "z forward; pixel = K @ x_cam / z, pixel centres at integers; no "
                          "distortion; size of the sampled frames"},
        "fps": float(avatar.fps),
        "frame_indices": {"doc": "each used frame's index in the source video",
                          "value": [int(i) for i in avatar.frame_indices]},
        "sample_indices": {"doc": "each used frame's index among the sampled frames",
                           "value": [int(i) for i in avatar.sample_indices]},
        "frames": avatar.num_frames,
    }
