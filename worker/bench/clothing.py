"""The clothing stages alone, classical against learned, on the bench's clothed subjects.

    OMP_NUM_THREADS=1 python -m worker.bench.clothing [--frames 32] [--subjects eli ben]
        [--wrinkles] [--size 608 1080]

`doppel bench run` scores whole jobs, where the body fit's own error hides what the
clothing stages do. Here each subject (`worker.bench.subjects.default_subjects`: ana
trousers, ben shorts, cleo dress, dev trousers, eli skirt) turns twice in A-pose in
front of the bench `full` preset's camera (608 x 1080 px), the fitted body is the true
naked body, and the consensus shape and frame refinement run with each solver on the
same silhouettes. Scored as the bench scores surfaces (`scores.surface_distances`: P2S
of the avatar's vertices to the true clothed surface, Chamfer, normal consistency) on 5
evenly spread frames, in the true world (no alignment: the body is the true one), with
the naked body's row for reference and each stage's seconds.

With ``--wrinkles`` the frames are also rendered in colour as the bench renders them
(`worker.bench.appearance`) and each solver's refined avatar goes through the wrinkle
stage (`worker.wrinkles.solve.from_frames`: the shipped normal estimator on 6 frames,
the finer mesh), and once more driven by the true surface's normals (what the stage
could reach with a perfect estimator). Their rows add the rendered-normal error
(`worker.normals.data.normal_error_deg`: the mean angle between the avatar's and the
true surface's normals over the pixels both cover, on 5 frames the stage did not use),
also for the rows before it and for the estimator itself on those frames.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from worker.bench import appearance as A
from worker.bench import subjects as S
from worker.bench.scores import spread, surface_distances
from worker.bench.suite import table
from worker.clothing.consensus import consensus, learned_consensus, split_frames
from worker.clothing.rectifier import data as D
from worker.clothing.refinement import learned_refine, refine
from worker.normals.data import normal_error_deg, normal_map
from worker.normals.estimate import estimate
from worker.render.raster import rasterize
from worker.texture.bake import pick_views
from worker.wrinkles.solve import DETAIL_SIGMA, FRAMES, from_frames, wrinkles
from worker.wrinkles.subdivide import subdivide

SIZE = (608, 1080)


def score(av, sc: D.Scene, frames: np.ndarray) -> tuple[float, float, float]:
    out = []
    for t in frames:
        fr = sc.truth[int(t)]
        out.append(surface_distances(av.posed(int(t)), av.faces, fr.clothed, fr.faces))
    return tuple(float(np.mean([o[i] for o in out])) for i in range(3))


HEADER = ["subject", "solver", "P2S mm", "Chamfer mm", "NC", "normals deg", "iterations",
          "consensus s", "refinement s", "wrinkles s"]


def colour_frames(sc: D.Scene, seed: int = 0) -> list[np.ndarray]:
    """The scene's frames (H, W, 3) uint8 RGB as the bench renders them: shaded under one
    light over a wall, with sensor noise."""
    cam = sc.avatar.camera
    rng = np.random.default_rng(seed)
    light = A.Lighting((0.4, -1.0, 0.8), 0.35)
    bg = A.background("wall", cam.width, cam.height, int(rng.integers(1 << 30)))
    out = []
    for fr in sc.truth:
        frags = rasterize(fr.clothed, fr.faces, cam)
        col = A.shade(frags, sc.template, fr.clothed, fr.faces, cam, light)
        out.append(A.finish(np.where(frags.mask[..., None], col, bg),
                            int(rng.integers(1 << 30))))
    return out


def normals_error(av, sc: D.Scene, frames: np.ndarray) -> float:
    """Mean rendered-normal angle (degrees) of the avatar against the truth on `frames`."""
    return float(np.mean([normal_error_deg(av.posed(int(t)), av.faces, sc.truth[int(t)].clothed,
                                           sc.truth[int(t)].faces, av.camera)[0]
                          for t in frames]))


def _row(sub: str, solver: str, av, sc: D.Scene, at: np.ndarray, held: np.ndarray | None,
         **extra) -> dict:
    p2s, cd, nc = score(av, sc, at)
    return {"subject": sub, "solver": solver, "p2s_mm": p2s, "chamfer_mm": cd,
            "normal_consistency": nc,
            "normals_deg": None if held is None else normals_error(av, sc, held), **extra}


def _cells(r: dict) -> list:
    return [r["subject"], r["solver"], r["p2s_mm"], r["chamfer_mm"], r["normal_consistency"],
            r.get("normals_deg"), r.get("iterations", ""), r.get("consensus_s", ""),
            r.get("refinement_s", ""), r.get("wrinkles_s", "")]


def run_subject(sub: S.Subject, frames: int, solvers: list[str], with_wrinkles: bool = False,
                size: tuple[int, int] = SIZE) -> list[dict]:
    sc = D.scene(sub, np.random.default_rng(0), frames, 0, size=size, turns=2.0)
    av, masks = sc.avatar, sc.masks
    keys, _ = split_frames(av.num_frames)
    at = spread(av.num_frames, 5)
    kinds = "+".join(g.kind for g in sub.garments)
    name = f"{sub.name} ({kinds})"
    images = colour_frames(sc) if with_wrinkles else None
    held = None
    if with_wrinkles:  # 5 frames the wrinkle stage does not use (it takes spread ones)
        rest = np.setdiff1d(np.arange(av.num_frames), _used_frames(av, masks))
        held = rest[spread(len(rest), 5)]
    rows = [_row(name, "naked body", av, sc, at, held)]
    if with_wrinkles:
        est = []
        for t in held:
            n, v = estimate(images[int(t)], masks[int(t)])
            true, tm = normal_map(sc.truth[int(t)].clothed, sc.truth[int(t)].faces, av.camera)
            both = v & tm
            est.append(np.degrees(np.arccos(np.clip((n[both] * true[both]).sum(1), -1, 1))
                                  ).mean())
        rows.append({"subject": name, "solver": "normal estimator itself", "p2s_mm": None,
                     "chamfer_mm": None, "normal_consistency": None,
                     "normals_deg": float(np.mean(est))})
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
        for label, a in (("consensus", clothed), ("consensus + refinement", refined)):
            rows.append(_row(name, f"{solver}: {label}", a, sc, at, held, iterations=iters,
                             consensus_s=t1 - t0, refinement_s=t2 - t1))
        if with_wrinkles:
            fw = from_frames(refined, images, masks)
            rows.append(_row(name, f"{solver}: + wrinkles", fw.result.avatar, sc, at, held,
                             wrinkles_s=fw.estimate_s + fw.subdivide_s + fw.result.wall_s))
            fd = from_frames(refined, images, masks, detail_sigma=DETAIL_SIGMA)
            rows.append(_row(name, f"{solver}: + wrinkles, estimate's detail only",
                             fd.result.avatar, sc, at, held,
                             wrinkles_s=fd.estimate_s + fd.subdivide_s + fd.result.wall_s))
            fine = subdivide(refined)
            true = [normal_map(sc.truth[int(t)].clothed, sc.truth[int(t)].faces, av.camera)
                    for t in fw.used]
            oracle = wrinkles(fine, fw.used, [n for n, _ in true], [m for _, m in true])
            rows.append(_row(name, f"{solver}: + wrinkles from true normals", oracle.avatar,
                             sc, at, held, wrinkles_s=oracle.wall_s))
        print(table(HEADER, [_cells(r) for r in rows]), flush=True)
    return rows


def _used_frames(av, masks: np.ndarray) -> np.ndarray:
    """The avatar frames the wrinkle stage takes (as `from_frames` picks them)."""
    usable = np.array([bool(np.any(masks[i])) for i in av.sample_indices])
    return pick_views(av.num_frames, FRAMES, usable)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=32)
    ap.add_argument("--subjects", nargs="*", default=["eli", "ben", "cleo", "dev"])
    ap.add_argument("--solvers", nargs="*", default=["classical", "learned"])
    ap.add_argument("--size", type=int, nargs=2, default=list(SIZE), metavar=("W", "H"),
                    help="frame size in pixels (default the bench full preset's)")
    ap.add_argument("--wrinkles", action="store_true",
                    help="also the wrinkle stage after each solver (see the docstring)")
    a = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    rows = []
    for sub in S.default_subjects(0):
        if sub.name in a.subjects:
            rows += run_subject(sub, a.frames, a.solvers, a.wrinkles, tuple(a.size))
    print("\n" + table(HEADER, [_cells(r) for r in rows]))


if __name__ == "__main__":
    main()
