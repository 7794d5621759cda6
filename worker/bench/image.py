"""The bench's single-image case: each photo through the image pipeline, its clothed
surface scored against the true one with seed 001 Table 2's measures (P2S, Chamfer; and
normal consistency), for each clothed-surface method and for the naked fitted body.

The stages up to the body fit run once per photo; each method continues from their state.
"""

from __future__ import annotations

import copy
import dataclasses
import json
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
from worker.bench.scores import SURFACE_SAMPLES, GroundTruth, joint_scores, surface_scores
from worker.context import JobContext
from worker.pipeline import PIPELINES, finish, run_stages
from worker.stages.state import need

METHODS = ("classical", "implicit")
PREFIX = ("ingest", "perception", "body fit")  # shared by the methods


def _reporter(out: Path, label: str):
    from worker.bench.suite import BenchReporter  # the bench's one quiet reporter

    return BenchReporter(out, label)


def run_image_case(case_dir: Path, info: dict, out: Path, settings: Settings,
                   methods: Sequence[str] = METHODS, texture_size: int = 256,
                   surface_samples: int = SURFACE_SAMPLES, until: str | None = None
                   ) -> list[dict[str, Any]]:
    """Every photo of the case through the image pipeline, once per method in `methods`
    (a method whose stage cannot run, e.g. the implicit one without weights, gives a
    failed row), scored. Returns one row per photo and method plus one for the naked
    fitted body ("fitted body"); surface scores in mm (Chamfer and normal consistency over
    `surface_samples` area samples a mesh), runtime in s. until: the methods' last stage
    (e.g. "clothed shape": no texture or export), all when None."""
    name = info.get("case", case_dir.name)
    pipe = PIPELINES[JobKind.image]
    n = len(PREFIX)
    rows: list[dict[str, Any]] = []
    for clip in info["clips"]:
        label = f"{name}/{clip['name']}"
        truth = GroundTruth.load(case_dir, clip)
        inp = [case_dir / clip["inputs"][0]]
        base = ImageOptions(texture_size=texture_size)
        wd = Path(tempfile.mkdtemp(prefix="doppel-bench-"))
        ctx = JobContext(label, base, inp, wd, settings,
                         _reporter(out / clip["name"] / "shared", label))
        ctx.plan = [(s.name, s.weight) for s in pipe.stages]
        try:
            shared = run_stages(ctx, pipe.stages[:n], pipe.start(base))
        except Exception:  # noqa: BLE001 - a failed run is a row of the table
            rows.append({"case": label, "method": "failed", "kind": "image",
                         "error": traceback.format_exc().strip().splitlines()[-1]})
            continue
        finally:
            shutil.rmtree(wd, ignore_errors=True)
        naked = need(shared.avatar, "fitted body")
        prefix_s = sum(v["wall_s"] for v in ctx.metrics["stages"].values())
        row = {"case": label, "method": "fitted body", "kind": "image",
               "runtime_s": prefix_s}
        row |= surface_scores(naked, truth, [0], with_offsets=False, samples=surface_samples)
        row |= joint_scores(naked, truth)
        rows.append(row)
        for method in methods:
            opts = ImageOptions(texture_size=texture_size, method=method, until=until)
            wd = Path(tempfile.mkdtemp(prefix="doppel-bench-"))
            mctx = JobContext(label, opts, inp, wd, settings,
                              _reporter(out / clip["name"] / method, f"{label}/{method}"))
            mctx.metrics = copy.deepcopy(ctx.metrics)
            mctx.plan = ctx.plan
            state = dataclasses.replace(shared, options=opts)
            try:
                t0 = time.perf_counter()
                state = run_stages(mctx, pipe.plan(opts)[n:], state, first=n)
                tail = time.perf_counter() - t0
                finish(mctx, prefix_s + tail)  # metrics.json beside the artifacts
            except Exception:  # noqa: BLE001
                err = traceback.format_exc().strip().splitlines()[-1]
                rows.append({"case": label, "method": f"{method}: failed", "kind": "image",
                             "error": err})
                continue
            finally:
                shutil.rmtree(wd, ignore_errors=True)
            av = need(state.avatar, "avatar")
            s = {"case": label, "method": method, "kind": "image",
                 "runtime_s": round(prefix_s + tail, 2)}
            s |= surface_scores(av, truth, [0], samples=surface_samples)
            s["stages_s"] = {k: v["wall_s"] for k, v in mctx.metrics["stages"].items()}
            s["peak_rss_mb"] = max(v["peak_rss_mb"] for v in mctx.metrics["stages"].values())
            s["warnings"] = list(mctx.warnings)
            rows.append(s)
    (out / "scores.json").parent.mkdir(parents=True, exist_ok=True)
    (out / "scores.json").write_text(json.dumps(rows, indent=1, allow_nan=True))
    return rows


def method_means(rows: Sequence[dict[str, Any]], case: str) -> list[dict[str, Any]]:
    """One row per method: the mean of its photos' scores (p2s_mm, chamfer_mm,
    normal_consistency, runtime_s), named `case`."""
    out = []
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == method]
        row: dict[str, Any] = {"case": case, "method": method, "kind": "image",
                               "photos": len(mine)}
        for k in ("p2s_mm", "chamfer_mm", "normal_consistency", "runtime_s"):
            vals = [r[k] for r in mine if isinstance(r.get(k), int | float)]
            if vals:
                row[k] = float(np.mean(vals))
        out.append(row)
    return out
