"""Clothed shape stage: the clothed surface from the photo. The classical method (the
default) grows the consensus offsets D (`worker.clothing.consensus`) with the photo as
the one key frame: a front-silhouette offset field, mirrored left to right by its
symmetry term; depth the photo does not show stays the body's.

Returns the state with the clothed ``avatar``; adds ``metrics["clothed_shape"]``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from worker.clothing.consensus import consensus, ious
from worker.context import JobContext
from worker.stages.image.state import ImageState
from worker.stages.state import need


def run(ctx: JobContext, state: ImageState) -> ImageState:
    naked = need(state.avatar, "fitted body")
    masks = need(state.perception, "perception").masks
    keys = np.array([0])
    before = ious(naked, masks, keys, refined=False)[0]
    av = consensus(naked, masks, keys, progress=lambda f: ctx.progress(0.95 * f))
    after = ious(av, masks, keys, refined=False)[0]
    mag = np.linalg.norm(av.offsets, axis=1)
    ctx.metrics["clothed_shape"] = {
        "method": state.options.method,
        "iou_naked": float(before),
        "iou": float(after),
        "offset_mm_mean": float(mag.mean() * 1000),
        "offset_mm_max": float(mag.max() * 1000),
        "note": "one view: the offsets follow the front silhouette; the depth of the "
                "clothing is not seen and is the body's",
    }
    ctx.progress(1.0)
    return replace(state, avatar=av)
