"""Fusion stage (seed 004's part-aware fusion, geometry): the head's face blended into the
body's offsets over a smooth seam, the face's expressions attached
(`worker.fusion.geometry`); each hand's offsets blended in over the wrist, the body frames
keeping their own fingers (`worker.fusion.hands`). With a head video alone the
result is the head part, moved through the head video.

Returns the state with ``avatar`` (and ``head_avatar``, the same shape moved through the
head video, what the face texture is baked from; each hand's ``seam`` weight); adds
``metrics["fusion"]``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from worker.context import JobContext
from worker.fitting.head import head_avatar, rest_body
from worker.fusion.geometry import fuse_head, head_only, seam_width_mm
from worker.fusion.hands import fuse_hand
from worker.stages.parts.state import PartsState
from worker.stages.state import need


def run(ctx: JobContext, state: PartsState) -> PartsState:
    body = state.body.avatar if state.body is not None else None
    fit = state.head
    info: dict = {"parts": [p for p, on in (("body", body is not None),
                                            ("head", fit is not None)) if on]
                  + [f"hand {s}" for s in sorted(state.hands)]}
    if fit is not None:
        frames = need(state.head_frames, "head frames")
        fps = float(frames.fps)
        base = body if body is not None else rest_body(fit.camera)
        avatar = fuse_head(base, fit, fps)
        info |= {
            "phenotype": avatar.phenotype.round(3).tolist(),
            "scale": "one (the body's skeleton and size; a close-up cannot tell size from "
                     "distance)",
            "face_vertices": int((fit.coverage > 0.5).sum()),
            "seam_vertices": int(((fit.coverage > 0.02) & (fit.coverage < 0.98)).sum()),
            "seam_width_mm": round(seam_width_mm(fit, base.rest_vertices), 2),
            "expressions": len(avatar.expressions.names),
            "expression_frames": avatar.expressions.num_frames,
        }
        if body is not None:
            c = fit.coverage > 0.5
            info["face_offset_change_mm_mean"] = float(
                np.linalg.norm(avatar.offsets[c] - body.offsets[c], axis=1).mean() * 1000)
    else:
        avatar = need(body, "fitted body")
    hands = {}
    for side, hand in sorted(state.hands.items()):
        hfit = need(hand.get("fit"), f"{side} hand fit")
        avatar, w = fuse_hand(avatar, hfit)
        hands[side] = hand | {"seam": w}
        info.setdefault("hands", {})[side] = {
            "hand_vertices": int((w > 0.5).sum()),
            "seam_vertices": int(((w > 0.02) & (w < 0.98)).sum())}
    moved = kept = None
    if fit is not None:
        moved = head_avatar(avatar, fit, frames.indices[fit.used], fps)
        if body is None:  # a head alone: the head, moving as the video shows it
            avatar, kept = head_only(moved)
            moved = avatar
            info["head_only_vertices"] = int(len(kept))
    ctx.metrics["fusion"] = info
    ctx.progress(1.0)
    return replace(state, avatar=avatar, head_avatar=moved, kept=kept,
                   hands=hands or state.hands)
