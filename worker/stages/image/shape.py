"""Clothed shape stage: the clothed surface from the photo. The classical method (the
default) grows the consensus offsets D (`worker.clothing.consensus`) with the photo as
the one key frame: a front-silhouette offset field, mirrored left to right by its
symmetry term; depth the photo does not show stays the body's. The implicit method
(`worker.implicit`) replaces the body's mesh with the learned occupancy's surface, skinned
by the body's weights.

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
    if state.options.method == "implicit":
        return _implicit(ctx, state)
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


def _implicit(ctx: JobContext, state: ImageState) -> ImageState:
    from worker.implicit import net
    from worker.implicit.reconstruct import mask_iou, reconstruct

    naked = need(state.avatar, "fitted body")
    mask = need(state.perception, "perception").masks[0]
    photo = need(state.frames, "frames").images[0]
    weights = ctx.settings.implicit_weights or net.WEIGHTS
    res = reconstruct(net.load(weights), naked, mask, photo, state.options.resolution)
    ctx.progress(0.9)
    av = res.avatar
    ctx.metrics["clothed_shape"] = {
        "method": "implicit",
        "iou_naked": float(mask_iou(naked, mask)),
        "iou": float(mask_iou(av, mask)),
        "grid": list(res.grid),
        "cell_mm": round(res.cell_m * 1000, 2),
        "vertices": int(len(av.rest_vertices)),
        "faces": int(len(av.faces)),
        "dropped_faces": res.components_dropped_faces,
        "volume_m3": round(res.volume_m3, 4),
        "weights": str(weights.name),
        "note": "learned occupancy (pixel-aligned features of the mask, the photo's colours "
                "and the fitted body's normals + the fitted body's semantic voxels), "
                "marching cubes, largest component; anny's skin carried over from the "
                "fitted body",
    }
    ctx.progress(1.0)
    return replace(state, avatar=av)
