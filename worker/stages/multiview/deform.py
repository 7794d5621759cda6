"""Deformation stage (seed 002 Sec. 5), on unless ``options.deformation`` is off:
view-consistent part masks, then the semantic embedded-deformation fit, written back into
the avatar so the rig wears it (`worker.clothing.shape_matching`).

Returns the state with the deformed ``avatar`` (D and smoothed per-frame offsets) and
``deformation`` (`Deformed`: the unsmoothed per-frame surfaces and the reference frame's
part masks); adds ``metrics["deformation"]``: silhouette IoU and boundary error (px) of the
fitted body and of the deformed surface on the fit and on the held-out views, nodes and
matches per level, solve seconds, offset sizes. The reference frame's part masks are kept
as work files (``deformation_parts.png`` preview, ``deformation_parts.npz`` label maps).
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from worker.body import parts
from worker.clothing.shape_matching import deform_avatar, measure, preview
from worker.context import JobContext
from worker.stages.multiview.state import MultiviewState
from worker.stages.state import need

# mean |D| above which the fit is more likely misaligned than the person heavily clothed
# (measured: the synthetic test clothes 4.9 mm; the real Pose2Sim capture, whose body fit
# is off by 44 px in keypoints and 0.50 in mask IoU, 29 mm)
WARN_OFFSET_MM = 25.0
MAX_SCORED_FRAMES = 8  # frames the metrics render (evenly spread)


def run(ctx: JobContext, state: MultiviewState) -> MultiviewState:
    views = need(state.views, "views")
    fitted_av = need(state.avatar, "fitted body")
    cameras = views.cameras
    masks = np.asarray(need(state.detections, "detections").masks, bool)
    fit_views = np.asarray(views.fit, bool)
    if not fit_views.any() or not masks[fit_views].any():
        ctx.warn("deformation skipped: no fit view sees the person")
        return state
    T = fitted_av.num_frames
    scored = np.unique(np.linspace(0, T - 1, min(T, MAX_SCORED_FRAMES)).round().astype(int))
    fitted = np.stack([fitted_av.posed(int(t)) for t in scored])
    av, result = deform_avatar(fitted_av, cameras, masks, fit_views, progress=ctx.progress)
    deformed = np.stack([av.posed(int(t)) for t in scored])
    metrics = measure(fitted, deformed, av.faces, cameras, masks[:, scored], fit_views)
    size = np.linalg.norm(av.offsets, axis=1) * 1000
    fo = np.linalg.norm(av.frame_offsets, axis=2) * 1000
    metrics.update({
        "reference_frame": result.reference, "frames": T, "scored_frames": scored.tolist(),
        "levels": result.levels, "nodes_per_level": [lv["nodes"] for lv in result.levels],
        "reference_solve_s": round(result.reference_s, 2),
        "solve_s": round(result.sequence_s, 2),
        "offset_mm": {"mean": round(float(size.mean()), 2), "max": round(float(size.max()), 2)},
        "frame_offset_mm": {"mean": round(float(fo.mean()), 2), "max": round(float(fo.max()), 2)},
    })
    ctx.metrics["deformation"] = metrics
    if size.mean() > WARN_OFFSET_MM:
        ctx.warn(f"the deformation moved the body {size.mean():.0f} mm on average: the body "
                 "fit is probably misaligned with the views")
    png = ctx.workdir / "deformation_parts.png"
    cv2.imwrite(str(png), preview(result.targets)[..., ::-1])
    ctx.save_work("deformation_parts.png", png, "image/png")
    npz = ctx.workdir / "deformation_parts.npz"
    np.savez_compressed(npz, labels=result.targets, parts=np.array(parts.PARTS),
                        views=np.nonzero(fit_views)[0], frame=result.reference)
    ctx.save_work("deformation_parts.npz", npz, "application/octet-stream")
    return replace(state, avatar=av, deformation=result)
