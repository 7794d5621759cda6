"""The bench's single-image case: each photo through the image pipeline, its clothed
surface scored against the true one with seed 001 Table 2's measures (P2S, Chamfer; and
normal consistency), for each clothed-surface method and for the naked fitted body.

Two alignments, both reported: seed 001's (Sec. 4.2.1: ICP registration to the ground
truth; here after scaling by height, `metrics.align_height_rigid`; keys ``*_icp``) and
the stricter seed 000 one the video cases use (height scale + translation only, no
rotation; keys without a suffix). A photo's limbs are checked on the clothed mesh
(`worker.implicit.limbs`; ``limbs_missing``).

The stages up to the body fit run once per photo; each method continues from their state.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import pickle
import shutil
import tempfile
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from api_schemas.jobs import ImageOptions
from api_schemas.kinds import JobKind
from doppel.settings import Settings
from worker.bench.scores import (
    ICP_POINTS,
    SURFACE_SAMPLES,
    GroundTruth,
    joint_scores,
    mesh_scores,
    surface_scores,
)
from worker.context import JobContext
from worker.implicit.limbs import limb_scores
from worker.pipeline import PIPELINES, finish, run_stages
from worker.stages.state import need

METHODS = ("classical", "implicit")
PREFIX = ("ingest", "perception", "body fit")  # shared by the methods


def _reporter(out: Path, label: str):
    from worker.bench.suite import BenchReporter  # the bench's one quiet reporter

    return BenchReporter(out, label)


def _photo_runs(photo: Path, label: str, out: Path, settings: Settings,
                methods: Sequence[str], texture_size: int, until: str | None,
                fits: Path | None = None, focal_px: float | None = None,
                solver: str = "classical", resolution: int | None = None):
    """One photo through the image pipeline: the shared stages once, then each method.
    Yields ("fitted body", shared state, prefix seconds, metrics, warnings) and then per
    method (method, its final state or None, its seconds all in, metrics, warnings or
    the error's last line); a failure of the shared stages yields ("failed", None, 0, {},
    error) and stops. fits: a folder keeping the shared stages' results per photo (a
    pickle), reused when there (to compare methods without refitting on a slow box).
    focal_px: the photo's focal length (source pixels) given to the body fit, else its
    assumed default; solver: the body fit's (`ImageOptions.solver`); resolution: the
    implicit method's (None: its default)."""
    pipe = PIPELINES[JobKind.image]
    n = len(PREFIX)
    base = ImageOptions(texture_size=texture_size, focal_length_px=focal_px, solver=solver)
    wd = Path(tempfile.mkdtemp(prefix="doppel-bench-"))
    ctx = JobContext(label, base, [photo], wd, settings, _reporter(out / "shared", label))
    ctx.plan = [(s.name, s.weight) for s in pipe.stages]
    kept = None if fits is None else fits / f"{label.replace('/', '_')}.pkl"
    try:
        if kept is not None and kept.exists():
            shared, ctx.metrics, ctx.warnings = pickle.loads(kept.read_bytes())
        else:
            shared = run_stages(ctx, pipe.stages[:n], pipe.start(base))
            if kept is not None:
                kept.parent.mkdir(parents=True, exist_ok=True)
                kept.write_bytes(pickle.dumps((shared, ctx.metrics, ctx.warnings)))
    except Exception:  # noqa: BLE001 - a failed run is a row of the table
        yield "failed", None, 0.0, {}, traceback.format_exc().strip().splitlines()[-1]
        return
    finally:
        shutil.rmtree(wd, ignore_errors=True)
    prefix_s = sum(v["wall_s"] for v in ctx.metrics["stages"].values())
    yield "fitted body", shared, prefix_s, ctx.metrics, list(ctx.warnings)
    for method in methods:
        opts = ImageOptions(texture_size=texture_size, method=method, until=until,
                            focal_length_px=focal_px, solver=solver,
                            **({} if resolution is None else {"resolution": resolution}))
        wd = Path(tempfile.mkdtemp(prefix="doppel-bench-"))
        mctx = JobContext(label, opts, [photo], wd, settings,
                          _reporter(out / method, f"{label}/{method}"))
        mctx.metrics = copy.deepcopy(ctx.metrics)
        mctx.warnings = list(ctx.warnings)
        mctx.plan = ctx.plan
        state = dataclasses.replace(shared, options=opts)
        try:
            t0 = time.perf_counter()
            state = run_stages(mctx, pipe.plan(opts)[n:], state, first=n)
            tail = time.perf_counter() - t0
            finish(mctx, prefix_s + tail)  # metrics.json beside the artifacts
        except Exception:  # noqa: BLE001
            yield method, None, 0.0, mctx.metrics, traceback.format_exc().strip().splitlines()[-1]
            continue
        finally:
            shutil.rmtree(wd, ignore_errors=True)
        yield method, state, round(prefix_s + tail, 2), mctx.metrics, list(mctx.warnings)


def _method_row(label: str, method: str, metrics: dict, warnings: list[str]) -> dict:
    row: dict[str, Any] = {"case": label, "method": method, "kind": "image"}
    row["stages_s"] = {k: v["wall_s"] for k, v in metrics["stages"].items()}
    row["peak_rss_mb"] = max(v["peak_rss_mb"] for v in metrics["stages"].values())
    row["warnings"] = warnings
    return row


def run_image_case(case_dir: Path, info: dict, out: Path, settings: Settings,
                   methods: Sequence[str] = METHODS, texture_size: int = 256,
                   surface_samples: int = SURFACE_SAMPLES, until: str | None = None,
                   fits: Path | None = None, true_focal: bool = False,
                   oracle: bool = False, solver: str = "classical",
                   icp_points: int = ICP_POINTS,
                   resolution: int | None = None) -> list[dict[str, Any]]:
    """Every photo of the case through the image pipeline, once per method in `methods`
    (a method whose stage cannot run, e.g. the implicit one without weights, gives a
    failed row), scored. Returns one row per photo and method plus one for the naked
    fitted body ("fitted body"); surface scores in mm (Chamfer and normal consistency over
    `surface_samples` area samples a mesh; each alignment's ICP on at most `icp_points`
    vertices) under both alignments, runtime in s, the limb check.

    until: the methods' last stage (e.g. "clothed shape": no texture or export), all when
    None. fits: see `_photo_runs`. true_focal: the body fit is given the true camera's
    focal length (a diagnostic: what the assumed one costs). solver: the body fit's
    (`ImageOptions.solver`); resolution: the implicit method's (None: its default).
    oracle: two diagnostic rows more a photo that split the error (`_oracle_rows`): the
    true naked body ("true naked body") and the implicit surface grown around it
    ("implicit on the true body")."""
    name = info.get("case", case_dir.name)
    rows: list[dict[str, Any]] = []
    for clip in info["clips"]:
        label = f"{name}/{clip['name']}"
        truth = GroundTruth.load(case_dir, clip)
        naked = None
        for method, state, secs, metrics, extra in _photo_runs(
                case_dir / clip["inputs"][0], label, out / clip["name"], settings, methods,
                texture_size, until, fits,
                float(truth.camera.K[0, 0]) if true_focal else None, solver, resolution):
            if state is None:
                tag = "failed" if method == "failed" else f"{method}: failed"
                rows.append({"case": label, "method": tag, "kind": "image", "error": extra})
                continue
            if method == "fitted body":
                naked = need(state.avatar, "fitted body")
                row = {"case": label, "method": "fitted body", "kind": "image",
                       "runtime_s": secs}
                row |= surface_scores(naked, truth, [0], with_offsets=False,
                                      samples=surface_samples, icp_points=icp_points)
                row |= _icp(surface_scores(naked, truth, [0], with_offsets=False,
                                           samples=surface_samples, rigid=True,
                                           icp_points=icp_points))
                row |= joint_scores(naked, truth)
                rows.append(row)
                if oracle:
                    rows += _oracle_rows(label, state, truth, settings, surface_samples,
                                         icp_points, resolution)
                continue
            av = need(state.avatar, "avatar")
            row = _method_row(label, method, metrics, extra) | {"runtime_s": secs}
            row |= surface_scores(av, truth, [0], samples=surface_samples,
                                  icp_points=icp_points)
            row |= _icp(surface_scores(av, truth, [0], samples=surface_samples, rigid=True,
                                       icp_points=icp_points))
            row |= limb_scores(av, naked)
            rows.append(row)
    (out / "scores.json").parent.mkdir(parents=True, exist_ok=True)
    (out / "scores.json").write_text(json.dumps(rows, indent=1, allow_nan=True))
    return rows


def _oracle_rows(label: str, state: Any, truth: GroundTruth, settings: Settings,
                 samples: int,
                 icp_points: int = ICP_POINTS, resolution: int | None = None
                 ) -> list[dict[str, Any]]:
    """Rows that need the ground truth's naked body, scored as the others: "true naked
    body" (the body alone: what the clothing adds to the error) and "implicit on the true
    body" (the network, `Settings.implicit_weights`, given the true body in the true
    camera instead of the fit, with the photo and its mask: the network's own error).
    state: the photo's state after the body fit; samples, icp_points, resolution: as
    `run_image_case`'s."""
    from worker.implicit import net
    from worker.implicit.reconstruct import body_surface, thin_vertices

    naked = need(state.avatar, "fitted body")
    frames = need(state.frames, "frames")
    mask = need(state.perception, "perception").masks[0]
    bv, bf = truth.mesh(0, naked=True)
    if len(bv) != len(naked.rest_vertices):
        raise ValueError(f"the true body has {len(bv)} vertices, the fitted one "
                         f"{len(naked.rest_vertices)}")
    K = np.array(truth.camera.K, np.float64)
    K[:2] *= frames.scale  # source pixels -> the photo's
    out = []
    t0 = time.perf_counter()
    weights = settings.implicit_weights or net.WEIGHTS
    v, f, *_ = body_surface(net.load(weights), bv, bf, naked.rest_vertices, K, mask,
                            frames.images[0], resolution or ImageOptions().resolution,
                            thin=thin_vertices(naked))
    secs = time.perf_counter() - t0
    for method, (mv, mf), extra in (("true naked body", (bv, bf), {}),
                                    ("implicit on the true body", (v, f),
                                     {"runtime_s": round(secs, 2)})):
        row: dict[str, Any] = {"case": label, "method": method, "kind": "image", **extra}
        for suffix, rigid in (("", False), ("_icp", True)):
            p2s, cd, nc = mesh_scores(mv, mf, truth, 0, samples=samples, rigid=rigid,
                                      icp_points=icp_points)
            row |= {f"p2s_mm{suffix}": p2s, f"chamfer_mm{suffix}": cd,
                    f"normal_consistency{suffix}": nc}
        out.append(row)
    return out


def run_photos(photos: Sequence[Path], out: Path, settings: Settings,
               methods: Sequence[str] = METHODS, texture_size: int = 256,
               fits: Path | None = None) -> list[dict[str, Any]]:
    """Real photos (no ground truth) through the whole image pipeline, once per method:
    per photo and method whether it gave an avatar (error: why not), the silhouette IoU of
    the naked body and of the clothed mesh against the photo's person mask, the pieces the
    cleanup dropped, the limb check, the glTF validator's errors, warnings and runtime.
    Writes ``photos.json`` under `out`. fits: see `_photo_runs`."""
    from worker.implicit.reconstruct import mask_iou

    rows: list[dict[str, Any]] = []
    for photo in photos:
        naked = mask = None
        for method, state, secs, metrics, extra in _photo_runs(
                Path(photo), Path(photo).name, out / Path(photo).stem, settings, methods,
                texture_size, None, fits):
            if state is None:
                rows.append({"case": Path(photo).name, "method": method, "error": extra})
                continue
            if method == "fitted body":
                naked = need(state.avatar, "fitted body")
                mask = need(state.perception, "perception").masks[0]
                rows.append({"case": Path(photo).name, "method": method, "runtime_s": secs,
                             "iou": mask_iou(naked, mask), "warnings": extra})
                continue
            av = need(state.avatar, "avatar")
            val = (metrics.get("export") or {}).get("validation") or {}
            row = _method_row(Path(photo).name, method, metrics, extra)
            row |= {"runtime_s": secs, "iou": mask_iou(av, mask),
                    "dropped_faces": metrics["clothed_shape"].get("dropped_faces", 0),
                    "glb_errors": sum(int(v.get("errors", 1)) for v in val.values()),
                    "glb_validated": bool(val)}
            row |= limb_scores(av, naked)
            rows.append(row)
    out.mkdir(parents=True, exist_ok=True)
    (out / "photos.json").write_text(json.dumps(rows, indent=1, allow_nan=True))
    return rows


def main(argv: list[str] | None = None) -> None:
    """``python -m worker.bench.image PHOTO... --out DIR``: real photos, no ground truth."""
    import argparse

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("photos", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--methods", nargs="*", default=list(METHODS),
                    help="none: the body fits only")
    ap.add_argument("--fits", type=Path, default=None,
                    help="keep (and reuse) each photo's body fit in this folder")
    a = ap.parse_args(argv)
    for r in run_photos(a.photos, a.out, Settings(), a.methods, fits=a.fits):
        keep = ("case", "method", "error", "runtime_s", "iou", "dropped_faces",
                "limbs_missing", "limbs_missing_names", "components", "glb_errors",
                "warnings")
        print(json.dumps({k: r[k] for k in keep if k in r}), flush=True)


def _icp(scores: dict) -> dict:
    """The seed 001 (rigid ICP) surface scores under their ``*_icp`` keys."""
    return {f"{k}_icp": scores[k] for k in ("p2s_mm", "chamfer_mm", "normal_consistency")}


MEANS = ("p2s_mm", "chamfer_mm", "normal_consistency", "p2s_mm_icp", "chamfer_mm_icp",
         "normal_consistency_icp", "runtime_s", "limbs_missing")


def paper_row(case: str) -> dict[str, Any]:
    """Seed 001 Table 2's own numbers (its method with details, on its own data; the unit
    is not stated, read here as cm as PIFu's are, so x10 in mm), beside ours."""
    return {"case": case, "method": "seed 001 Table 2 (its data; cm read)", "kind": "image",
            "p2s_mm_icp": 42.0, "chamfer_mm_icp": 29.9}


def method_means(rows: Sequence[dict[str, Any]], case: str) -> list[dict[str, Any]]:
    """One row per method: the mean of its photos' scores (`MEANS`; limbs_missing: the
    sum over the photos), named `case`."""
    out = []
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == method]
        row: dict[str, Any] = {"case": case, "method": method, "kind": "image",
                               "photos": len(mine)}
        for k in MEANS:
            vals = [r[k] for r in mine if isinstance(r.get(k), int | float)]
            if vals:
                row[k] = float(np.sum(vals) if k == "limbs_missing" else np.mean(vals))
        out.append(row)
    return out


if __name__ == "__main__":
    main()
