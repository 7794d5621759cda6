"""Frame refinement stage: each frame's own small offsets on top of D, so its mesh follows
its silhouette (`worker.clothing.refinement`).

The job's ``clothing_solver`` option picks one step of the learned frame network
(`refinement.learned_refine`) or the classical fit (`refinement.refine`). Returns the
state with the refined ``avatar``; adds ``metrics["frame_refinement"]`` (with the solver
and its iterations per frame).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from worker.clothing.consensus import ious
from worker.clothing.refinement import ROUNDS, learned_refine, refine
from worker.context import JobContext
from worker.parallel import stage_workers
from worker.stages.monocular.shape import clothing_solver, outline_side
from worker.stages.monocular.state import MonocularState
from worker.stages.state import need


def run(ctx: JobContext, state: MonocularState) -> MonocularState:
    av = need(state.avatar, "fitted body")
    masks = need(state.perception, "perception").masks
    frames = np.arange(av.num_frames)
    workers = stage_workers(ctx.settings)
    before = state.frame_ious  # the consensus shape's own, when it ran
    if before is None or len(before) != av.num_frames:
        before = ious(av, masks, frames, refined=False, workers=workers)
    solver = clothing_solver(state)
    def progress(f: float) -> None:
        ctx.progress(0.95 * f)

    offsets = (learned_refine(av, masks, progress, workers=workers) if solver == "learned"
               else refine(av, masks, progress, sil_side=outline_side(state),
                           workers=workers))
    av = replace(av, frame_offsets=offsets)
    after = ious(av, masks, frames, refined=True, workers=workers)
    mag = np.linalg.norm(av.frame_offsets, axis=2)
    ctx.metrics["frame_refinement"] = {
        "solver": solver,
        "iterations_per_frame": 1 if solver == "learned" else ROUNDS,
        "iou_before": float(np.mean(before)),
        "iou_after": float(np.mean(after)),
        "iou_per_frame": [round(x, 4) for x in after],
        "offset_mm_mean": float(mag.mean() * 1000),
        "offset_mm_max": float(mag.max() * 1000),
    }
    return replace(state, avatar=av)
