"""Multi-view ingest: the upload layouts (a zip of frame folders + calibration, several
files), camera matching, undistortion and padding to one size."""

from __future__ import annotations

import json
import zipfile

import cv2
import numpy as np
import pytest

from api_schemas.errors import DoppelError, ErrorCode
from api_schemas.jobs import MultiviewOptions
from doppel.settings import Settings
from tests.helpers.clips import write_video
from tests.helpers.reporters import Quiet
from tests.helpers.rigs import ring
from worker.bench.generate import cameras_json
from worker.context import JobContext
from worker.stages.multiview import ingest
from worker.stages.multiview.state import MultiviewState, Views


def _ctx(tmp_path, inputs, **opts) -> JobContext:
    ctx = JobContext("t", MultiviewOptions(**opts), inputs, tmp_path / "work", Settings(),
                     Quiet())
    ctx.workdir.mkdir(parents=True)
    ctx.plan = [("ingest", 1.0)]
    return ctx


def _ingest(ctx: JobContext) -> Views:
    """The ingest stage's views for the context's upload and options."""
    return ingest.run(ctx, MultiviewState(ctx.options)).views


def _calib(tmp_path, sizes, dist=None):
    doc = cameras_json(ring(len(sizes)))
    for c, (w, h) in zip(doc["cameras"], sizes, strict=True):
        c["width"], c["height"] = w, h
        c["K"] = [[90.0, 0, (w - 1) / 2], [0, 90.0, (h - 1) / 2], [0, 0, 1]]
    if dist:
        doc["cameras"][0]["dist"] = dist
    p = tmp_path / "calib.json"
    p.write_text(json.dumps(doc))
    return p


def test_zip_of_frame_folders_with_calibration(tmp_path):
    rng = np.random.default_rng(0)
    sizes = [(128, 96), (120, 96), (128, 96)]
    up = tmp_path / "capture.zip"
    with zipfile.ZipFile(up, "w") as z:
        for i, (w, h) in enumerate(sizes):
            for f in range(12):
                ok, png = cv2.imencode(".png", rng.integers(0, 255, (h, w, 3), np.uint8))
                z.writestr(f"capture/cam{i:02d}/frame_{f:03d}.png", png.tobytes())
        z.write(_calib(tmp_path, sizes, dist=[0.3, 0.0, 0.0, 0.0, 0.0]),
                "capture/calibration.json")
    views = _ingest(_ctx(tmp_path, [up], max_frames=6, held_out_view=2))
    assert views.names == ["cam00", "cam01", "cam02"]
    assert views.fit.tolist() == [True, True, False]
    frames = views.frames
    assert all(len(f.images) == 6 for f in frames)
    assert all(im.shape == (96, 128, 3) for f in frames for im in f.images)
    assert all((c.width, c.height) == (128, 96) for c in views.cameras)
    # view 1 was 120 px wide: padded with black at the right, K unchanged
    assert not frames[1].images[0][:, 120:].any()
    # view 0 was undistorted (pincushion: its corners come from outside), view 2 was not
    assert not frames[0].images[0][0, 0].any() and frames[2].images[0][0, 0].any()
    assert [c["name"] for c in views.records] == ["cam00", "cam01", "cam02"]


def test_several_files_and_their_errors(tmp_path):
    rng = np.random.default_rng(1)
    vids = [write_video(tmp_path / f"clip_cam{i:02d}.mp4",
                        [rng.integers(0, 255, (96, 128, 3), np.uint8) for _ in range(20)])
            for i in range(2)]
    views = _ingest(_ctx(tmp_path, [*vids, _calib(tmp_path, [(128, 96)] * 2)], max_frames=5))
    assert views.names == ["clip_cam00", "clip_cam01"]
    with pytest.raises(DoppelError) as e:
        _ingest(_ctx(tmp_path / "b", [*vids, _calib(tmp_path, [(640, 480)] * 2)]))
    assert e.value.code == ErrorCode.inconsistent_calibration
    with pytest.raises(DoppelError) as e:
        _ingest(_ctx(tmp_path / "c", [*vids, _calib(tmp_path, [(128, 96)] * 2)],
                     held_out_view=1))
    assert e.value.code == ErrorCode.invalid_options


def test_views_that_would_not_fit_the_memory_budget_are_sampled_sparser(tmp_path):
    rng = np.random.default_rng(2)
    vids = [write_video(tmp_path / f"cam{i:02d}.mp4",
                        [rng.integers(0, 255, (96, 128, 3), np.uint8) for _ in range(20)])
            for i in range(2)]
    # 2 views x 128 x 96 px x 8 bytes = 0.1875 MiB a frame: 1 MiB holds 5 frames a view
    inputs = [*vids, _calib(tmp_path, [(128, 96)] * 2)]
    ctx = JobContext("t", MultiviewOptions(max_frames=10), inputs, tmp_path / "work",
                     Settings(multiview_frames_mib=1), Quiet())
    ctx.workdir.mkdir(parents=True)
    ctx.plan = [("ingest", 1.0)]
    frames = _ingest(ctx).frames
    assert [len(f.images) for f in frames] == [5, 5]
    assert frames[0].indices.tolist() == frames[1].indices.tolist() == [0, 4, 8, 12, 16]
    assert any("5 frames are sampled from each view" in w for w in ctx.warnings)
