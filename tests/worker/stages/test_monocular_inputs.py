"""The monocular job's bad inputs fail fast with their own codes, or warn."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from api_schemas.errors import DoppelError
from api_schemas.jobs import MonocularOptions
from cli.console import ConsoleReporter
from doppel.settings import Settings
from tests.helpers.clips import gif_frames, write_video
from tests.servers import REAL
from worker.context import JobContext
from worker.pipeline import run_pipeline
from worker.stages.monocular import MonocularState

pytestmark = pytest.mark.real


def run_until_perception(path: Path, out: Path) -> tuple[JobContext, MonocularState]:
    out.mkdir(exist_ok=True)
    ctx = JobContext("t", MonocularOptions(until="perception"), [path], out, Settings(),
                     ConsoleReporter(out))
    return ctx, run_pipeline(ctx)


def test_a_person_never_fully_in_view(tmp_path):
    frames = [f[:300] for f in gif_frames()]  # the legs are cut off in every frame
    clip = write_video(tmp_path / "upper.mp4", frames)
    with pytest.raises(DoppelError) as e:
        run_until_perception(clip, tmp_path / "o")
    assert e.value.code == "person_not_in_view" and "head to feet" in e.value.info.hint


def test_extreme_blur(tmp_path):
    frames = [cv2.GaussianBlur(f, (0, 0), 12) for f in gif_frames()]
    clip = write_video(tmp_path / "blur.mp4", frames)
    with pytest.raises(DoppelError) as e:
        run_until_perception(clip, tmp_path / "o")
    assert e.value.code == "too_blurry"


def test_several_people_keep_one_and_warn(tmp_path):
    ctx, _ = run_until_perception(REAL / "clips_3dpw" / "multi_person_demo.mp4",
                                  tmp_path / "o")
    crowd = [w for w in ctx.warnings if "several people" in w]
    assert crowd and "multi_person" in crowd[0], ctx.warnings  # points to the kind for them
    assert ctx.metrics["perception"]["probes_with_another_person"] >= 2


def test_one_person_gives_no_crowd_warning(tmp_path):
    ctx, state = run_until_perception(REAL / "self_rotation_iper" / "input.gif", tmp_path / "o")
    assert not any("several people" in w for w in ctx.warnings)
    assert ctx.metrics["perception"]["frames_fully_in_view"] >= 50  # 51: a hand hidden twice
    assert np.isfinite(state.perception.landmarks).all()
