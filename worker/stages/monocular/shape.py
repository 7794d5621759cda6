"""Consensus shape stage: the clothed offsets D from the key frames' silhouettes
(`worker.clothing.consensus`); the other frames are held out and scored.

Returns the state with the clothed ``avatar`` and ``frame_ious``; adds
``metrics["consensus_shape"]``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from worker.clothing.consensus import consensus, ious, split_frames
from worker.context import JobContext
from worker.stages.monocular.state import MonocularState
from worker.stages.state import need


def run(ctx: JobContext, state: MonocularState) -> MonocularState:
    naked = need(state.avatar, "fitted body")
    masks = need(state.perception, "perception").masks
    keys, held = split_frames(naked.num_frames)
    before_keys = ious(naked, masks, keys, refined=False)
    av = consensus(naked, masks, keys, progress=lambda f: ctx.progress(0.9 * f))
    used_iou = ious(av, masks, keys, refined=False)
    held_iou = ious(av, masks, held, refined=False)
    ctx.progress(1.0)
    mag = np.linalg.norm(av.offsets, axis=1)
    per_frame = np.zeros(av.num_frames)
    per_frame[keys], per_frame[held] = used_iou, held_iou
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
    return replace(state, avatar=av, frame_ious=per_frame)
