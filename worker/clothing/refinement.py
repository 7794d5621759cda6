"""Frame refinement (seed 000 Sec. 3.3.3): a small, smooth per-frame offset on top of the
consensus shape D, so that each frame's mesh follows its own silhouette (a swinging coat,
a bent sleeve). Stronger smoothness and an L2 pull keep the unseen side where D put it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from worker.body.avatar import Avatar
from worker.clothing import offsets
from worker.parallel import map_frames
from worker.render.raster import vertex_normals

ROUNDS = 2  # correspondence-and-solve rounds per frame
SOLVER_ITERS = 20  # L-BFGS iterations per round
MAX_MATCH_SHARE = 0.05  # longest correspondence, as a share of the longer image side
WEIGHTS = offsets.OffsetWeights(data=1e4, laplacian=60.0, symmetry=0.0, step=0.05, l2=0.05)
BOUNDS = (-0.03, 0.05)  # metres around D


def refine(av: Avatar, masks: np.ndarray, progress: Callable[[float], None] | None = None,
           weights: offsets.OffsetWeights = WEIGHTS, sil_side: int | None = None,
           workers: int = 1) -> np.ndarray:
    """Per-frame offsets (T, V, 3) float32 metres, rest pose, on top of D, each fitted to
    its frame's silhouette. masks: (N, H, W) per sampled frame (``av.sample_indices``);
    sil_side: silhouettes matched at most this many pixels on the longer side
    (`offsets.working_scale`; None: full size); workers: processes fitting frames side
    by side (`worker.parallel.map_frames`; the same answers)."""
    base = av.clothed_rest
    normals = vertex_normals(base, av.faces).astype(np.float64)
    reg = offsets.regions(av.rest_vertices, av.faces)
    lap = offsets.laplacian(av.faces, len(base))
    max_px = MAX_MATCH_SHARE * max(av.camera.width, av.camera.height)
    scale = offsets.working_scale(av.camera, sil_side)

    def one(t: int) -> np.ndarray:
        d = np.zeros(len(base))
        for _ in range(ROUNDS):
            obs = offsets.observe(av, t, base, d, normals, masks[av.sample_indices[t]], max_px,
                                  scale=scale)
            d = offsets.solve([obs], d, reg.free, lap, None, av, weights, iters=SOLVER_ITERS,
                              bounds=BOUNDS)
        return (d[:, None] * normals).astype(np.float32)

    return np.stack(map_frames(one, range(av.num_frames), workers, progress))


MAX_LEARNED_M = 0.05  # largest per-frame update of the learned step, metres


def learned_refine(av: Avatar, masks: np.ndarray,
                   progress: Callable[[float], None] | None = None, workers: int = 1
                   ) -> np.ndarray:
    """Per-frame offsets (T, V, 3) float32 metres, rest pose, on top of D: one step of
    the frame network (seed 000 Sec. 3.3.3, `worker.clothing.rectifier`) per frame, from
    that frame's silhouette gradient alone; each vertex's update at most `MAX_LEARNED_M`.
    masks: (N, H, W) per sampled frame (``av.sample_indices``); workers: as `refine`'s."""
    from worker.clothing.rectifier import solve as rectifier

    net = rectifier.network("frame")
    base = av.clothed_rest.astype(np.float64)
    free = offsets.regions(av.rest_vertices, av.faces).free

    def one(t: int) -> np.ndarray:
        u = rectifier.rectify(av, base, masks, np.array([t]), net, 1, free).offsets
        n = np.linalg.norm(u, axis=1, keepdims=True)
        return (u * np.minimum(1.0, MAX_LEARNED_M / np.maximum(n, 1e-9))).astype(np.float32)

    return np.stack(map_frames(one, range(av.num_frames), workers, progress))
