"""Frame refinement stage: per-frame offsets on top of D (`worker.clothing.refinement`)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from worker.body.avatar import Avatar
from worker.clothing.consensus import ious
from worker.clothing.refinement import refine
from worker.context import JobContext


def run(ctx: JobContext) -> None:
    av: Avatar = ctx.data["avatar"]
    masks = ctx.data["perception"].masks
    frames = np.arange(av.num_frames)
    before = ctx.data.get("iou_unrefined")  # the consensus shape's own, when it ran
    if before is None or len(before) != av.num_frames:
        before = ious(av, masks, frames, refined=False)
    av = replace(av, frame_offsets=refine(av, masks, progress=lambda f: ctx.progress(0.95 * f)))
    ctx.data["avatar"] = av
    after = ious(av, masks, frames, refined=True)
    mag = np.linalg.norm(av.frame_offsets, axis=2)
    ctx.metrics["frame_refinement"] = {
        "iou_before": float(np.mean(before)),
        "iou_after": float(np.mean(after)),
        "iou_per_frame": [round(x, 4) for x in after],
        "offset_mm_mean": float(mag.mean() * 1000),
        "offset_mm_max": float(mag.max() * 1000),
    }
