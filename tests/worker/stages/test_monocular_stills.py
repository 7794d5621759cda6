"""Photos around a person: judged by their count and how far round they go, never by a
frame rate; the avatar, texture and metrics as for a video, standing in its rest pose."""

from __future__ import annotations

import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from api_schemas.errors import DoppelError
from api_schemas.jobs import MonocularOptions
from doppel.media import Frames
from doppel.settings import Settings
from tests.helpers.clips import gif_frames
from tests.helpers.reporters import Quiet
from worker.context import JobContext
from worker.export.gltf import read_glb
from worker.pipeline import run_pipeline

pytestmark = pytest.mark.real


class Files(Quiet):
    """Keeps the artifacts in a directory."""

    def __init__(self, out: Path) -> None:
        self.out = out

    def artifact(self, name: str, path: Path, media_type: str) -> None:
        (self.out / name).write_bytes(Path(path).read_bytes())


def stills(tmp_path: Path, n: int, turn: float = 1.0) -> list[Path]:
    """`n` frames of the real self-rotation clip, evenly spaced over `turn` of it (its 53
    frames are one turn), written as JPEG photos."""
    frames = gif_frames()
    pick = np.linspace(0, (len(frames) - 1) * turn, n, endpoint=turn < 1.0).round()
    out = []
    for k, i in enumerate(pick.astype(int)):
        p = tmp_path / f"photo_{k + 1}.jpg"
        cv2.imwrite(str(p), cv2.cvtColor(frames[i], cv2.COLOR_RGB2BGR))
        out.append(p)
    return out


def zipped(paths: list[Path], dst: Path) -> Path:
    with zipfile.ZipFile(dst, "w") as z:
        for p in paths:
            z.write(p, p.name)
    return dst


def run(inputs: list[Path], out: Path, **options) -> JobContext:
    out.mkdir(exist_ok=True)
    ctx = JobContext("t", MonocularOptions(**options), inputs, out / "work", Settings(),
                     Files(out))
    (out / "work").mkdir()
    run_pipeline(ctx)
    return ctx


def test_a_zip_of_photos_has_no_frame_rate_and_needs_six(tmp_path):
    few = zipped(stills(tmp_path, 5), tmp_path / "few.zip")
    with pytest.raises(DoppelError) as e:
        run([few], tmp_path / "a", until="ingest")
    assert e.value.code == "too_few_stills" and "5 photos" in e.value.info.message
    ctx = run([zipped(stills(tmp_path, 8), tmp_path / "eight.zip")], tmp_path / "b",
              until="ingest")
    assert ctx.metrics["input"]["stills"] and ctx.metrics["input"]["frames_sampled"] == 8
    # the same 8 frames said to be a video at 30 fps are 0.27 s of one
    with pytest.raises(DoppelError) as e:
        run([tmp_path / "eight.zip"], tmp_path / "c", until="ingest", fps=30)
    assert e.value.code == "video_too_short"
    ok = run([tmp_path / "eight.zip"], tmp_path / "d", until="ingest", fps=4)
    assert not ok.metrics["input"]["stills"] and ok.metrics["input"]["duration_s"] == 2.0


def test_eight_photos_around_a_person_are_fitted_without_motion(tmp_path):
    ctx = run(stills(tmp_path, 8), tmp_path / "o", until="body fit")
    fit = ctx.metrics["body_fit"]
    assert ctx.metrics["input"]["stills"] and fit["frames_used"] == 8
    assert fit["coverage_deg"] >= 270, fit["root_yaw_deg"]  # 8 photos 45 degrees apart
    assert not any("degrees around" in w for w in ctx.warnings)
    assert fit["joint_jitter_mm_per_frame"] is None
    print("coverage of 8 photos of the real turn:", fit["coverage_deg"], fit["root_yaw_deg"])


def test_photos_make_an_avatar_in_its_rest_pose(tmp_path):
    """The export of a state whose frames are photos: avatar.glb without animation."""
    from dataclasses import replace

    from tests.helpers.avatars import synthetic_avatar
    from worker.stages import export
    from worker.stages.monocular import MonocularState

    av = synthetic_avatar()
    h, w = av.camera.height, av.camera.width
    photos = Frames([np.zeros((h, w, 3), np.uint8)] * av.num_frames, np.arange(av.num_frames),
                    1.0, 1.0, (w, h), 1.0, av.num_frames, stills=True)
    out = tmp_path / "o"
    out.mkdir()
    ctx = JobContext("t", MonocularOptions(), [], tmp_path, Settings(), Files(out))
    state = MonocularState(MonocularOptions(), frames=photos, avatar=av)
    export.run(ctx, state)
    doc, _ = read_glb(out / "avatar.glb")
    assert "animations" not in doc and doc["skins"] and len(doc["nodes"]) > 100
    export.run(ctx, replace(state, frames=replace(photos, stills=False)))
    assert read_glb(out / "avatar.glb")[0]["animations"]  # a video's avatar moves
