"""Leave-one-camera-out on a real calibrated capture: each camera held out in turn, the
job's own stages run on the others, the held-out view scored (issue 18).

The ingest and perception stages run once with every view fitted (their results do not
depend on which view is held out, except which frames two fit views see, recomputed per
held-out view here as the perception stage does) and are cached; then per held-out view
the triangulation, body fit and (optionally) deformation stages of the multiview job run
on a copy of that state, exactly as `doppel run ... --kind multiview --options
'{"held_out_view": H}'` would. Per held-out camera the table has the triangulated
skeleton's median reprojection into it (the floor of the keypoint error), the fitted and
deformed bodies' silhouette IoU against its MediaPipe mask, the fitted body's keypoint
error (median / mean px, at the job's frame size) and each stage's CPU seconds.

    python -m worker.bench.multiview_loo CAPTURE_DIR --frames 6 --out OUT [--no-deformation]

CAPTURE_DIR holds `videos/cam*.mp4` and `calibration/<file>` (Pose2Sim's layout).
"""

from __future__ import annotations

import argparse
import json
import pickle
import shutil
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from api_schemas.jobs import MultiviewOptions
from api_schemas.kinds import JobKind
from doppel.settings import Settings, get_settings
from worker.bench.suite import BenchReporter
from worker.context import JobContext
from worker.pipeline import PIPELINES, Stage, run_stages
from worker.stages.multiview.state import Detections, MultiviewState
from worker.stages.state import need


def capture_inputs(capture: Path) -> list[Path]:
    """The capture's videos (sorted) and its one calibration file."""
    videos = sorted((capture / "videos").glob("*.mp4"))
    cal = sorted(p for p in (capture / "calibration").iterdir() if p.is_file())
    return [*videos, *cal[:1]]


def _stages(*names: str) -> list[Stage]:
    """The multiview job's own stages of these names, in the job's order."""
    return [st for st in PIPELINES[JobKind.multiview].stages if st.name in names]


def _context(capture: Path, opts: MultiviewOptions, settings: Settings, out: Path,
             label: str, stages: list[Stage]) -> JobContext:
    ctx = JobContext(job_id=label, options=opts, inputs=capture_inputs(capture),
                     workdir=Path(tempfile.mkdtemp(prefix="doppel-loo-")), settings=settings,
                     reporter=BenchReporter(out, label))
    ctx.plan = [(st.name, st.weight) for st in stages]
    return ctx


def prepare(capture: Path, frames: int, settings: Settings, out: Path,
            cache: Path | None, synchronize: bool = False) -> tuple[MultiviewState, dict]:
    """Ingest (and synchronization) and perception with every view fitted; cached
    (pickle) under `cache`."""
    key = cache / f"{capture.name}_{frames}{'_sync' if synchronize else ''}.pkl" \
        if cache else None
    if key is not None and key.exists():
        return pickle.loads(key.read_bytes())
    opts = MultiviewOptions(max_frames=frames, texture_size=256, synchronize=synchronize)
    stages = _stages("ingest", "perception", *(["synchronization"] if synchronize else []))
    ctx = _context(capture, opts, settings, out, "prepare", stages)
    state = run_stages(ctx, stages, MultiviewState(opts))
    res = (state, ctx.metrics)
    if key is not None:
        key.parent.mkdir(parents=True, exist_ok=True)
        key.write_bytes(pickle.dumps(res))
    shutil.rmtree(ctx.workdir, ignore_errors=True)
    return res


def hold_out(state: MultiviewState, held: int) -> MultiviewState:
    """The prepared state as the job with ``held_out_view`` = held would have it."""
    views, det = need(state.views, "views"), need(state.detections, "detections")
    fit = np.ones(len(views.names), bool)
    fit[held] = False
    seen = np.stack([p.found for p in det.per_view])
    fitted = np.flatnonzero(seen[fit].sum(0) >= 2)
    pos = np.searchsorted(det.fitted, fitted)  # prepared frames are a superset
    records = [r | {"fit": bool(f)} for r, f in zip(views.records, fit, strict=True)]
    return replace(state, options=state.options.model_copy(update={"held_out_view": held}),
                   views=replace(views, fit=fit, records=records),
                   detections=Detections(det.per_view, fitted.astype(np.int64),
                                         det.images[:, pos], det.masks[:, pos]))


def run_held_out(state: MultiviewState, held: int, settings: Settings, out: Path,
                 capture: Path, deformation: bool) -> dict[str, Any]:
    """One row: triangulation, body fit (and deformation) with view `held` left out."""
    s = hold_out(state, held)
    names = need(s.views, "views").names
    stages = _stages("triangulation", "body fit", *(["deformation"] if deformation else []))
    ctx = _context(capture, s.options, settings, out / names[held], f"loo/{names[held]}",
                   stages)
    s = run_stages(ctx, stages, s)
    m = ctx.metrics
    tri, bf, n = m["triangulation"], m["body_fit"], names[held]
    row: dict[str, Any] = {
        "held_out": n,
        "frames": bf["frames_used"],
        "skeleton_reprojection_px_median": tri["reprojection_px_median"][n],
        "iou_fitted": bf["mask_iou_per_view"][n],
        "iou_fit_views": bf["mask_iou_fit_views"],
        "keypoint_px_median": bf["keypoint_error_px_median_per_view"][n],
        "keypoint_px_mean": bf["keypoint_error_px_per_view"][n],
        "fit_views_reprojection_px": tri["reprojection_px_fit_views"],
        "camera_refinement": tri.get("camera_refinement"),
        "cpu_s": {k: v["cpu_s"] for k, v in m["stages"].items()},
    }
    if "deformation" in m:
        row["iou_deformed"] = m["deformation"]["held_out_views"]["iou_deformed"]
    (out / n).mkdir(parents=True, exist_ok=True)
    (out / n / "metrics.json").write_text(json.dumps(m, indent=1, default=str))
    shutil.rmtree(ctx.workdir, ignore_errors=True)
    return row


def calibration_report(state: MultiviewState) -> dict[str, Any]:
    """Is the leave-one-out floor the calibration? On the prepared views (left/right labels
    made to agree across all of them): each camera's median px distance to the other
    cameras' triangulation (`refinement.loo_disagreement`) as calibrated; after a bundle
    adjustment of all cameras (`refinement.bundle_adjust`) estimated on the even frames
    and judged on the odd ones, and estimated on all frames (in-sample: the best any
    calibration of these cameras could do on these detections); after the principal-point
    shifts alone (`refinement.estimate_shifts`, even frames, judged on the odd); and per
    held-out camera, its distance to the fit views' triangulation before and after a
    bundle adjustment of the fit views alone (what the job could apply)."""
    from worker.body import keypoints
    from worker.multiview import refinement, triangulation
    from worker.multiview.skeleton import AGREEMENT_RADIUS, INLIER_SHARE, unswap, view_targets

    views, det = need(state.views, "views"), need(state.detections, "detections")
    cams, names = views.cameras, views.names
    tau = INLIER_SHARE * max(cams[0].width, cams[0].height)
    xy, conf = view_targets(det.per_view, det.fitted)
    xy, conf, _ = unswap(cams, xy, conf, AGREEMENT_RADIUS * tau)
    T = xy.shape[1]
    ev, od = np.arange(0, T, 2), np.arange(1, T, 2)

    def loo(cs: list, frames: np.ndarray) -> list[float]:
        d = refinement.loo_disagreement(cs, xy[:, frames], conf[:, frames], tau)
        return [round(float(v), 1) for v in d]

    moved = lambda p: [refinement.adjusted(c, q) for c, q in zip(cams, p, strict=True)]  # noqa: E731
    p_even, _ = refinement.bundle_adjust(cams, xy[:, ev], conf[:, ev], tau)
    p_all, info_all = refinement.bundle_adjust(cams, xy, conf, tau)
    sh = refinement.estimate_shifts(cams, xy[:, ev], conf[:, ev], tau)
    rep: dict[str, Any] = {
        "cameras": names, "frames": int(T),
        "calibrated_all_frames": loo(cams, np.arange(T)),
        "calibrated_odd_frames": loo(cams, od),
        "bundle_adjusted_even_judged_odd": loo(moved(p_even), od),
        "bundle_adjusted_all_frames_in_sample": loo(moved(p_all), np.arange(T)),
        "bundle_adjustment_all_frames": info_all | {"moves": np.round(p_all, 4).tolist()},
        "principal_points_even_judged_odd": loo(
            [refinement.shifted(c, s) for c, s in zip(cams, sh, strict=True)], od),
    }
    ok = conf > 0.5 * keypoints.WEIGHTS
    held = {}
    for h in range(len(cams)):
        f = [i for i in range(len(cams)) if i != h]
        p, _ = refinement.bundle_adjust([cams[i] for i in f], xy[f], conf[f], tau)

        def into_h(cs: list, f: list[int] = f, h: int = h) -> float:
            X, _ = triangulation.ransac(cs, xy[f], conf[f], tau)
            r = np.linalg.norm(cams[h].project(X)[0] - xy[h], axis=-1)
            m = ok[h] & np.isfinite(r)
            return round(float(np.median(r[m])), 1)

        held[names[h]] = {"as_calibrated": into_h([cams[i] for i in f]), "fit_views_adjusted":
                          into_h([refinement.adjusted(cams[i], q) for i, q in
                                  zip(f, p, strict=True)])}
    rep["held_out_into_fit_views_triangulation"] = held
    r = np.full(xy.shape, np.nan)
    for c in range(len(cams)):
        o = [i for i in range(len(cams)) if i != c]
        X, _ = triangulation.ransac([cams[i] for i in o], xy[o], conf[o], tau)
        r[c] = cams[c].project(X)[0] - xy[c]
    n = np.where(ok, np.linalg.norm(r, axis=-1), np.nan)
    rep["loo_px_median_per_frame"] = np.round(np.nanmedian(n, 2), 1).tolist()
    rep["loo_px_median_per_joint"] = {
        k: round(float(np.nanmedian(n[:, :, j])), 1) for j, k in enumerate(keypoints.NAMES)
        if np.isfinite(n[:, :, j]).any()}
    rep["loo_offset_px_median_per_camera"] = np.round(
        np.nanmedian(np.where(ok[..., None], r, np.nan).reshape(len(cams), -1, 2), 1),
        1).tolist()
    return rep


def table(rows: list[dict]) -> str:
    """The leave-one-out rows as a markdown table with a mean row (keypoints: the median
    of the per-view medians, the mean of the means)."""
    lines = ["| held out | skeleton px (median) | IoU fitted | IoU deformed | keypoints px "
             "median / mean | CPU s (fit) |", "|---|---|---|---|---|---|"]

    def f(v: Any, p: int = 3) -> str:
        return "-" if v is None else f"{v:.{p}f}"

    for r in rows:
        lines.append(f"| {r['held_out']} | {f(r['skeleton_reprojection_px_median'], 1)} | "
                     f"{f(r['iou_fitted'])} | {f(r.get('iou_deformed'))} | "
                     f"{f(r['keypoint_px_median'], 1)} / {f(r['keypoint_px_mean'], 1)} | "
                     f"{f(r['cpu_s'].get('body fit'), 0)} |")
    mean = {k: float(np.mean([r[k] for r in rows if r.get(k) is not None]))
            if any(r.get(k) is not None for r in rows) else None
            for k in ("skeleton_reprojection_px_median", "iou_fitted", "iou_deformed",
                      "keypoint_px_mean")}
    med = float(np.median([r["keypoint_px_median"] for r in rows]))
    lines.append(f"| mean | {f(mean['skeleton_reprojection_px_median'], 1)} | "
                 f"{f(mean['iou_fitted'])} | {f(mean['iou_deformed'])} | {f(med, 1)} / "
                 f"{f(mean['keypoint_px_mean'], 1)} | |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m worker.bench.multiview_loo",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("capture", type=Path)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--held-out", type=int, nargs="*", default=None,
                    help="view indices to hold out (default: every view in turn)")
    ap.add_argument("--no-deformation", action="store_true")
    ap.add_argument("--synchronize", action="store_true",
                    help="the job's synchronize option (find each view's frame offset)")
    ap.add_argument("--cache", type=Path, default=None,
                    help="folder keeping the ingest and perception results between runs")
    ap.add_argument("--calibration", action="store_true",
                    help="only the calibration report (`calibration_report`), no fits")
    a = ap.parse_args(argv)
    settings = get_settings()
    state, prep = prepare(a.capture, a.frames, settings, a.out, a.cache,
                          a.synchronize)
    if a.calibration:
        rep = calibration_report(state)
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "calibration.json").write_text(json.dumps(rep, indent=1))
        print(json.dumps(rep, indent=1))
        return 0
    names = need(state.views, "views").names
    rows = []
    for h in a.held_out if a.held_out is not None else range(len(names)):
        rows.append(run_held_out(state, h, settings, a.out, a.capture, not a.no_deformation))
        print(json.dumps(rows[-1]), flush=True)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "loo.json").write_text(json.dumps({"rows": rows, "prepare": prep.get("stages")},
                                               indent=1, default=str))
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
