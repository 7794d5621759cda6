"""Which stages each kind of job runs, with each stage's share of the job's time.

Kinds not listed here are not available yet: the API refuses them with
``kind_not_available`` rather than queueing work that cannot run.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable
from dataclasses import dataclass

from worker.context import JobContext
from worker.profiling import measure


@dataclass(frozen=True)
class Stage:
    """name: shown as the job's stage; module: `worker.stages.<module>` with ``run(ctx)``;
    weight: its rough share of the job's wall time, for whole-job progress; switch: the
    boolean job option that turns the stage off, if any (for ablations and quick runs)."""

    name: str
    module: str
    weight: float
    switch: str | None = None

    def enabled(self, options: object) -> bool:
        return self.switch is None or bool(getattr(options, self.switch, True))

    def load(self) -> Callable[[JobContext], None]:
        return importlib.import_module(f"worker.stages.{self.module}").run


PIPELINES: dict[str, tuple[Stage, ...]] = {
    "monocular": (
        Stage("ingest", "ingest", 0.02),
        Stage("perception", "perception", 0.08),
        Stage("body fit", "bodyfit", 0.35),
        Stage("consensus shape", "shape", 0.2, switch="consensus_shape"),
        Stage("frame refinement", "refine", 0.25, switch="frame_refinement"),
        Stage("texture", "texture", 0.06),
        Stage("export", "export", 0.04),
    ),
    "multiview": (
        Stage("ingest", "multiview_ingest", 0.05),
        Stage("synchronization", "synchronize", 0.2, switch="synchronize"),
        Stage("perception", "multiview_perception", 0.2),
        Stage("triangulation", "triangulate", 0.03),
        Stage("body fit", "multiview_fit", 0.3),
        Stage("deformation", "deform", 0.2, switch="deformation"),
        Stage("texture", "multiview_texture", 0.1),
        Stage("export", "export", 0.1),
    ),
}

AVAILABLE_KINDS = frozenset(PIPELINES)


def run_pipeline(ctx: JobContext, kind: str) -> None:
    """Run every stage of `kind` in order, timing each; then publish ``metrics.json``."""
    stages = [s for s in PIPELINES[kind] if s.enabled(ctx.options)]
    until = getattr(ctx.options, "until", None)
    if until:
        names = [s.name for s in stages]
        if until not in names:
            from api_schemas.errors import DoppelError, ErrorCode

            raise DoppelError(ErrorCode.invalid_options, f"no stage {until!r} in a {kind} job",
                              f"stages: {', '.join(names)}", field="options.until")
        stages = stages[: names.index(until) + 1]
    ctx._stage_weights = [(s.name, s.weight) for s in stages]
    timings = ctx.metrics.setdefault("stages", {})
    t0 = time.perf_counter()
    for i, stage in enumerate(stages):
        fn = stage.load()
        ctx.begin_stage(i)
        with measure() as m:
            fn(ctx)
        timings[stage.name] = {"wall_s": round(m.wall_s, 3), "peak_rss_mb": round(m.peak_rss_mb, 1)}
        ctx.reporter.stage_done(stage.name, m.wall_s)
        ctx.progress(1.0, force=True)
    ctx.metrics["total_wall_s"] = round(time.perf_counter() - t0, 3)
    ctx.metrics["warnings"] = list(ctx.warnings)
    ctx.metrics["device"] = ctx.device
    ctx.publish_json("metrics.json", ctx.metrics)
