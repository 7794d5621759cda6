"""`doppel bench run`: every generated case through the real pipeline, scored.

For each case folder (with a case.json, see `worker.bench.generate`) the job kind is
decided; kinds the pipeline does not have yet get a "not supported" row. Monocular cases
run in this process in three variants on the same input:

    full            every stage
    no_refinement   without frame refinement (body + consensus shape D)
    naked           without consensus shape and refinement (the fitted naked body)

Variants differ only in their last stages, and the stages before the first switchable
one are deterministic (body fit seeds torch), so by default those run once per clip and
each variant continues from a copy of their result (`shared_prefix=False` runs each
variant from scratch). Each variant is scored against the ground truth
(`worker.bench.scores`): surface P2S / Chamfer (mm) / normal consistency on a few evenly
spaced frames, MPJPE / PA-MPJPE (mm) on all frames, silhouette IoU on the frames held out
of the consensus shape, texture PSNR when the avatar has a texture, seconds per stage
and peak memory (MiB).

Monocular cases and real clips run once per body-fit solver (`SOLVERS`: the learned and
the classical one, option `solver`), so each row names its variant and solver
("full, learned") and the solver table puts the two side by side with the body fit's CPU
seconds and their ratio.

The real clips in ../shared/data/real (when present) run the full pipeline and report
what needs no ground truth: held-out IoU against MediaPipe's masks, keypoint error (px),
joint jitter (mm/frame), seconds per stage against the video's duration, peak memory.

Written into `out`: scores.json / scores.md (synthetic cases, `report.write_report`),
real.json / real.md, timings.md, report.md (all tables) and, per run,
<case>/<variant>/ with the job's artifacts (metrics.json, keypoints.json, preview.png).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import shutil
import sys
import tempfile
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from api_schemas.jobs import MonocularOptions
from api_schemas.kinds import AVAILABLE_KINDS, JobKind
from doppel.footage import SELF_ROTATION, SINGLE_PERSON_3DPW, WALK, find_real
from doppel.settings import Settings
from worker.bench import report
from worker.bench.people import run_alone, run_two_people, with_alone
from worker.bench.scores import (
    SURFACE_SAMPLES,
    GroundTruth,
    joint_scores,
    mesh_scores,
    silhouette_scores,
    spread,
    surface_scores,
    texture_psnr,
)
from worker.context import JobContext, Reporter
from worker.pipeline import PIPELINES, finish, run_pipeline, run_stages
from worker.render.camera import Camera
from worker.stages.monocular import MonocularState
from worker.stages.state import need

# Generated case name -> job kind (`api_schemas.jobs.JobKind` values).
CASE_KINDS = {
    "self_rotation": "monocular",
    "walking": "monocular",
    "multiview": "multiview",
    "two_people": "multi_person",
    "part_closeups": "parts",
    "single_images": "image",
}
# Variant name -> MonocularOptions switches.
VARIANTS: dict[str, dict[str, bool]] = {
    "full": {},
    "no_refinement": {"frame_refinement": False},
    "naked": {"consensus_shape": False, "frame_refinement": False},
}
# Real clips (name -> path under shared/data/real), see `doppel.footage`.
REAL_CLIPS = {"self_rotation_iper": SELF_ROTATION, "walk_sports2d": WALK}
# `doppel bench run`'s real clips: those and the 3DPW single-person clip (40 frames)
BENCH_REAL_CLIPS = REAL_CLIPS | {"3dpw_single_person": SINGLE_PERSON_3DPW}
SOLVERS = ("learned", "classical")  # the body fit's solvers (option `solver`) compared
SURFACE_FRAMES = 5  # frames per run scored for the surface metrics


class BenchReporter(Reporter):
    """Quiet: no progress bar; artifacts are copied into `out`, warnings kept, and one
    line per finished stage goes to stderr (prefixed with `label`)."""

    def __init__(self, out: Path, label: str = "") -> None:
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.label = label
        self.warnings: list[str] = []

    def progress(self, stage: str, stage_progress: float, progress: float, eta_s: float | None,
                 ) -> None:
        pass

    def artifact(self, name: str, path: Path, media_type: str) -> None:
        dst = self.out / name
        if Path(path).resolve() != dst.resolve():
            shutil.copyfile(path, dst)

    def warn(self, message: str) -> None:
        self.warnings.append(message)

    def stage_done(self, stage: str, wall_s: float) -> None:
        print(f"bench: {self.label}: {stage} {wall_s:.1f} s", file=sys.stderr, flush=True)


def case_kind(info: dict) -> str:
    """The job kind a case needs: by its name, else from its layout (png inputs: image;
    several cameras: multiview; several people: multi_person; several clips: parts)."""
    if info.get("case") in CASE_KINDS:
        return CASE_KINDS[info["case"]]
    clips = info.get("clips", [])
    inputs = [i for c in clips for i in c.get("inputs", [])]
    if inputs and all(i.endswith(".png") for i in inputs):
        return "image"
    if any(len(c.get("cameras", [])) > 1 for c in clips):
        return "multiview"
    if any(len(c.get("people", [])) > 1 for c in clips):
        return "multi_person"
    return "parts" if len(clips) > 1 else "monocular"


def find_cases(cases: Path) -> list[Path]:
    """Case folders (those holding a case.json) directly under `cases`, sorted."""
    return sorted(p.parent for p in Path(cases).glob("*/case.json"))


def find_real_clips(names: dict[str, str] = REAL_CLIPS) -> dict[str, Path | None]:
    """Each real clip's path (None where it is not found)."""
    return {name: find_real(rel) for name, rel in names.items()}


@dataclass
class Run:
    """One pipeline run: its context and final state (both None if it failed), the error
    text, the stages' timings."""

    label: str
    ctx: JobContext | None
    state: MonocularState | None = None
    error: str | None = None
    stages: dict[str, dict] = field(default_factory=dict)


def _context(inp: Path, out: Path, settings: Settings, options: MonocularOptions,
             label: str) -> JobContext:
    workdir = Path(tempfile.mkdtemp(prefix="doppel-bench-"))
    return JobContext(job_id=label.replace("/", "-"), options=options, inputs=[inp],
                      workdir=workdir, settings=settings, reporter=BenchReporter(out, label))


def _failed(label: str, out: Path, ctx: JobContext | None) -> Run:
    tb = traceback.format_exc()
    print(f"bench: {label}: the pipeline failed:\n{tb}", file=sys.stderr, flush=True)
    out.mkdir(parents=True, exist_ok=True)
    (out / "error.txt").write_text(tb)
    return Run(label, None, None, tb.strip().splitlines()[-1])


def run_variants(inp: Path, out: Path, settings: Settings, variants: Sequence[str],
                 label: str, shared_prefix: bool = True,
                 base: dict[str, Any] | None = None) -> list[Run]:
    """Run the monocular pipeline on `inp` once per variant, artifacts into out/<variant>.

    base: MonocularOptions fields common to all variants. With shared_prefix the stages
    before the first switchable one run once (timed as `run_pipeline` does) and every
    variant continues from a copy of their state; their timings appear in every variant.
    """
    base = base or {}
    pipe = PIPELINES[JobKind.monocular]
    if not shared_prefix:
        runs = []
        for v in variants:
            opts = MonocularOptions(**(base | VARIANTS[v]))
            ctx = _context(inp, out / v, settings, opts, f"{label}/{v}")
            try:
                state = run_pipeline(ctx)
                runs.append(Run(f"{label}/{v}", ctx, state, stages=dict(ctx.metrics["stages"])))
            except Exception:
                runs.append(_failed(f"{label}/{v}", out / v, ctx))
            finally:
                shutil.rmtree(ctx.workdir, ignore_errors=True)
        return runs
    stages = pipe.stages
    n_prefix = next(i for i, s in enumerate(stages) if s.switch is not None)
    prefix = _context(inp, out / "shared", settings, MonocularOptions(**base), f"{label}")
    prefix.plan = [(s.name, s.weight) for s in stages]
    try:
        shared = run_stages(prefix, stages[:n_prefix], pipe.start(prefix.options))
    except Exception:
        return [_failed(f"{label}/{v}", out / v, None) for v in variants]
    finally:
        shutil.rmtree(prefix.workdir, ignore_errors=True)
    runs = []
    for v in variants:
        opts = MonocularOptions(**(base | VARIANTS[v]))
        ctx = _context(inp, out / v, settings, opts, f"{label}/{v}")
        # the states are frozen and the stages return new ones: the variants share the
        # prefix's results without copying them
        state = dataclasses.replace(shared, options=opts)
        ctx.metrics = copy.deepcopy(prefix.metrics)
        ctx.warnings = list(prefix.warnings)
        tail = pipe.plan(opts)[n_prefix:]
        ctx.plan = [(s.name, s.weight) for s in (*stages[:n_prefix], *tail)]
        try:
            t0 = time.perf_counter()
            state = run_stages(ctx, tail, state, first=n_prefix)
            st = ctx.metrics["stages"]
            ctx.metrics["tail_wall_s"] = round(time.perf_counter() - t0, 3)
            finish(ctx, sum(x["wall_s"] for x in st.values()))
            runs.append(Run(f"{label}/{v}", ctx, state, stages=dict(st)))
        except Exception:
            runs.append(_failed(f"{label}/{v}", out / v, ctx))
        finally:
            shutil.rmtree(ctx.workdir, ignore_errors=True)
    return runs


def held_out_frames(ctx: JobContext, num_frames: int) -> list[int]:
    """Avatar frames held out of the consensus shape: the shape stage's own split, or the
    split it would make (`worker.clothing.consensus.split_frames`) when it did not run."""
    held = ctx.metrics.get("consensus_shape", {}).get("held_out_frames")
    if held is None:
        from worker.clothing.consensus import split_frames

        held = split_frames(num_frames)[1].tolist()
    return [int(t) for t in held]


def peak_rss_mb(stages: dict[str, dict]) -> float | None:
    """Highest sampled resident memory over the stages, MiB."""
    vals = [float(s["peak_rss_mb"]) for s in stages.values() if "peak_rss_mb" in s]
    return max(vals) if vals else None


def score_run(ctx: JobContext, state: MonocularState, truth: GroundTruth,
              surface_frames: int = SURFACE_FRAMES,
              surface_samples: int = SURFACE_SAMPLES) -> dict[str, Any]:
    """Scores of one finished monocular run against the truth (keys as `report`, plus
    per-frame detail, stage timings and peak_rss_mb). surface_frames: how many evenly
    spaced frames get the surface metrics (0: none); surface_samples: area samples per
    mesh for Chamfer and normal consistency."""
    av = need(state.avatar, "avatar")
    held = held_out_frames(ctx, av.num_frames)
    frames = state.frames
    score: dict[str, Any] = {}
    score |= surface_scores(av, truth, spread(av.num_frames, surface_frames),
                            samples=surface_samples)
    score |= joint_scores(av, truth)
    score |= silhouette_scores(av, truth, held)
    if frames is not None:
        score["psnr_db"] = texture_psnr(av, frames.images, truth, held)
    stages = ctx.metrics.get("stages", {})
    score["runtime_s"] = ctx.metrics.get("total_wall_s",
                                         sum(s["wall_s"] for s in stages.values()))
    score["peak_rss_mb"] = peak_rss_mb(stages)
    score["stages_s"] = {k: s["wall_s"] for k, s in stages.items()}
    score["video_s"] = ctx.metrics.get("input", {}).get("duration_s")
    score["frames_used"] = int(av.num_frames)
    return score


def run_multiview(case_dir: Path, clip: dict, out: Path, settings: Settings, name: str,
                  max_frames: int = 30) -> dict[str, Any]:
    """The multiview case through the real pipeline (videos + calibration; the last view
    held out), scored: MPJPE (mm, absolute and relative to the hips' midpoint) of the
    triangulated 23 keypoints against the true ones, the fitted body's bone MPJPE /
    PA-MPJPE and surface errors, the held-out view's silhouette IoU against MediaPipe's
    mask, stage times."""
    from api_schemas.jobs import MultiviewOptions

    inputs = [case_dir / i for i in clip["inputs"] if not i.startswith("input/moment/")]
    opts = MultiviewOptions(max_frames=max_frames, texture_size=256,
                            held_out_view=len(clip["cameras"]) - 1)
    row: dict[str, Any] = {"case": name, "method": "full", "kind": "multiview"}
    workdir = Path(tempfile.mkdtemp(prefix="doppel-bench-"))
    ctx = JobContext(job_id=name, options=opts, inputs=inputs, workdir=workdir,
                     settings=settings, reporter=BenchReporter(out, f"{name}/full"))
    try:
        state = run_pipeline(ctx)
    except Exception:  # noqa: BLE001 - a failed run is a row of the table
        run = _failed(f"{name}/full", out, ctx)
        return row | {"method": "full: failed", "error": run.error}
    gt = case_dir / clip["gt_dir"]
    cams = json.loads((gt / "cameras.json").read_text())["cameras"]
    truth = GroundTruth(gt, Camera.from_dict(cams[0]),
                        np.load(gt / "joints3d.npy").astype(np.float64), float(clip["fps"]))
    av = need(state.avatar, "avatar")
    sk = need(state.skeleton, "skeleton").points
    kp_true = np.load(gt / "keypoints3d.npy")[av.frame_indices]
    err = np.linalg.norm(sk - kp_true, axis=-1)
    row["mpjpe_triangulated_mm"] = float(np.nanmean(err) * 1000)
    # seed 002 Table 1 measures relative to the pelvis: the hips' midpoint here
    rel = np.linalg.norm((sk - sk[:, [11, 12]].mean(1, keepdims=True))
                         - (kp_true - kp_true[:, [11, 12]].mean(1, keepdims=True)), axis=-1)
    row["mpjpe_triangulated_pelvis_mm"] = float(np.nanmean(rel) * 1000)
    row["triangulated_share"] = float(np.isfinite(err).mean())
    row |= joint_scores(av, truth)
    frames = spread(av.num_frames, SURFACE_FRAMES)
    row |= surface_scores(av, truth, frames)
    # the fitted body alone (no deformation), so the deformation's gain shows
    naked = surface_scores(av, truth, frames, with_offsets=False)
    row |= {f"fitted_{k}": naked[k] for k in ("p2s_mm", "chamfer_mm", "normal_consistency")}
    # the true naked body on the same frames: what a perfect body fit with no deformation
    # scores against the clothed truth (the deformed surface should beat it)
    row |= {f"true_naked_{k}": v for k, v in true_naked_scores(
        truth, row["surface_frames"]).items()}
    bf = ctx.metrics["body_fit"]
    row["iou_held_out_view_mediapipe"] = bf["mask_iou_held_out"]
    if "deformation" in ctx.metrics:
        row["iou_held_out_view_deformed"] = \
            ctx.metrics["deformation"]["held_out_views"]["iou_deformed"]
    stages = ctx.metrics.get("stages", {})
    row["runtime_s"] = ctx.metrics.get("total_wall_s")
    row["peak_rss_mb"] = peak_rss_mb(stages)
    row["stages_s"] = {k: v["wall_s"] for k, v in stages.items()}
    row["frames_used"] = int(av.num_frames)
    row["warnings"] = list(ctx.warnings)
    (out / "scores.json").write_text(json.dumps(row, indent=1))
    shutil.rmtree(workdir, ignore_errors=True)
    return row


def true_naked_scores(truth: GroundTruth, source_frames: Sequence[int]) -> dict[str, float]:
    """Mean P2S and Chamfer (mm) of the true naked body against the true clothed surface
    over these source frames, aligned as an avatar is (`mesh_scores`)."""
    p2s, cd = zip(*(mesh_scores(*truth.mesh(int(s), naked=True), truth, int(s))[:2]
                    for s in source_frames), strict=True)
    return {"p2s_mm": float(np.mean(p2s)), "chamfer_mm": float(np.mean(cd))}


def real_scores(ctx: JobContext) -> dict[str, Any]:
    """What a run on real footage says without ground truth (units in the keys)."""
    bf = ctx.metrics.get("body_fit", {})
    cs = ctx.metrics.get("consensus_shape", {})
    fr = ctx.metrics.get("frame_refinement", {})
    stages = ctx.metrics.get("stages", {})
    return {
        "frames_used": bf.get("frames_used"),
        "iou_held_out_mediapipe": cs.get("iou_held_out"),
        "iou_refined_mediapipe": fr.get("iou_after"),
        "keypoint_error_px_mean": bf.get("keypoint_error_px_mean"),
        "keypoint_error_px_p90": bf.get("keypoint_error_px_p90"),
        "joint_jitter_mm_per_frame": bf.get("joint_jitter_mm_per_frame"),
        "runtime_s": ctx.metrics.get("total_wall_s"),
        "video_s": ctx.metrics.get("input", {}).get("duration_s"),
        "peak_rss_mb": peak_rss_mb(stages),
        "stages_s": {k: s["wall_s"] for k, s in stages.items()},
        "stages_cpu_s": {k: s.get("cpu_s") for k, s in stages.items()},
    }


def run_real_clips(clips: dict[str, Path | None], out: Path, settings: Settings,
                   options: dict[str, Any] | None = None, suffix: str = "",
                   ) -> tuple[list[tuple[str, dict[str, Any] | str]],
                              list[tuple[str, dict[str, Any]]], int]:
    """The full monocular pipeline on each clip (name -> path, None: not found), artifacts
    into out/<name>/full (out/<name><suffix>/full with a suffix, e.g. ", classical", which
    also ends each row's label). Returns (rows for `real_table`: scores or why there are
    none, rows for `timing_table`, how many runs failed)."""
    rows: list[tuple[str, dict[str, Any] | str]] = []
    timings: list[tuple[str, dict[str, Any]]] = []
    failures = 0
    for name, path in clips.items():
        label = name + suffix
        if path is None:
            rows.append((label, "not found"))
            continue
        folder = label.replace(", ", "-").replace(" ", "-")
        (run,) = run_variants(Path(path), out / folder, settings, ["full"], label,
                              shared_prefix=False, base=options)
        if run.ctx is None:
            failures += 1
            rows.append((label, f"failed: {run.error}"))
            continue
        r = real_scores(run.ctx) | {"clip": name, "path": str(path)}
        if options and "solver" in options:
            r["solver"] = options["solver"]
        rows.append((label, r))
        timings.append((label, r))
        run.ctx = run.state = None  # free the frames and fits before the next clip
    return rows, timings, failures


def body_fit_cpu_s(stages: dict[str, dict]) -> float | None:
    """The body fit stage's CPU seconds (None where it did not run or was not timed)."""
    return stages.get("body fit", {}).get("cpu_s")


def solver_table(rows: Sequence[dict[str, Any]]) -> str:
    """Learned against classical on the same runs: one line per case or clip (and
    variant) that ran with both solvers, each solver's PA-MPJPE (synthetic cases),
    held-out IoU, keypoint error and body fit CPU seconds, and the ratio of the learned
    body fit's CPU seconds to the classical one's. rows: dicts with case, method
    ("<variant>, <solver>"), solver, body_fit_cpu_s and any of pa_mpjpe_mm, iou,
    keypoint_error_px_mean."""
    by: dict[tuple[str, str], dict[str, dict[str, Any]]] = {}
    for r in rows:
        if "solver" not in r:
            continue
        variant = str(r.get("method", "")).rsplit(", ", 1)[0]
        by.setdefault((str(r["case"]), variant), {})[str(r["solver"])] = r
    out = []
    for (case, variant), pair in by.items():
        if not {"learned", "classical"} <= set(pair):
            continue
        lrn, cls = pair["learned"], pair["classical"]
        lc, cc = lrn.get("body_fit_cpu_s"), cls.get("body_fit_cpu_s")
        out.append([case, variant]
                   + [x.get(k) for k in ("pa_mpjpe_mm", "iou", "keypoint_error_px_mean")
                      for x in (lrn, cls)]
                   + [lc, cc, lc / cc if lc is not None and cc else None])
    return table(["Case", "Variant", "PA-MPJPE mm learned", "classical", "IoU learned",
                  "classical", "KP err px learned", "classical", "Body fit CPU s learned",
                  "classical", "learned / classical"], out, decimals=3)


def table(header: Sequence[str], rows: Sequence[Sequence[Any]], decimals: int = 2) -> str:
    """A Markdown table; floats printed with `decimals`, None / NaN as "-"."""
    def cell(x: Any) -> str:
        if x is None or (isinstance(x, float) and math.isnan(x)):
            return "-"
        return f"{x:.{decimals}f}" if isinstance(x, float) else str(x)

    body = [[cell(x) for x in r] for r in rows]
    widths = [max(len(r[i]) for r in [list(header)] + body) for i in range(len(header))]

    def line(r: Sequence[str]) -> str:
        return "| " + " | ".join(x.ljust(w) for x, w in zip(r, widths, strict=True)) + " |"

    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(header), sep] + [line(r) for r in body])


def timing_table(rows: Sequence[tuple[str, dict[str, Any]]]) -> str:
    """Seconds per stage per run, total, video duration, ratio (total / duration: below 1
    is faster than the video lasts) and peak memory. rows: (label, score dict with
    stages_s, runtime_s, video_s, peak_rss_mb)."""
    names: list[str] = []
    for stage in (s.name for p in PIPELINES.values() for s in p.stages):
        if stage not in names:
            names.append(stage)
    names = [n for n in names if any(n in r.get("stages_s", {}) for _, r in rows)]
    out = []
    for label, r in rows:
        total, video = r.get("runtime_s"), r.get("video_s")
        ratio = total / video if total is not None and video else None
        out.append([label] + [r.get("stages_s", {}).get(n) for n in names]
                   + [total, video, ratio, r.get("peak_rss_mb")])
    return table(["Run"] + [f"{n} s" for n in names]
                 + ["Total s", "Video s", "Total / video", "Peak MiB"], out, decimals=1)


def real_table(rows: Sequence[tuple[str, dict[str, Any] | str]]) -> str:
    """Real clips: held-out IoU vs MediaPipe masks, the refined frames' IoU, keypoint
    error px, jitter, time."""
    out = []
    for name, r in rows:
        if isinstance(r, str):
            out.append([name, r] + [None] * 8)
            continue
        ratio = r["runtime_s"] / r["video_s"] if r.get("runtime_s") and r.get("video_s") \
            else None
        out.append([name, r.get("frames_used"), r.get("iou_held_out_mediapipe"),
                    r.get("iou_refined_mediapipe"), r.get("keypoint_error_px_mean"),
                    r.get("keypoint_error_px_p90"), r.get("joint_jitter_mm_per_frame"),
                    r.get("runtime_s"), r.get("video_s"), ratio])
    return table(["Clip", "Frames", "Held-out IoU (MediaPipe)", "Refined IoU", "KP err px mean",
                  "KP err px p90", "Jitter mm/frame", "Total s", "Video s", "Total / video"],
                 out, decimals=3)


def run_bench(cases: Path, out: Path, settings: Settings, *,
              variants: Sequence[str] = tuple(VARIANTS),
              real: dict[str, Path | None] | None = None, shared_prefix: bool = True,
              surface_frames: int = SURFACE_FRAMES,
              solvers: Sequence[str] = SOLVERS) -> int:
    """Run and score every case under `cases` (and the real clips), tables to stdout,
    reports into `out`. real: clip name -> path (None: not found); default: looked up
    in ../shared (`find_real_clips(BENCH_REAL_CLIPS)`); {} skips them. solvers: the body
    fit's solvers each monocular case and real clip runs with (rows "<variant>,
    <solver>", artifacts in <case>/<solver>/<variant>).

    Returns 0, 1 when a pipeline run failed (its traceback is in <run>/error.txt), 2 when
    `cases` holds no generated case.
    """
    cases, out = Path(cases), Path(out)
    found = find_cases(cases) if cases.is_dir() else []
    if not found:
        print(f"doppel: no benchmark cases in {cases}; run `doppel bench generate --out "
              f"{cases}` first", file=sys.stderr)
        return 2
    from worker.runner import set_torch_threads

    set_torch_threads(settings)
    out.mkdir(parents=True, exist_ok=True)
    scores: list[dict[str, Any]] = []
    timings: list[tuple[str, dict[str, Any]]] = []
    failures = 0
    for case_dir in found:
        info = json.loads((case_dir / "case.json").read_text())
        name = info.get("case", case_dir.name)
        kind = case_kind(info)
        if kind not in AVAILABLE_KINDS:
            scores.append({"case": name, "method": f"not supported ({kind})", "kind": kind})
            continue
        if kind == "image":  # every photo, each clothed-surface method and the naked body
            from worker.bench.image import method_means, paper_row, run_image_case

            rows = run_image_case(case_dir, info, out / name, settings)
            failures += sum(r["method"].endswith("failed") for r in rows)
            scores += [*method_means(rows, name), paper_row(name)]
            timings += [(f"{r['case']}/{r['method']}", r) for r in rows if "stages_s" in r]
            continue
        if kind == "parts":  # the parts job and the monocular one on the same body video
            from worker.bench.parts import run_parts_case

            rows = run_parts_case(case_dir, info, out / name, settings)
            failures += sum(r["method"].endswith("failed") for r in rows)
            scores += rows
            timings += [(f"{name}/{r['method']}", r) for r in rows if "stages_s" in r]
            continue
        clip = info["clips"][0]
        if kind == "multiview":
            s = run_multiview(case_dir, clip, out / name / "full", settings, name)
            failures += s["method"].endswith("failed")
            scores.append(s)
            if "mpjpe_triangulated_mm" in s:  # seed 002 Table 1 compares the skeleton
                scores.append({"case": name, "method": "triangulated keypoints",
                               "kind": kind, "mpjpe_mm": s["mpjpe_triangulated_pelvis_mm"]})
            if "stages_s" in s:
                timings.append((f"{name}/full", s))
            continue
        if kind == "multi_person":
            s = run_two_people(case_dir, clip, out / name / "full", settings, name)
            if "stages_s" in s:  # each person alone, to compare
                s = with_alone(s, run_alone(case_dir, out / name, settings, name))
            failures += s["method"].endswith("failed")
            scores.append(s)
            if "stages_s" in s:
                timings.append((f"{name}/full", s))
            continue
        truth = GroundTruth.load(case_dir, clip)
        for solver in solvers:
            for run in run_variants(case_dir / clip["inputs"][0], out / name / solver,
                                    settings, variants, f"{name}/{solver}", shared_prefix,
                                    base={"solver": solver}):
                variant = run.label.split("/")[-1]
                method = f"{variant}, {solver}"
                if run.ctx is None:
                    failures += 1
                    scores.append({"case": name, "method": f"{method}: failed", "kind": kind,
                                   "error": run.error})
                    continue
                t0 = time.perf_counter()
                s = {"case": name, "method": method, "kind": kind, "solver": solver}
                s |= score_run(run.ctx, run.state, truth, surface_frames)
                s["scoring_s"] = round(time.perf_counter() - t0, 2)
                s["body_fit_cpu_s"] = body_fit_cpu_s(run.ctx.metrics.get("stages", {}))
                s["warnings"] = list(run.ctx.warnings)
                (out / name / solver / variant / "scores.json").write_text(
                    json.dumps(s, indent=1))
                scores.append(s)
                timings.append((f"{name}/{variant}, {solver}", s))
                run.ctx = run.state = None  # free the frames and fits before the next run
    real_rows: list[tuple[str, dict[str, Any] | str]] = []
    clips = find_real_clips(BENCH_REAL_CLIPS) if real is None else real
    for solver in solvers:
        rows, real_times, real_failures = run_real_clips(clips, out, settings,
                                                         {"solver": solver}, f", {solver}")
        real_rows += rows
        failures += real_failures
        timings += [(f"{name} (real)", r) for name, r in real_times]
    print("\n## Synthetic cases (vs ground truth)\n")
    main = report.write_report(scores, out / "scores.json", out / "scores.md")
    real_md = real_table(real_rows) if real_rows else ""
    if real_md:
        print("\n## Real clips (no ground truth)\n")
        print(real_md)
    pairs = [s for s in scores if "solver" in s] + [
        {"case": r["clip"], "method": f"real, {r['solver']}", "solver": r["solver"],
         "iou": r.get("iou_held_out_mediapipe"),
         "keypoint_error_px_mean": r.get("keypoint_error_px_mean"),
         "body_fit_cpu_s": r.get("stages_cpu_s", {}).get("body fit")}
        for _, r in real_rows if isinstance(r, dict) and "solver" in r]
    solver_md = solver_table(pairs)
    if len(solver_md.splitlines()) > 2:
        print("\n## Learned vs classical body fit (same cases)\n")
        print(solver_md)
    (out / "solvers.md").write_text(solver_md + "\n")
    (out / "real.md").write_text(real_md + "\n")
    (out / "real.json").write_text(json.dumps(
        {"units": {"*_px*": "pixels", "*_mm_per_frame": "mm/frame", "*_s": "seconds",
                   "peak_rss_mb": "MiB"},
         "clips": {n: r for n, r in real_rows}}, indent=1, allow_nan=True))
    times = timing_table(timings)
    print("\n## Seconds per stage\n")
    print(times)
    (out / "timings.md").write_text(times + "\n")
    note = ("Shared stages (before the first switchable one) ran once per clip; their "
            "times appear in each variant.\n\n" if shared_prefix else "")
    (out / "report.md").write_text(
        f"# Benchmark {time.strftime('%Y-%m-%d %H:%M')}\n\n## Synthetic cases\n\n{main}\n\n"
        f"## Real clips\n\n{real_md or 'none'}\n\n## Learned vs classical body fit\n\n"
        f"{solver_md}\n\n## Seconds per stage\n\n{note}{times}\n")
    return 1 if failures else 0
