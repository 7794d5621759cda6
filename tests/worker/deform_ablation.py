"""Measure the deformation on the synthetic clothed body (`tests.helpers.scenes`), views 0-3 fit and
view 4 held out: the fitted body, the semantic fit (part masks), the plain-silhouette fit
(the paper's Fig. 5 baseline) and the paper's final lambda_r, both from the exact pose and
from a perturbed fit (arms and a leg 6-12 degrees off, a thinner phenotype). Not a test (a
minute and a half on two cores); run it with

    OMP_NUM_THREADS=1 python -m tests.worker.deform_ablation
"""

from __future__ import annotations

import time

import numpy as np
import torch

from tests.helpers.scenes import scene
from worker.bench.metrics import Surface
from worker.bench.motion import Rig, _rot, walking
from worker.body import parts
from worker.body.model import model
from worker.clothing import deformation as D
from worker.clothing.partmasks import part_masks
from worker.clothing.shape_matching import REFERENCE_LEVELS

FIT, HELD = [0, 1, 2, 3], 4


def perturbed() -> tuple[np.ndarray, np.ndarray]:
    """(posed (V, 3), rest (V, 3)) of a deliberately wrong fit of the scene's frame 0."""
    m = model()
    rig = Rig(m.bone_labels, np.zeros((len(m.bone_labels), 3)))
    poses = walking(rig, 8, cycles=0.5, stride_m=0.25)[1:2]  # the scene's frame 0
    rig.set_rotation(poses, "upperarm01.L", _rot("y", -8.0))
    rig.set_rotation(poses, "upperarm01.R", _rot("x", 10.0))
    rig.set_rotation(poses, "lowerarm01.L", _rot("x", -12.0))
    rig.set_rotation(poses, "upperleg01.R", _rot("x", 6.0))
    ph = torch.tensor([[0.5, 0.5, 0.45, 0.42, 0.5, 0.5]])
    with torch.no_grad():
        out = m(pose_parameters=torch.as_tensor(poses, dtype=torch.float32),
                phenotype_kwargs=ph)
    return (out["vertices"][0].numpy().astype(np.float64),
            out["rest_vertices"][0].numpy().astype(np.float64))


def main() -> None:
    s = scene()
    av = s.avatar
    lab = parts.anny_vertex_parts()
    adj = parts.adjacency(av.bone_labels, av.bone_parents)
    cams = [s.cameras[i] for i in FIT]
    truth = Surface(s.clothed[0], av.faces)
    paper = D.schedule(steps=3)
    print("| start | variant | surface error mm | held-out IoU | held-out boundary px | s |")
    print("|---|---|---|---|---|---|")
    starts = (("exact pose", av.posed(0).astype(np.float64), av.rest_vertices),
              ("perturbed fit", *perturbed()))
    for name, v, rest in starts:
        def row(variant: str, x: np.ndarray, sec: float, name: str = name) -> None:
            iou, be = D.silhouette_scores(x, av.faces, s.cameras[HELD], s.masks[HELD, 0])
            err = truth.closest(x)[1].mean() * 1000
            print(f"| {name} | {variant} | {err:.2f} | {iou:.4f} | {be:.2f} | {sec:.1f} |",
                  flush=True)

        row("fitted body", v, 0.0)
        t0 = time.perf_counter()
        tg = part_masks(v, av.faces, lab, cams, s.masks[FIT, 0])
        tm = time.perf_counter() - t0
        for variant, levels, semantic in (("semantic (stage default)", REFERENCE_LEVELS, True),
                                          ("binary silhouettes", REFERENCE_LEVELS, False),
                                          ("semantic, paper lambda_r 10->0.8", paper, True)):
            r = D.fit(v, rest, av.faces, lab, adj, cams, tg, levels, semantic=semantic)
            row(variant, r.vertices, r.seconds + tm)


if __name__ == "__main__":
    main()
