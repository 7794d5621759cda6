"""Which code runs each stage of each kind of job, and the loop that runs them.

The kinds, their stages' names and the options that switch stages off are
`api_schemas.kinds.STAGES` (what the API and the worker agree on); here each named stage
gets its function and its share of the job's time. A stage is a function
``run(ctx, state) -> state``: it reads what earlier stages left in its kind's typed state
(`worker.stages.<kind>.state`) and returns the state with its own results added.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from api_schemas.jobs import JobOptions
from api_schemas.kinds import STAGES, JobKind
from worker.context import JobContext
from worker.parallel import cpu_seconds
from worker.profiling import measure
from worker.stages import image, monocular, multi_person, multiview, parts

S = TypeVar("S")


@dataclass(frozen=True)
class Stage(Generic[S]):
    """name: as in `api_schemas.kinds.STAGES`; run: the stage's function; weight: its
    rough share of the job's wall time (whole-job progress and ETA); switch: the boolean
    option that turns it off, if any."""

    name: str
    run: Callable[[JobContext, S], S]
    weight: float
    switch: str | None = None

    def enabled(self, options: JobOptions) -> bool:
        return self.switch is None or bool(getattr(options, self.switch))


@dataclass(frozen=True)
class Pipeline(Generic[S]):
    """A kind's stages in order, and how its state begins (from the job's options)."""

    kind: JobKind
    stages: tuple[Stage[S], ...]
    start: Callable[[Any], S]

    def plan(self, options: JobOptions) -> tuple[Stage[S], ...]:
        """The stages a job with these options runs: the enabled ones, up to and including
        ``options.until`` when set (the options model has checked that it runs)."""
        stages = tuple(s for s in self.stages if s.enabled(options))
        until = getattr(options, "until", None)
        if until:
            names = [s.name for s in stages]
            stages = stages[: names.index(until) + 1]
        return stages


def _pipeline(kind: JobKind, start: Callable[[Any], S],
              steps: dict[str, tuple[Callable[[JobContext, S], S], float]]) -> Pipeline[S]:
    """The pipeline of `kind` from its stage functions and weights by name; the names must
    be exactly the kind's in `api_schemas.kinds.STAGES`, whose order and switches win."""
    specs = STAGES[kind]
    if [s.name for s in specs] != list(steps):
        raise RuntimeError(f"{kind} stages {list(steps)} differ from api_schemas "
                           f"{[s.name for s in specs]}")
    return Pipeline(kind, tuple(Stage(s.name, *steps[s.name], switch=s.switch)
                                for s in specs), start)


PIPELINES: dict[JobKind, Pipeline[Any]] = {
    JobKind.monocular: _pipeline(JobKind.monocular, monocular.MonocularState, {
        # shares of the self-rotation clip's 210 s on the shared 2-core box (body fit 38 %,
        # refinement 27 %, consensus 19 %, export 11 %, texture 4 %, perception 1 %),
        # perception raised for longer, larger clips
        "ingest": (monocular.ingest.run, 0.01),
        "perception": (monocular.perception.run, 0.04),
        "body fit": (monocular.bodyfit.run, 0.37),
        "consensus shape": (monocular.shape.run, 0.19),
        "frame refinement": (monocular.refine.run, 0.25),
        "wrinkles": (monocular.wrinkles.run, 0.1),
        "texture": (monocular.texture.run, 0.04),
        "export": (monocular.export.run, 0.10),
    }),
    JobKind.multiview: _pipeline(JobKind.multiview, multiview.MultiviewState, {
        "ingest": (multiview.ingest.run, 0.05),
        "synchronization": (multiview.synchronize.run, 0.2),
        "perception": (multiview.perception.run, 0.2),
        "triangulation": (multiview.triangulate.run, 0.03),
        "body fit": (multiview.bodyfit.run, 0.3),
        "deformation": (multiview.deform.run, 0.2),
        "texture": (multiview.texture.run, 0.1),
        "export": (multiview.export.run, 0.1),
    }),
    JobKind.parts: _pipeline(JobKind.parts, parts.PartsState, {
        "ingest": (parts.ingest.run, 0.02),
        "perception": (parts.perception.run, 0.08),
        "body fit": (parts.body.fit, 0.3),
        "consensus shape": (parts.body.shape, 0.15),
        "frame refinement": (parts.body.refine, 0.15),
        "head fit": (parts.headfit.run, 0.06),
        "hand fit": (parts.handfit.run, 0.06),
        "fusion": (parts.fusion.run, 0.02),
        "texture": (parts.texture.run, 0.1),
        "export": (parts.export.run, 0.06),
    }),
    JobKind.multi_person: _pipeline(JobKind.multi_person, multi_person.MultiPersonState, {
        "ingest": (multi_person.ingest.run, 0.02),
        "perception": (multi_person.perception.run, 0.12),
        "body fit": (multi_person.bodyfit.run, 0.4),
        "instance masks": (multi_person.instances.run, 0.06),
        "consensus shape": (multi_person.shape.run, 0.25),
        "texture": (multi_person.texture.run, 0.08),
        "export": (multi_person.export.run, 0.07),
    }),
    JobKind.image: _pipeline(JobKind.image, image.ImageState, {
        "ingest": (image.ingest.run, 0.02),
        "perception": (image.perception.run, 0.1),
        "body fit": (image.bodyfit.run, 0.3),
        "clothed shape": (image.shape.run, 0.25),
        "texture": (image.texture.run, 0.13),
        "export": (image.export.run, 0.2),
    }),
}


def run_stages(ctx: JobContext, stages: Sequence[Stage[S]], state: S, first: int = 0) -> S:
    """Run `stages` in order from `state`, timing each into ``ctx.metrics["stages"]``;
    returns the last stage's state. first: the index of ``stages[0]`` in ``ctx.plan``
    (a run that continues a plan another run began, as the benchmark's variants do)."""
    timings = ctx.metrics.setdefault("stages", {})
    for i, stage in enumerate(stages):
        ctx.begin_stage(first + i)
        cpu0 = cpu_seconds()  # CPU seconds too (workers included): wall time swings on a
        # shared box
        with measure() as m:
            state = stage.run(ctx, state)
        timings[stage.name] = {"wall_s": round(m.wall_s, 3),
                               "cpu_s": round(cpu_seconds() - cpu0, 3),
                               "peak_rss_mb": round(m.peak_rss_mb, 1)}
        ctx.reporter.stage_done(stage.name, m.wall_s)
        ctx.progress(1.0, force=True)
    return state


def finish(ctx: JobContext, wall_s: float) -> None:
    """Close the job's metrics (total wall time, warnings, device) and publish
    ``metrics.json``."""
    ctx.metrics["total_wall_s"] = round(wall_s, 3)
    ctx.metrics["warnings"] = list(ctx.warnings)
    ctx.metrics["device"] = ctx.device
    ctx.publish_json("metrics.json", ctx.metrics)


def run_pipeline(ctx: JobContext) -> Any:
    """Run every stage the job's options ask for, in order; then publish ``metrics.json``.
    Returns the final state (its kind's state dataclass)."""
    pipe = PIPELINES[JobKind(ctx.options.kind)]
    stages = pipe.plan(ctx.options)
    ctx.plan = [(s.name, s.weight) for s in stages]
    t0 = time.perf_counter()
    state = run_stages(ctx, stages, pipe.start(ctx.options))
    finish(ctx, time.perf_counter() - t0)
    return state
