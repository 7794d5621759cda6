"""Wrinkle stage (seed 000, Sec. 3.3.4; off unless the job's ``wrinkles`` option is on):
the avatar moves to the finer mesh (`worker.wrinkles.subdivide`) and its vertices move
along their normals so that its rendered normals match those the normal estimator
(`worker.normals`) reads off a few frames spread over the clip
(`worker.wrinkles.solve.from_frames`). Everything after it (texture, export) uses the
finer mesh.

Returns the state with that avatar; adds ``metrics["wrinkles"]`` (frames used, vertices,
the normal term before and after, the displacements, each part's seconds).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from worker.context import JobContext
from worker.stages.monocular.state import MonocularState
from worker.stages.state import need
from worker.wrinkles.solve import ITERATIONS, from_frames


def run(ctx: JobContext, state: MonocularState) -> MonocularState:
    av = need(state.avatar, "fitted body")
    frames = need(state.frames, "frames")
    per = need(state.perception, "perception")
    t0 = time.perf_counter()
    fw = from_frames(av, frames.images, per.masks, per.found, progress=ctx.progress,
                     iterations=ITERATIONS)
    res = fw.result
    mm = np.abs(res.h) * 1000
    ctx.metrics["wrinkles"] = {
        "frames_used": [int(t) for t in fw.used],
        "iterations": ITERATIONS,
        "vertices": int(len(res.avatar.rest_vertices)),
        "vertices_before": int(len(av.rest_vertices)),
        "normal_term_before": round(res.energy_start, 5),
        "normal_term_after": round(res.energy_end, 5),
        "seen_share": round(float(res.seen.mean()), 4),
        "displacement_mm_mean": round(float(mm.mean()), 3),
        "displacement_mm_max": round(float(mm.max()), 3),
        "estimate_s": round(fw.estimate_s, 3),
        "subdivide_s": round(fw.subdivide_s, 3),
        "solve_s": round(res.wall_s, 3),
        "wall_s": round(time.perf_counter() - t0, 3),
    }
    return replace(state, avatar=res.avatar)
