"""Consensus shape stage: D from the key frames' silhouettes (`worker.clothing.consensus`)."""

from __future__ import annotations

import numpy as np

from worker.body.avatar import Avatar
from worker.clothing.consensus import consensus, ious, split_frames
from worker.context import JobContext


def run(ctx: JobContext) -> None:
    av: Avatar = ctx.data["avatar"]
    masks = ctx.data["perception"].masks
    keys, held = split_frames(av.num_frames)
    before_keys = ious(av, masks, keys, refined=False)
    av = consensus(av, masks, keys, progress=lambda f: ctx.progress(0.9 * f))
    ctx.data["avatar"] = av
    used_iou = ious(av, masks, keys, refined=False)
    held_iou = ious(av, masks, held, refined=False)
    ctx.progress(1.0)
    mag = np.linalg.norm(av.offsets, axis=1)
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
