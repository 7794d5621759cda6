"""The image job's bad inputs fail fast with their own codes; a WebP photo is accepted."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from api_schemas.errors import DoppelError
from api_schemas.jobs import ImageOptions
from cli.console import ConsoleReporter
from doppel.settings import Settings
from tests.servers import REAL
from worker.context import JobContext
from worker.pipeline import run_pipeline
from worker.stages.image import ImageState

STANDING = REAL / "photos_icon" / "slack_trial2-000150.png"  # one person, whole, 512x512
real = pytest.mark.real


def run_until(path: Path, out: Path, until: str = "perception") -> tuple[JobContext, ImageState]:
    out.mkdir(exist_ok=True)
    ctx = JobContext("t", ImageOptions(until=until), [path], out, Settings(),
                     ConsoleReporter(out))
    return ctx, run_pipeline(ctx)


def _code(path: Path, out: Path, until: str = "perception") -> str:
    with pytest.raises(DoppelError) as e:
        run_until(path, out, until)
    return e.value.code


def test_a_photo_under_256_px_is_too_small(tmp_path):
    path = tmp_path / "small.png"
    cv2.imwrite(str(path), np.random.default_rng(0).integers(0, 255, (255, 600, 3), np.uint8))
    assert _code(path, tmp_path / "o", until="ingest") == "image_too_small"


def test_a_photo_of_nobody(tmp_path):
    y, x = np.mgrid[:480, :640]
    img = np.stack([x % 256, y % 256, (x + y) % 256], -1).astype(np.uint8)  # a gradient
    path = tmp_path / "nobody.jpg"
    cv2.imwrite(str(path), img)
    assert _code(path, tmp_path / "o") == "no_person"


@real
def test_a_body_cut_by_the_border(tmp_path):
    img = cv2.imread(str(STANDING))
    path = tmp_path / "upper.png"
    cv2.imwrite(str(path), img[:300])  # cut above the knees
    assert _code(path, tmp_path / "o") == "person_not_in_view"


@real
def test_a_webp_photo_of_one_person(tmp_path):
    path = tmp_path / "standing.webp"
    cv2.imwrite(str(path), cv2.imread(str(STANDING)), [cv2.IMWRITE_WEBP_QUALITY, 90])
    ctx, state = run_until(path, tmp_path / "o")
    assert ctx.metrics["input"]["media_type"] == "image/webp"
    assert state.perception.found.tolist() == [True]
    assert ctx.metrics["perception"]["visible_landmarks"] >= 30
    assert not ctx.metrics["perception"]["another_person"] and not ctx.warnings


@real
def test_somebody_upside_down_in_a_tree_is_one_person_and_two_side_by_side_are_two(tmp_path):
    # the painted-out person's ghost on this photo once passed for a second person
    tree = REAL / "photos_icon" / "959c4c726a69901ce71b93a9242ed900.png"
    ctx, _ = run_until(tree, tmp_path / "tree")
    assert not ctx.metrics["perception"]["another_person"], ctx.warnings
    img = cv2.imread(str(STANDING))
    path = tmp_path / "two.png"
    cv2.imwrite(str(path), np.concatenate([img, img[:, ::-1]], 1))  # a second, mirrored
    ctx, _ = run_until(path, tmp_path / "two")
    assert ctx.metrics["perception"]["another_person"]
    assert any("several people" in w for w in ctx.warnings)
