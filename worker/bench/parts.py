"""The part close-ups case through the parts pipeline, and the monocular job on the same
body video, scored against the truth next to seed 004's Table 1 (TotalSelfScan on
SynTotalHuman: head P2S 0.59 cm, hands 0.55 cm, whole body 1.84 cm).

Each run's avatar is scored in the body video's frames, as the monocular case is: posed,
seen by its own camera, aligned to the true clothed surface by height scaling and
translation ICP (`metrics.align_height_translation`, on the whole body); then the mean
point-to-surface distance of its vertices to the true surface over the whole body
(``p2s_mm``), over the head part's vertices (head and neck bones, ``head_p2s_mm``) and the
hands' (``hands_p2s_mm``). A body fit's pose and size errors move the whole head, so the
head's own shape is also scored with the head aligned on its own (translation ICP of the
head part's vertices after the body's alignment, ``head_local_p2s_mm``), in the body
video's frames and, for the parts run, in the head video's held-out frames
(``head_video_p2s_mm``: the avatar moved through the head video, as the face texture is
baked; started at the true head's centre, `head_video_p2s`), and the hands in their own
videos the way `worker.bench.hands` scores a hand fit (each fitted frame rigidly aligned on
the true hand, ``hands_video_p2s_mm``, mean of the two hands). The parts run also gives the
head fit's FaceMesh landmark reprojection on its held-out head frames, scaled to a
720-pixel-high frame (``landmark_px_720p``).

Against seed 004's protocol (section 4.1, Table 1): its P2S is the point-to-surface distance
(cm) between the reconstructed surface and the true one of four Mixamo characters, per part
(head, hands) and whole; the paper says neither how a part is cut out nor how a
reconstruction is aligned before scoring, and its parts are cut from one full-body model in
the body's space. The closest of ours is ``head_p2s_mm`` (the head part of the whole fused
avatar, the whole body aligned); ``head_local_p2s_mm`` and ``head_video_p2s_mm`` take out
the body fit's placement of the head and score the head's shape. Ours are means over mesh
vertices (anny's face is densely meshed, so the face weighs more than the scalp), from the
avatar to the truth.
"""

from __future__ import annotations

import shutil
import tempfile
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from api_schemas.jobs import MonocularOptions, PartsOptions
from doppel.settings import Settings
from worker.bench import metrics as M
from worker.bench.scores import GroundTruth, spread
from worker.body.avatar import Avatar
from worker.body.parts import PART_INDEX, vertex_parts
from worker.context import JobContext
from worker.pipeline import run_pipeline
from worker.stages.state import need

SEED_004 = {"case": "part_closeups", "method": "seed 004 Table 1 (TotalSelfScan)",
            "head_p2s_mm": 5.9, "hands_p2s_mm": 5.5, "p2s_mm": 18.4, "head_chamfer_mm": 8.2,
            "hands_chamfer_mm": 5.2, "chamfer_mm": 18.9}
SURFACE_FRAMES = 4  # body frames scored per run


ICP_STEPS = 100  # at most this many translation-only ICP steps of a head alignment
ICP_TOL_M = 1e-5  # ... stopping when a step moves the points less than this (metres)


def translation_icp(points: np.ndarray, surface: M.Surface, steps: int = ICP_STEPS,
                    tol: float = ICP_TOL_M) -> np.ndarray:
    """points (N, 3) moved by the translation that brings them closest to `surface`
    (point-to-point ICP, translation only, run until a step moves less than `tol` metres
    or for `steps` steps). Each step moves the points by the mean of their offsets to the
    closest surface points, which shrinks a far offset only by a fraction: on the bench's
    body frames, 10 steps left the head part 30-70 mm from where ICP settles
    (head-local P2S 6.34 mm after 10 steps, 4.54 after 50, 4.22 run until it settles)."""
    p = np.asarray(points, np.float64).copy()
    for _ in range(steps):
        q = surface.closest(p)[0]
        step = (q - p).mean(0)
        p += step
        if np.linalg.norm(step) < tol:
            break
    return p


def head_video_p2s(avatar: Avatar, truth: GroundTruth, frames: Sequence[int],
                   head: np.ndarray) -> float:
    """Mean P2S (mm) of the head part's vertices (`head`, (V,) bool) of an avatar moved
    through the head video (its camera, its frames) against that clip's truth, each frame
    aligned by translation alone (the sizes are the body's): the head's centre put on the
    true naked head's (same topology, same vertices), then translation ICP. The head video's
    focal length is assumed, so the fit can place the head tens of centimetres off in
    depth; ICP from there can settle on the hair or the shoulders (on the bench's head clip
    it scored a better-posed head 11.5 mm against 3.9 from the centre)."""
    out = []
    for t in frames:
        i = int(avatar.frame_indices[t])
        gv, gf = truth.mesh(i)
        surf = M.Surface(gv, gf)
        pv = avatar.camera.to_camera(avatar.posed(int(t)))[head]
        pv = pv + (truth.mesh(i, naked=True)[0][head].mean(0) - pv.mean(0))
        out.append(surf.closest(translation_icp(pv, surf))[1].mean() * M.MM)
    return float(np.mean(out))


def part_scores(avatar: Avatar, truth: GroundTruth, frames: Sequence[int]) -> dict:
    """Mean P2S (mm) of the whole body, the head part and the hands over the avatar frames
    `frames`, each frame aligned as `worker.bench.scores.surface_scores` aligns it."""
    lab = vertex_parts(avatar.skin_indices, avatar.skin_weights, avatar.bone_labels)
    head = lab == PART_INDEX["head"]
    hands = (lab == PART_INDEX["hand.L"]) | (lab == PART_INDEX["hand.R"])
    whole, h, hl, hd = [], [], [], []
    for t in frames:
        gv, gf = truth.mesh(int(avatar.frame_indices[t]))
        pv = avatar.camera.to_camera(avatar.posed(int(t)))
        pa = M.align_height_translation(pv, gv, gf, up=truth.up).apply(pv)
        surf = M.Surface(gv, gf)
        d = surf.closest(pa)[1] * M.MM
        whole.append(d.mean())
        h.append(d[head].mean())
        hd.append(d[hands].mean())
        hl.append(surf.closest(translation_icp(pa[head], surf))[1].mean() * M.MM)
    return {"p2s_mm": float(np.mean(whole)), "head_p2s_mm": float(np.mean(h)),
            "head_local_p2s_mm": float(np.mean(hl)),
            "hands_p2s_mm": float(np.mean(hd)), "frames_scored": len(whole)}


def _run(label: str, options: Any, inputs: list[Path], settings: Settings, out: Path
         ) -> tuple[JobContext, Any]:
    from worker.bench.suite import BenchReporter

    wd = Path(tempfile.mkdtemp(prefix="doppel-bench-"))
    ctx = JobContext(job_id=label.replace("/", "-"), options=options, inputs=inputs,
                     workdir=wd, settings=settings, reporter=BenchReporter(out, label))
    try:
        return ctx, run_pipeline(ctx)
    finally:
        shutil.rmtree(wd, ignore_errors=True)


def run_parts_case(case_dir: Path, info: dict, out: Path, settings: Settings,
                   texture_size: int = 512) -> list[dict[str, Any]]:
    """The parts job (the body video with the head and hand close-ups) and the monocular
    job on the body video, scored; plus seed 004's row. Returns the rows (mm, s)."""
    name = info.get("case", case_dir.name)
    clips = {c["name"]: c for c in info["clips"]}
    truth = GroundTruth.load(case_dir, clips["body"])
    body = case_dir / clips["body"]["inputs"][0]
    head = case_dir / clips["head"]["inputs"][0]
    hands = [case_dir / clips[f"hand_{s}"]["inputs"][0] for s in "LR"
             if f"hand_{s}" in clips]
    frames = int(clips["body"]["frames"])
    rows: list[dict[str, Any]] = []
    parts = PartsOptions(max_frames=frames, head_max_frames=int(clips["head"]["frames"]),
                         hand_max_frames=frames, texture_size=texture_size)
    runs = (
        ("parts", "parts: body + head + hands", parts, [body, head, *hands]),
        # the same body fit as the parts job's (the kinds' default solvers differ)
        ("monocular", "monocular (body video)", MonocularOptions(
            max_frames=frames, texture_size=texture_size, solver=parts.solver), [body]),
    )
    for slug, method, opts, inputs in runs:
        t0 = time.perf_counter()
        try:
            ctx, state = _run(f"{name}/{slug}", opts, inputs, settings, out / slug)
        except Exception:  # noqa: BLE001 - a failed run is a row of the table
            rows.append({"case": name, "method": f"{method}: failed", "kind": opts.kind,
                         "error": traceback.format_exc().strip().splitlines()[-1]})
            continue
        row = {"case": name, "method": method, "kind": opts.kind,
               "runtime_s": round(time.perf_counter() - t0, 2)}
        rows.append(row | run_scores(ctx, state, case_dir, clips, truth))
    rows.append(dict(SEED_004, kind="reference"))
    return rows


def run_scores(ctx: JobContext, state: Any, case_dir: Path, clips: dict[str, dict],
               truth: GroundTruth) -> dict[str, Any]:
    """The scores of one finished run (parts or monocular) of the case: `part_scores` on
    the body video, and for a parts run the head video's and hand videos' own scores, the
    held-out landmark reprojection, stage times, peak memory and warnings."""
    av = need(state.avatar, "avatar")
    row = part_scores(av, truth, spread(av.num_frames, SURFACE_FRAMES))
    hf = ctx.metrics.get("head_fit")
    if hf and getattr(state, "head_avatar", None) is not None:
        moved, fit = state.head_avatar, state.head
        lab = vertex_parts(moved.skin_indices, moved.skin_weights, moved.bone_labels)
        held = np.flatnonzero(~fit.key)
        row["head_video_p2s_mm"] = head_video_p2s(
            moved, GroundTruth.load(case_dir, clips["head"]), held[:SURFACE_FRAMES],
            lab == PART_INDEX["head"])
    fits = {side: h["fit"] for side, h in getattr(state, "hands", {}).items()
            if h.get("fit") is not None}
    if fits:
        from worker.bench.hands import hand_surface_scores

        per = []
        for side, fit in fits.items():
            truth_h = GroundTruth.load(case_dir, clips[f"hand_{side[0].upper()}"])
            idx = state.hands[side]["frames"].indices[fit.frames]
            per.append(hand_surface_scores(fit, [truth_h.mesh(int(i), naked=True)[0]
                                                 for i in idx])["hands_p2s_mm"])
        row["hands_video_p2s_mm"] = float(np.mean(per))
    if hf:
        row["landmark_px_720p"] = hf["landmark_error_px_held_out_at_720p"]
        row["landmark_px"] = hf["landmark_error_px_held_out"]
        row["head_frame_height_px"] = hf["frame_height_px"]
    row["stages_s"] = {k: s["wall_s"] for k, s in ctx.metrics["stages"].items()}
    row["peak_rss_mb"] = max(s["peak_rss_mb"] for s in ctx.metrics["stages"].values())
    row["warnings"] = list(ctx.warnings)
    return row
