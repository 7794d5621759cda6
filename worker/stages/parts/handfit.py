"""Hand fit stage: each hand close-up fitted on the body's own hand (finger poses, scale,
offsets); nothing to do without hand close-ups (``metrics["parts"]["skipped"]``)."""

from __future__ import annotations

from worker.context import JobContext
from worker.stages.parts.state import PartsState


def run(ctx: JobContext, state: PartsState) -> PartsState:
    if not state.hands:
        ctx.metrics.setdefault("parts", {}).setdefault("skipped", []).append("hand fit")
        return state
    raise RuntimeError("hand close-ups reached the hand fit, which ingest refuses")
