"""Consensus shape (seed 000 Sec. 3.3.2): one clothed offset field D in the rest pose,
shared by all frames, so that the posed body plus D matches the silhouettes of K key
frames. The other frames are held out: their IoU says how well the shape generalises.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from worker.body.avatar import Avatar
from worker.clothing import offsets
from worker.clothing.rectifier import solve as rectifier
from worker.fitting import silhouette
from worker.parallel import map_frames
from worker.render.raster import vertex_normals

MAX_KEY_FRAMES = 16  # frames whose silhouettes shape D; the rest are held out
ROUNDS = 6  # correspondence-and-solve rounds
POLISH_AFTER = (1, 3)  # rounds after which every frame's translation is refit
MAX_MATCH_SHARE = 0.15  # longest correspondence, as a share of the longer image side
WEIGHTS = offsets.OffsetWeights(data=1e4, laplacian=5.0, symmetry=0.5, step=0.02, l2=0.002)
POLISH_MAX_SHIFT_M = 0.1  # largest root shift one polish may make, metres per axis


def split_frames(n: int, k: int = MAX_KEY_FRAMES) -> tuple[np.ndarray, np.ndarray]:
    """(key frames used for the shape, held-out frames), evenly spread; at least one frame
    is held out when there are two or more."""
    if n == 1:
        return np.array([0]), np.array([], int)
    k = min(k, max(1, n // 2))
    keys = np.unique(np.linspace(0, n - 1, k).round().astype(int))
    held = np.setdiff1d(np.arange(n), keys)
    return keys, held


def ious(av: Avatar, masks: np.ndarray, frames: np.ndarray, refined: bool,
         workers: int = 1) -> list[float]:
    """IoU of the avatar's mesh in each of `frames` (avatar frame indices) with its mask.
    masks: (N, H, W) per sampled frame (indexed through ``av.sample_indices``); workers:
    processes scoring frames side by side (`worker.parallel.map_frames`)."""
    def one(t: int) -> float:
        v = av.posed(int(t), refined=refined)
        return silhouette.mesh_iou(v, av.faces, av.camera, masks[av.sample_indices[t]],
                                   closed=True)

    return map_frames(one, [int(t) for t in frames], workers)


def consensus(av: Avatar, masks: np.ndarray, keys: np.ndarray,
              progress: Callable[[float], None] | None = None, rounds: int = ROUNDS,
              polish_after: tuple[int, ...] = POLISH_AFTER,
              weights: offsets.OffsetWeights = WEIGHTS, sil_side: int | None = None,
              workers: int = 1) -> Avatar:
    """The avatar with its consensus offsets D ((V, 3) metres, rest pose) fitted to the
    silhouettes of its key frames `keys`. After the rounds in `polish_after`, every
    frame's root translation is refit to its own silhouette with the clothed shape so far
    (`polish_translation`), so the returned avatar's bone poses differ too; `av` itself is
    not changed. masks: (N, H, W) per sampled frame; sil_side: silhouettes matched at most
    this many pixels on the longer side (`offsets.working_scale`; None: full size);
    workers: processes matching and polishing frames side by side
    (`worker.parallel.map_frames`; the same answers)."""
    normals = vertex_normals(av.rest_vertices, av.faces).astype(np.float64)
    reg = offsets.regions(av.rest_vertices, av.faces)
    lap = offsets.laplacian(av.faces, len(av.rest_vertices))
    mirror = offsets.mirror_map(av.rest_vertices)
    d = np.zeros(len(av.rest_vertices))
    max_px = MAX_MATCH_SHARE * max(av.camera.width, av.camera.height)
    scale = offsets.working_scale(av.camera, sil_side)
    for r in range(rounds):
        def look(t: int, av: Avatar = av, d: np.ndarray = d) -> offsets.Observation:
            return offsets.observe(av, t, av.rest_vertices, d, normals,
                                   masks[av.sample_indices[t]], max_px, scale=scale)

        obs = map_frames(look, [int(t) for t in keys], workers)
        d = offsets.solve(obs, d, reg.free, lap, mirror, av, weights)
        if r in polish_after:
            rest = av.rest_vertices + d[:, None] * normals

            def polish(t: int, av: Avatar = av, rest: np.ndarray = rest) -> np.ndarray:
                return polish_translation(av, t, rest, masks[av.sample_indices[t]], max_px,
                                          scale)

            av = av.with_root_shifts(np.stack(map_frames(polish, range(av.num_frames),
                                                         workers)))
        if progress:
            progress((r + 1) / rounds)
    return replace(av, offsets=(d[:, None] * normals).astype(np.float32))


@dataclass
class LearnedInfo:
    """What the learned consensus did: iterations run, mean update per iteration (mm)."""

    iterations: int
    step_mm: list[float]


def learned_consensus(av: Avatar, masks: np.ndarray, keys: np.ndarray,
                      progress: Callable[[float], None] | None = None,
                      iterations: int = rectifier.CONSENSUS_ITERATIONS
                      ) -> tuple[Avatar, LearnedInfo]:
    """The avatar with consensus offsets D ((V, 3) metres, rest pose) from the gradient
    rectification network (seed 000 Sec. 3.3.2, `worker.clothing.rectifier`): at most
    `iterations` (at most `rectifier.ITERATIONS`) steps X <- X + F(X, dE/dX) over the key
    frames' silhouettes. After the
    first step the key frames' root translations are refit to their silhouettes with the
    clothed shape (`polish_translation`) and the other frames' shifts interpolated in time
    between them (the held-out frames' masks stay unused). `av` is not changed."""
    reg = offsets.regions(av.rest_vertices, av.faces)
    net = rectifier.network("consensus")
    rest = av.rest_vertices.astype(np.float64)
    max_px = MAX_MATCH_SHARE * max(av.camera.width, av.camera.height)
    first = rectifier.rectify(av, rest, masks, keys, net, 1, reg.free)
    x = rest + first.offsets
    shifts = np.stack([polish_translation(av, int(t), x, masks[av.sample_indices[t]], max_px)
                       for t in keys])
    frames = np.arange(av.num_frames)
    av = av.with_root_shifts(np.stack([np.interp(frames, keys, shifts[:, i])
                                       for i in range(3)], 1))
    if progress:
        progress(1 / iterations)
    steps = list(first.step_mm)
    if iterations > 1:
        rest_r = rectifier.rectify(av, x, masks, keys, net, iterations - 1, reg.free,
                                   progress=(lambda f: progress((1 + f * (iterations - 1))
                                                                / iterations))
                                   if progress else None)
        x = x + rest_r.offsets
        steps += rest_r.step_mm
    out = replace(av, offsets=(x - rest).astype(np.float32))
    return out, LearnedInfo(len(steps), [round(v, 2) for v in steps])


def polish_translation(av: Avatar, t: int, rest: np.ndarray, mask: np.ndarray,
                       max_px: float, scale: float = 1.0) -> np.ndarray:
    """The root shift (3,) metres, anny world, that makes frame t of the clothed rest mesh
    `rest` (V, 3) match the frame's silhouette `mask` (H, W): Algorithm 1 correspondences
    (at most `max_px` long), Gauss-Newton on a 3D shift, clipped to
    `POLISH_MAX_SHIFT_M`. Zero when fewer than 20 vertices found a match. scale: the
    silhouettes matched at this share of the frame's size (`offsets.observe`)."""
    zero = np.zeros(len(rest))
    obs = offsets.observe(av, t, rest, zero, np.zeros_like(rest), mask, max_px, scale=scale)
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
    return np.clip(shift, -POLISH_MAX_SHIFT_M, POLISH_MAX_SHIFT_M)
