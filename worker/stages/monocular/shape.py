"""Consensus shape stage: the clothed offsets D from the key frames' silhouettes
(`worker.clothing.consensus`); the other frames are held out and scored.

The job's ``clothing_solver`` option picks the learned solver (the gradient rectification
network, `worker.clothing.rectifier`) or the classical one (`consensus.consensus`).
Returns the state with the clothed ``avatar`` and ``frame_ious``; adds
``metrics["consensus_shape"]`` (with the solver and how many iterations it ran).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from worker.clothing.consensus import ROUNDS, consensus, ious, learned_consensus, split_frames
from worker.context import JobContext
from worker.parallel import stage_workers
from worker.stages.monocular.state import MonocularState
from worker.stages.state import need


def clothing_solver(state: MonocularState) -> str:
    """The job's clothing solver, "learned" or "classical" (jobs whose options have no
    such choice get the classical one)."""
    return getattr(state.options, "clothing_solver", "classical")


def outline_side(state: MonocularState) -> int | None:
    """The job's ``outline_side`` option (None, full size, for kinds without it)."""
    return getattr(state.options, "outline_side", None)


def run(ctx: JobContext, state: MonocularState) -> MonocularState:
    naked = need(state.avatar, "fitted body")
    masks = need(state.perception, "perception").masks
    keys, held = split_frames(naked.num_frames)
    workers = stage_workers(ctx.settings)
    before_keys = ious(naked, masks, keys, refined=False, workers=workers)
    solver = clothing_solver(state)
    if solver == "learned":
        av, info = learned_consensus(naked, masks, keys, progress=lambda f: ctx.progress(0.9 * f))
        iterations, steps = info.iterations, info.step_mm
    else:
        av = consensus(naked, masks, keys, progress=lambda f: ctx.progress(0.9 * f),
                       sil_side=outline_side(state), workers=workers)
        iterations, steps = ROUNDS, None
    scored = ious(av, masks, np.concatenate([keys, held]), refined=False, workers=workers)
    used_iou, held_iou = scored[:len(keys)], scored[len(keys):]
    ctx.progress(1.0)
    mag = np.linalg.norm(av.offsets, axis=1)
    per_frame = np.zeros(av.num_frames)
    per_frame[keys], per_frame[held] = used_iou, held_iou
    ctx.metrics["consensus_shape"] = {
        "solver": solver,
        "iterations": iterations,
        "outline_side": outline_side(state) if solver == "classical" else None,
        "step_mm_per_iteration": steps,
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
