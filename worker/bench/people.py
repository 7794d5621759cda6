"""The two-people case through the multi_person pipeline, scored with seed 003's protocol:
each predicted person matched to a true one by Hungarian assignment on instance-mask IoU,
then per person P2S / Chamfer after that person's own height + translation ICP
(`worker.bench.metrics.align_height_translation`), and the instance masks' IoU against
the true ones, on every frame and on the frames where the two true bodies overlap in the
image, and identity switches along the tracks."""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from doppel.settings import Settings
from worker.bench import metrics as M
from worker.bench.generate import read_ply
from worker.bench.scores import SURFACE_SAMPLES, spread, surface_distances
from worker.context import JobContext
from worker.perception.instances import match_iou
from worker.render.camera import Camera
from worker.render.raster import rasterize
from worker.stages.state import need

SURFACE_FRAMES = 4  # frames per person scored for P2S


def person_mesh(path: Path, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray]:
    """The vertices [lo, hi) of a several-people PLY and the faces among them, reindexed:
    (V, 3) float64 world metres, (F, 3) int64."""
    v, f = read_ply(path)
    keep = np.all((f >= lo) & (f < hi), axis=1)
    return v[lo:hi].astype(np.float64), (f[keep] - lo).astype(np.int64)


def true_instances(gt: Path, frames: np.ndarray, people: int, size: tuple[int, int]
                   ) -> np.ndarray:
    """(Q, N, H, W) uint8: the true instance masks (labels 1..Q in masks/frame_*.png) of the
    source frames `frames`, resized to size (width, height) nearest-neighbour."""
    out = []
    for s in frames:
        lab = cv2.imread(str(gt / "masks" / f"frame_{int(s):04d}.png"), cv2.IMREAD_UNCHANGED)
        if lab.shape[::-1] != tuple(size):
            lab = cv2.resize(lab, tuple(size), interpolation=cv2.INTER_NEAREST)
        out.append(lab)
    lab = np.stack(out)
    return np.stack([(lab == q + 1).astype(np.uint8) for q in range(people)])


def overlap_frames(gt: Path, camera: Camera, frames: np.ndarray,
                   ranges: list[list[int]]) -> np.ndarray:
    """(N,) bool: source frames where the true bodies' full silhouettes (each rendered
    alone) share pixels."""
    out = []
    for s in frames:
        sil = [rasterize(*person_mesh(gt / "meshes" / f"frame_{int(s):04d}.ply", lo, hi),
                         camera).mask for lo, hi in ranges]
        out.append(bool(np.logical_and.reduce(sil).any()) if len(sil) > 1 else False)
    return np.array(out)


def identity_switches(people, truth: np.ndarray) -> int:
    """Identity switches against the truth: along each track (`People.persons`), the frames
    where the true person its mask overlaps most (truth (Q, N, H, W)) changes."""
    switches = 0
    for per in people.persons:
        who = [int(np.argmax([(per.masks[i] & truth[q, i]).sum() for q in range(len(truth))]))
               for i in np.flatnonzero(per.found)]
        switches += sum(a != b for a, b in zip(who[:-1], who[1:], strict=True))
    return switches


def run_alone(case_dir: Path, out: Path, settings: Settings, name: str,
              max_frames: int = 30) -> dict[str, Any]:
    """Each person of the case alone (`generate.two_people_alone`: same motion, camera and
    background) through the monocular job without frame refinement, scored by P2S as
    `score_people` scores them together: ``p2s_mm_alone_person_<q>``."""
    from worker.bench.generate import two_people_alone
    from worker.bench.scores import GroundTruth, surface_scores
    from worker.bench.suite import run_variants

    row: dict[str, Any] = {}
    for q, clip in enumerate(two_people_alone(case_dir)):
        run, = run_variants(case_dir / clip["inputs"][0], out / f"alone_{q}", settings,
                            ["no_refinement"], f"{name}/alone_{q}", shared_prefix=False,
                            base={"max_frames": max_frames, "texture_size": 512})
        if run.state is None:
            row[f"p2s_mm_alone_person_{q}"] = None
            continue
        av = run.state.avatar
        sc = surface_scores(av, GroundTruth.load(case_dir, clip),
                            spread(av.num_frames, SURFACE_FRAMES))
        row[f"p2s_mm_alone_person_{q}"] = sc["p2s_mm"]
    return row


def with_alone(row: dict[str, Any], alone: dict[str, Any]) -> dict[str, Any]:
    """The two-people row with the people's P2S alone and each one's ratio together /
    alone (``p2s_ratio_vs_alone_person_<q>``; issue 13's target: at most 1.3)."""
    row = row | alone
    for key, v in alone.items():
        q = key.rsplit("_", 1)[1]
        together = row.get(f"p2s_mm_person_{q}")
        if v and together is not None:
            row[f"p2s_ratio_vs_alone_person_{q}"] = round(together / v, 3)
    return row


def run_two_people(case_dir: Path, clip: dict, out: Path, settings: Settings, name: str,
                   max_frames: int = 30) -> dict[str, Any]:
    """The case through the real pipeline, scored (see the module docstring)."""
    from api_schemas.jobs import MultiPersonOptions
    from worker.bench.suite import BenchReporter, _failed, peak_rss_mb
    from worker.pipeline import run_pipeline

    opts = MultiPersonOptions(max_frames=max_frames, texture_size=512)
    row: dict[str, Any] = {"case": name, "method": "full", "kind": "multi_person"}
    workdir = Path(tempfile.mkdtemp(prefix="doppel-bench-"))
    ctx = JobContext(job_id=name, options=opts, inputs=[case_dir / clip["inputs"][0]],
                     workdir=workdir, settings=settings,
                     reporter=BenchReporter(out, f"{name}/full"))
    try:
        state = run_pipeline(ctx)
    except Exception:  # noqa: BLE001 - a failed run is a row of the table
        run = _failed(f"{name}/full", out, ctx)
        return row | {"method": "full: failed", "error": run.error}
    row |= score_people(case_dir, clip, ctx, state)
    stages = ctx.metrics.get("stages", {})
    row["runtime_s"] = ctx.metrics.get("total_wall_s")
    row["peak_rss_mb"] = peak_rss_mb(stages)
    row["stages_s"] = {k: v["wall_s"] for k, v in stages.items()}
    row["warnings"] = list(ctx.warnings)
    out.mkdir(parents=True, exist_ok=True)
    (out / "scores.json").write_text(json.dumps(row, indent=1))
    shutil.rmtree(workdir, ignore_errors=True)
    return row


def score_people(case_dir: Path, clip: dict, ctx: JobContext, state) -> dict[str, Any]:
    """Scores of a finished multi_person run (`MultiPersonState`) against the case's truth."""
    gt = case_dir / clip["gt_dir"]
    frames = need(state.frames, "frames")
    avatars = list(need(state.avatars, "avatars"))
    inst = need(state.instances, "instance masks")
    people = need(state.people, "people")
    cams = json.loads((gt / "cameras.json").read_text())["cameras"]
    camera = Camera.from_dict(cams[0])
    ranges = clip["person_vertex_ranges"]
    truth = true_instances(gt, frames.indices, len(ranges), frames.size)
    iou, assign = match_iou(inst.visible, truth)
    scale = frames.size[0] / camera.width
    overlap = overlap_frames(gt, camera.scaled(scale) if scale != 1 else camera,
                             frames.indices, ranges)
    row: dict[str, Any] = {"people_found": len(avatars), "people_true": len(ranges),
                           "overlap_frames": int(overlap.sum())}

    def inst_iou(which: np.ndarray) -> float | None:
        vals = []
        for p, q in enumerate(assign):
            if q < 0:
                continue
            a, b = inst.visible[p][which] > 0, truth[q][which] > 0
            u = (a | b).sum()
            if u:
                vals.append(float((a & b).sum() / u))
        return float(np.mean(vals)) if vals else None

    row["identity_switches"] = identity_switches(people, truth)
    row["instance_iou"] = inst_iou(np.ones(len(overlap), bool))
    row["instance_iou_overlap"] = inst_iou(overlap) if overlap.any() else None
    up = camera.R @ np.array([0.0, 0.0, 1.0])
    p2s, cd = [], []
    for p, q in enumerate(assign):
        if q < 0:
            continue
        av = avatars[p]
        seen = np.flatnonzero(people.persons[p].found[av.sample_indices])
        vals = []
        for t in seen[spread(len(seen), SURFACE_FRAMES)]:
            s = int(av.frame_indices[t])
            gv, gf = person_mesh(gt / "meshes" / f"frame_{s:04d}.ply", *ranges[q])
            gv = camera.to_camera(gv)
            pv = av.camera.to_camera(av.posed(int(t)))
            al = M.align_height_translation(pv, gv, gf, up=up)
            vals.append(surface_distances(al.apply(pv), av.faces, gv, gf, SURFACE_SAMPLES))
        p2s.append(float(np.mean([v[0] for v in vals])))
        cd.append(float(np.mean([v[1] for v in vals])))
        row[f"p2s_mm_person_{q}"] = p2s[-1]
    row["p2s_mm"] = float(np.mean(p2s)) if p2s else None
    row["chamfer_mm"] = float(np.mean(cd)) if cd else None
    row["instance_iou_matrix"] = np.round(iou, 4).tolist()
    ctx.metrics["bench"] = {k: v for k, v in row.items() if k != "warnings"}
    return row
