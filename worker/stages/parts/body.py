"""The body video's fit, shape and refinement stages: the monocular job's own
(`worker.stages.monocular.bodyfit`, `.shape`, `.refine`) run on the parts job's body
video; without a body video (a head alone) they have nothing to do and say so in
``metrics["parts"]["skipped"]``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

from worker.context import JobContext
from worker.stages.monocular import bodyfit as mono_fit
from worker.stages.monocular import refine as mono_refine
from worker.stages.monocular import shape as mono_shape
from worker.stages.monocular.state import MonocularState
from worker.stages.parts.state import PartsState


def _on_body(step: Callable[[JobContext, MonocularState], MonocularState], name: str
             ) -> Callable[[JobContext, PartsState], PartsState]:
    def run(ctx: JobContext, state: PartsState) -> PartsState:
        if state.body is None:
            ctx.metrics.setdefault("parts", {}).setdefault("skipped", []).append(name)
            return state
        return replace(state, body=step(ctx, state.body))

    run.__doc__ = f"The monocular {name} stage on the body video."
    return run


fit = _on_body(mono_fit.run, "body fit")
shape = _on_body(mono_shape.run, "consensus shape")
refine = _on_body(mono_refine.run, "frame refinement")
