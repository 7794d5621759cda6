"""Frame refinement (seed 000 Sec. 3.3.3): a small, smooth per-frame offset on top of the
consensus shape D, so that each frame's mesh follows its own silhouette (a swinging coat,
a bent sleeve). Stronger smoothness and an L2 pull keep the unseen side where D put it.
"""

from __future__ import annotations

import numpy as np

from worker.body.avatar import Avatar
from worker.clothing import offsets
from worker.context import JobContext
from worker.render.raster import vertex_normals
from worker.stages.shape import ious

ROUNDS = 2
WEIGHTS = {"data": 1e4, "laplacian": 60.0, "symmetry": 0.0, "step": 0.05, "l2": 0.05}
BOUNDS = (-0.03, 0.05)  # metres around D


def refine(av: Avatar, masks: np.ndarray, progress=None) -> np.ndarray:
    """Per-frame offsets (T, V, 3) metres, rest pose, on top of D."""
    base = av.clothed_rest
    normals = vertex_normals(base, av.faces).astype(np.float64)
    reg = offsets.regions(av.rest_vertices, av.faces)
    lap = offsets.laplacian(av.faces, len(base))
    max_px = 0.05 * max(av.camera.width, av.camera.height)
    out = np.zeros((av.num_frames, len(base), 3), np.float32)
    for t in range(av.num_frames):
        d = np.zeros(len(base))
        for _ in range(ROUNDS):
            obs = offsets.observe(av, t, base, d, normals, masks[av.sample_indices[t]], max_px)
            d = offsets.solve([obs], d, reg.free, lap, None, av, WEIGHTS, iters=20,
                              bounds=BOUNDS)
        out[t] = d[:, None] * normals
        if progress:
            progress((t + 1) / av.num_frames)
    return out


def run(ctx: JobContext) -> None:
    av: Avatar = ctx.data["avatar"]
    masks = ctx.data["perception"].masks
    frames = np.arange(av.num_frames)
    before = ctx.data.get("iou_unrefined")  # the consensus shape's own, when it ran
    if before is None or len(before) != av.num_frames:
        before = ious(av, masks, frames, refined=False)
    av.frame_offsets = refine(av, masks, progress=lambda f: ctx.progress(0.95 * f))
    after = ious(av, masks, frames, refined=True)
    mag = np.linalg.norm(av.frame_offsets, axis=2)
    ctx.metrics["frame_refinement"] = {
        "iou_before": float(np.mean(before)),
        "iou_after": float(np.mean(after)),
        "iou_per_frame": [round(x, 4) for x in after],
        "offset_mm_mean": float(mag.mean() * 1000),
        "offset_mm_max": float(mag.max() * 1000),
    }
