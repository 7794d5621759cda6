"""The clothing stages alone, classical against learned, on the bench's clothed subjects.

    OMP_NUM_THREADS=1 python -m worker.bench.clothing [--frames 32] [--subjects eli ben]

`doppel bench run` scores whole jobs, where the body fit's own error hides what the
clothing stages do. Here each subject (`worker.bench.subjects.default_subjects`: ana
trousers, ben shorts, cleo dress, dev trousers, eli skirt) turns twice in A-pose in
front of the bench `full` preset's camera (608 x 1080 px), the fitted body is the true
naked body, and the consensus shape and frame refinement run with each solver on the
same silhouettes. Scored as the bench scores surfaces (`scores.surface_distances`: P2S
of the avatar's vertices to the true clothed surface, Chamfer, normal consistency) on 5
evenly spread frames, in the true world (no alignment: the body is the true one), with
the naked body's row for reference and each stage's seconds.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from worker.bench import subjects as S
from worker.bench.scores import spread, surface_distances
from worker.bench.suite import table
from worker.clothing.consensus import consensus, learned_consensus, split_frames
from worker.clothing.rectifier import data as D
from worker.clothing.refinement import learned_refine, refine

SIZE = (608, 1080)


def score(av, sc: D.Scene, frames: np.ndarray) -> tuple[float, float, float]:
    out = []
    for t in frames:
        fr = sc.truth[int(t)]
        out.append(surface_distances(av.posed(int(t)), av.faces, fr.clothed, fr.faces))
    return tuple(float(np.mean([o[i] for o in out])) for i in range(3))


def run_subject(sub: S.Subject, frames: int, solvers: list[str]) -> list[dict]:
    sc = D.scene(sub, np.random.default_rng(0), frames, 0, size=SIZE, turns=2.0)
    av, masks = sc.avatar, sc.masks
    keys, _ = split_frames(av.num_frames)
    at = spread(av.num_frames, 5)
    kinds = "+".join(g.kind for g in sub.garments)
    rows = []
    p2s, cd, nc = score(av, sc, at)
    rows.append({"subject": f"{sub.name} ({kinds})", "solver": "naked body", "p2s_mm": p2s,
                 "chamfer_mm": cd, "normal_consistency": nc})
    for solver in solvers:
        t0 = time.perf_counter()
        if solver == "learned":
            clothed, info = learned_consensus(av, masks, keys)
            iters = info.iterations
        else:
            clothed, iters = consensus(av, masks, keys), "6 rounds"
        t1 = time.perf_counter()
        fit = learned_refine if solver == "learned" else refine
        refined = replace(clothed, frame_offsets=fit(clothed, masks))
        t2 = time.perf_counter()
        for name, a in (("consensus", clothed), ("consensus + refinement", refined)):
            p2s, cd, nc = score(a, sc, at)
            rows.append({"subject": f"{sub.name} ({kinds})", "solver": f"{solver}: {name}",
                         "p2s_mm": p2s, "chamfer_mm": cd, "normal_consistency": nc,
                         "iterations": iters, "consensus_s": t1 - t0,
                         "refinement_s": t2 - t1})
        print(table(["subject", "solver", "P2S mm", "Chamfer mm", "NC", "iterations",
                     "consensus s", "refinement s"],
                    [[r["subject"], r["solver"], r["p2s_mm"], r["chamfer_mm"],
                      r["normal_consistency"], r.get("iterations", ""),
                      r.get("consensus_s", ""), r.get("refinement_s", "")] for r in rows]),
              flush=True)
    return rows


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=32)
    ap.add_argument("--subjects", nargs="*", default=["eli", "ben", "cleo", "dev"])
    ap.add_argument("--solvers", nargs="*", default=["classical", "learned"])
    a = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    rows = []
    for sub in S.default_subjects(0):
        if sub.name in a.subjects:
            rows += run_subject(sub, a.frames, a.solvers)
    print("\n" + table(["subject", "solver", "P2S mm", "Chamfer mm", "NC", "iterations",
                        "consensus s", "refinement s"],
                       [[r["subject"], r["solver"], r["p2s_mm"], r["chamfer_mm"],
                         r["normal_consistency"], r.get("iterations", ""),
                         r.get("consensus_s", ""), r.get("refinement_s", "")] for r in rows]))


if __name__ == "__main__":
    main()
