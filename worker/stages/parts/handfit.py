"""Hand fit stage: each hand close-up fitted on the body's own hand and phenotype (so at
the body's scale): finger rotations, the hand's placement per frame, rest-pose offsets of
the hand region (`worker.fitting.hands.fit_hand`); nothing to do without hand close-ups
(``metrics["parts"]["skipped"]``).

Returns the state with each hand's ``fit``; adds ``metrics["hand_fit"]`` per side.
"""

from __future__ import annotations

import time

import numpy as np

from worker.context import JobContext
from worker.fitting.hands import fit_hand
from worker.fitting.monocular import camera_for
from worker.stages.parts.state import PartsState, share
from worker.stages.state import need


def run(ctx: JobContext, state: PartsState) -> PartsState:
    if not state.hands:
        ctx.metrics.setdefault("parts", {}).setdefault("skipped", []).append("hand fit")
        return state
    body = need(state.body, "body").avatar
    phenotype = need(body, "fitted body").phenotype
    section: dict = {}
    hands = {}
    n = len(state.hands)
    for i, (side, hand) in enumerate(sorted(state.hands.items())):
        frames = hand["frames"]
        t0 = time.perf_counter()
        fit = fit_hand(frames.images, hand["detection"], camera=camera_for(frames, None),
                       phenotype=phenotype, progress=share(ctx, i / n, (i + 1) / n))
        mag = np.linalg.norm(fit.offsets, axis=1) * 1000
        section[side] = {
            "frames_fitted": int(len(fit.frames)),
            "reprojection_px_mean": float(np.mean(fit.reprojection_px)),
            "mask_iou_mean": float(np.mean(fit.mask_iou)),
            "scale": float(fit.scale),
            "offset_mm_mean": float(mag.mean()),
            "offset_mm_max": float(mag.max()),
            "wall_s": round(time.perf_counter() - t0, 3),
        }
        hands[side] = hand | {"fit": fit}
    ctx.metrics["hand_fit"] = section
    ctx.progress(1.0)
    from dataclasses import replace

    return replace(state, hands=hands)
