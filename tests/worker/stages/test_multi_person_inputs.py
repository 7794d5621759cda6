"""The multi_person job's bad inputs, on real footage up to its perception: one person
gives one avatar and says so; more people than max_people keeps the most prominent and
names how many were left out (nobody in view: tests/service/test_multi_person.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from api_schemas.jobs import MultiPersonOptions
from cli.console import ConsoleReporter
from doppel.settings import Settings
from tests.servers import REAL
from worker.context import JobContext
from worker.pipeline import run_pipeline

pytestmark = pytest.mark.real


def _perception(path: Path, out: Path, **options) -> JobContext:
    out.mkdir(exist_ok=True)
    ctx = JobContext("t", MultiPersonOptions(max_frames=4, until="perception", **options),
                     [path], out, Settings(), ConsoleReporter(out))
    run_pipeline(ctx)
    return ctx


def test_one_person_is_one_avatar_and_a_note(tmp_path):
    ctx = _perception(REAL / "self_rotation_iper" / "input.gif", tmp_path / "o")
    per = ctx.metrics["perception"]
    assert per["people"] == 1 and per["note"] == "one person found: one avatar"
    assert any("only one person" in w for w in ctx.warnings), ctx.warnings


def test_more_people_than_max_people_keeps_the_most_prominent(tmp_path):
    ctx = _perception(REAL / "clips_3dpw" / "multi_person_demo.mp4", tmp_path / "o",
                      max_people=1)
    per = ctx.metrics["perception"]
    assert per["people"] == 1 and per["people_left_out"] == 1, per
    left = [w for w in ctx.warnings if "left out" in w]
    assert left and left[0].startswith("1 more person was seen"), ctx.warnings
    assert not any("only one person" in w for w in ctx.warnings)
