"""The pipelines: every kind's stages as api_schemas names them, plans that honour the
switches and ``until``, and the one loop that runs stages and threads their state."""

from __future__ import annotations

from dataclasses import dataclass, replace

import pytest
from pydantic import ValidationError

from api_schemas.jobs import MonocularOptions, MultiviewOptions
from api_schemas.kinds import AVAILABLE_KINDS, STAGES
from doppel.settings import Settings
from worker.context import JobContext, Reporter
from worker.pipeline import PIPELINES, Stage, run_stages


def test_every_available_kind_has_its_stages_in_order():
    assert set(PIPELINES) == set(AVAILABLE_KINDS)
    for kind, pipe in PIPELINES.items():
        assert [(s.name, s.switch) for s in pipe.stages] == \
            [(s.name, s.switch) for s in STAGES[kind]]
        assert all(s.weight > 0 for s in pipe.stages)


def test_plans_leave_out_switched_off_stages_and_stop_at_until():
    mono = PIPELINES["monocular"]
    assert [s.name for s in mono.plan(MonocularOptions(until="perception"))] == \
        ["ingest", "perception"]
    names = [s.name for s in mono.plan(MonocularOptions(consensus_shape=False))]
    assert "consensus shape" not in names and names[-1] == "export"
    mv = [s.name for s in PIPELINES["multiview"].plan(MultiviewOptions())]
    assert "synchronization" not in mv  # opt-in
    assert "synchronization" in [s.name for s in PIPELINES["multiview"].plan(
        MultiviewOptions(synchronize=True))]
    with pytest.raises(ValidationError, match="switched off"):
        MultiviewOptions(until="deformation", deformation=False)


class Log(Reporter):
    def __init__(self) -> None:
        self.done: list[str] = []
        self.stages: list[str] = []

    def progress(self, stage, stage_progress, progress, eta_s) -> None:
        self.stages.append(stage)

    def artifact(self, name, path, media_type) -> None:
        raise AssertionError("no artifacts here")

    def stage_done(self, stage, wall_s) -> None:
        self.done.append(stage)


@dataclass(frozen=True)
class Count:
    n: int = 0


def test_run_stages_threads_the_state_and_times_each_stage(tmp_path):
    def add(k: int):
        return lambda ctx, st: replace(st, n=st.n + k)

    stages = [Stage("one", add(1), 1.0), Stage("two", add(10), 3.0)]
    log = Log()
    ctx = JobContext("t", MonocularOptions(), [], tmp_path, Settings(), log,
                     plan=[("zero", 1.0), ("one", 1.0), ("two", 3.0)])
    start = Count()
    out = run_stages(ctx, stages, start, first=1)
    assert out == Count(11) and start == Count(0)
    assert set(ctx.metrics["stages"]) == {"one", "two"} and log.done == ["one", "two"]
    assert {"one", "two"} <= set(log.stages) and "zero" not in log.stages
    assert ctx.job_progress(1.0) == 1.0  # the last stage of the plan, done
