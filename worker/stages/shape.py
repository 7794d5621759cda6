"""Consensus shape (seed 000 Sec. 3.3.2): one clothed offset field D in the rest pose,
shared by all frames, so that the posed body plus D matches the silhouettes of K sampled
frames. The other frames are held out: their IoU says how well the shape generalises.
"""

from __future__ import annotations

import numpy as np

from worker.body.avatar import Avatar
from worker.clothing import offsets
from worker.context import JobContext
from worker.fitting import silhouette
from worker.render.raster import vertex_normals

MAX_KEY_FRAMES = 16
ROUNDS = 6
POLISH_AFTER = (1, 3)  # rounds after which every frame's translation is refit
WEIGHTS = {"data": 1e4, "laplacian": 5.0, "symmetry": 0.5, "step": 0.02, "l2": 0.002}


def split_frames(n: int, k: int = MAX_KEY_FRAMES) -> tuple[np.ndarray, np.ndarray]:
    """(key frames used for the shape, held-out frames), evenly spread; at least one frame
    is held out when there are two or more."""
    if n == 1:
        return np.array([0]), np.array([], int)
    k = min(k, max(1, n // 2))
    keys = np.unique(np.linspace(0, n - 1, k).round().astype(int))
    held = np.setdiff1d(np.arange(n), keys)
    return keys, held


def ious(av: Avatar, masks: np.ndarray, frames: np.ndarray, refined: bool) -> list[float]:
    out = []
    for t in frames:
        v = av.posed(int(t), refined=refined)
        out.append(silhouette.mesh_iou(v, av.faces, av.camera, masks[av.sample_indices[t]]))
    return out


def consensus(av: Avatar, masks: np.ndarray, keys: np.ndarray, progress=None,
              rounds: int = ROUNDS, polish_after: tuple[int, ...] = POLISH_AFTER) -> np.ndarray:
    """The consensus offsets D (V, 3) metres for the avatar's key frames. After the rounds
    in `polish_after`, every frame's root translation is refit to its own silhouette with
    the clothed shape so far (`polish_translation`), which changes ``av.bone_poses``."""
    normals = vertex_normals(av.rest_vertices, av.faces).astype(np.float64)
    reg = offsets.regions(av.rest_vertices, av.faces)
    lap = offsets.laplacian(av.faces, len(av.rest_vertices))
    mirror = offsets.mirror_map(av.rest_vertices)
    d = np.zeros(len(av.rest_vertices))
    max_px = 0.15 * max(av.camera.width, av.camera.height)
    for r in range(rounds):
        obs = [offsets.observe(av, int(t), av.rest_vertices, d, normals,
                               masks[av.sample_indices[t]], max_px) for t in keys]
        d = offsets.solve(obs, d, reg.free, lap, mirror, av, WEIGHTS)
        if r in polish_after:
            rest = av.rest_vertices + d[:, None] * normals
            for t in range(av.num_frames):
                polish_translation(av, t, rest, masks[av.sample_indices[t]], max_px)
        if progress:
            progress((r + 1) / rounds)
    return (d[:, None] * normals).astype(np.float32)


def polish_translation(av: Avatar, t: int, rest: np.ndarray, mask: np.ndarray,
                       max_px: float) -> np.ndarray:
    """Refit frame t's root translation so the clothed mesh `rest` (V, 3) matches the
    frame's silhouette (Algorithm 1 correspondences, Gauss-Newton on a 3D shift).
    Updates ``av.bone_poses[t]`` in place; returns the shift (3,) metres, anny world."""
    zero = np.zeros(len(rest))
    obs = offsets.observe(av, t, rest, zero, np.zeros_like(rest), mask, max_px)
    if len(obs.vertices) < 20:
        return np.zeros(3)
    cam = av.camera
    shift = np.zeros(3)
    for _ in range(3):
        pc = cam.to_camera(obs.base + shift)
        z = pc[:, 2:3]
        f = np.array([cam.K[0, 0], cam.K[1, 1]])
        r = (cam.project(obs.base + shift)[0] - obs.targets).ravel()
        # d uv / d shift (camera frame), then to the world through R
        J = np.zeros((len(pc), 2, 3))
        J[:, 0, 0] = f[0] / z[:, 0]
        J[:, 0, 2] = -f[0] * pc[:, 0] / z[:, 0] ** 2
        J[:, 1, 1] = f[1] / z[:, 0]
        J[:, 1, 2] = -f[1] * pc[:, 1] / z[:, 0] ** 2
        J = (J @ cam.R).reshape(-1, 3)
        step = np.linalg.solve(J.T @ J + 1e-2 * np.eye(3) * len(pc), -J.T @ r)
        shift += step
    shift = np.clip(shift, -0.1, 0.1)
    av.bone_poses[t][:, :3, 3] += shift
    if "pose_parameters" in av.extras:  # local-ref root translation is a world shift
        av.extras["pose_parameters"][t][0, :3, 3] += shift
    return shift


def run(ctx: JobContext) -> None:
    av: Avatar = ctx.data["avatar"]
    masks = ctx.data["perception"].masks
    keys, held = split_frames(av.num_frames)
    before_keys = ious(av, masks, keys, refined=False)
    av.offsets = consensus(av, masks, keys, progress=lambda f: ctx.progress(0.9 * f))
    used_iou = ious(av, masks, keys, refined=False)
    held_iou = ious(av, masks, held, refined=False)
    ctx.progress(1.0)
    mag = np.linalg.norm(av.offsets, axis=1)
    ctx.data["shape_frames"] = (keys, held)
    per_frame = np.zeros(av.num_frames)
    per_frame[keys], per_frame[held] = used_iou, held_iou
    ctx.data["iou_unrefined"] = per_frame  # (T,) the clothed, unrefined mesh per frame
    ctx.metrics["consensus_shape"] = {
        "key_frames": keys.tolist(),
        "held_out_frames": held.tolist(),
        "iou_key_frames_naked": float(np.mean(before_keys)),
        "iou_key_frames": float(np.mean(used_iou)),
        "iou_held_out": float(np.mean(held_iou)) if len(held) else None,
        "iou_held_out_per_frame": [round(x, 4) for x in held_iou],
        "offset_mm_mean": float(mag.mean() * 1000),
        "offset_mm_max": float(mag.max() * 1000),
        "correspondence": "seed 000 Appendix A (farthest misaligned pixel per boundary point)",
    }
