"""The deformation stage on the synthetic clothed body (two walking frames, five views, the
last held out): the rigged avatar wears the deformed surface, and the held-out view and
the true surface both get closer."""

from __future__ import annotations

import copy
from pathlib import Path

import cv2
import numpy as np
import pytest

from api_schemas.jobs import MultiviewOptions
from doppel.settings import Settings
from tests.helpers.scenes import scene
from worker.bench.metrics import Surface
from worker.clothing import deformation as D
from worker.clothing import shape_matching
from worker.context import JobContext, Reporter
from worker.pipeline import PIPELINES
from worker.stages.multiview import deform
from worker.stages.multiview.state import Detections, MultiviewState, Views

FAST = D.schedule((0.08, 0.04), steps=2)
FIT = np.array([True, True, True, True, False])


class Recorder(Reporter):
    def __init__(self) -> None:
        self.work: dict[str, tuple[Path, str]] = {}
        self.last = 0.0

    def progress(self, stage, stage_progress, progress, eta_s):
        self.last = stage_progress

    def artifact(self, name, path, media_type):
        raise AssertionError("the deformation stage publishes no artifacts")

    def work_file(self, name, path, media_type):
        self.work[name] = (Path(path), media_type)


@pytest.fixture(scope="module")
def staged(tmp_path_factory):
    """The stage run once (fast levels) on two frames; five views, view 4 held out."""
    s = scene(frames=2)
    fitted = copy.deepcopy(s.avatar)
    rec = Recorder()
    ctx = JobContext("job", MultiviewOptions(), [], tmp_path_factory.mktemp("deform"),
                     Settings(), rec, plan=[("deformation", 1.0)])
    ctx.begin_stage(0)
    C = len(s.cameras)
    state = MultiviewState(
        MultiviewOptions(),
        views=Views(names=[f"cam{c}" for c in range(C)], frames=[], sources=[],
                    calibration=[], cameras=s.cameras, fit=FIT, records=[]),
        detections=Detections(per_view=[], fitted=np.arange(2), images=s.images,
                              masks=s.masks),
        avatar=fitted)
    mp = pytest.MonkeyPatch()
    mp.setattr(shape_matching, "REFERENCE_LEVELS", FAST)
    try:
        out = deform.run(ctx, state)
    finally:
        mp.undo()
    # the stage returns a new avatar and leaves the fitted one as it was
    assert not fitted.offsets.any() and fitted.frame_offsets is None
    return s, out.avatar, ctx, rec, out.deformation


def test_unpose_inverts_the_skinning():
    s = scene(frames=2)
    av = s.avatar
    posed = av.posed(1).astype(np.float64)
    np.testing.assert_allclose(shape_matching.unpose(av, 1, posed), av.rest_vertices, atol=1e-5)


def test_the_rigged_avatar_wears_the_deformed_surface(staged):
    s, av, ctx, _, out = staged
    r = out.reference
    assert av.offsets.shape == av.rest_vertices.shape and av.offsets.dtype == np.float32
    assert av.frame_offsets.shape == (2,) + av.rest_vertices.shape
    err = np.abs(av.posed(r, refined=False) - out.surfaces[r]).max()
    assert err < 1e-4
    # per-frame residuals: smoothed over time, so each frame is near its own deformed fit
    for t in range(2):
        d = np.linalg.norm(av.posed(t) - out.surfaces[t], axis=1)
        assert d.mean() < 0.003


def test_deformed_sequence_is_closer_to_the_true_clothed_surface(staged):
    s, av, _, _, _ = staged
    faces = av.faces
    for t in range(2):
        truth = Surface(s.clothed[t], faces)
        e0 = truth.closest(s.avatar.posed(t)[::2])[1].mean() * 1000
        e1 = truth.closest(av.posed(t)[::2])[1].mean() * 1000
        print(f"frame {t}: surface error {e0:.2f} -> {e1:.2f} mm")
        assert e1 < 0.85 * e0
    # the rest-pose offsets point the way the true ones do where the truth is thick
    thick = np.linalg.norm(s.true_offsets, axis=1) > 0.012
    cos = (av.offsets[thick] * s.true_offsets[thick]).sum(1)
    assert np.mean(cos > 0) > 0.8


def test_stage_run_writes_metrics_and_part_masks(staged):
    s, av, ctx, rec, _ = staged
    m = ctx.metrics["deformation"]
    print(m)
    held, fit = m["held_out_views"], m["fit_views"]
    assert held["views"] == [4] and fit["views"] == [0, 1, 2, 3]
    assert held["iou_deformed"] > held["iou_fitted"] + 0.04
    assert held["boundary_px_deformed"] < 0.7 * held["boundary_px_fitted"]
    assert fit["iou_deformed"] > fit["iou_fitted"]
    assert m["nodes_per_level"] == [134, 511] and m["frames"] == 2
    assert 3.0 < m["offset_mm"]["mean"] < 20.0
    assert not ctx.warnings  # thin synthetic clothes: no misalignment warning
    png, media = rec.work["deformation_parts.png"]
    assert media == "image/png"
    img = cv2.imread(str(png))
    assert img.shape == (320, 4 * 240, 3)
    saved = np.load(rec.work["deformation_parts.npz"][0])
    labels, frame = saved["labels"], int(saved["frame"])
    assert frame == m["reference_frame"]
    assert labels.shape == (4, 320, 240) and ((labels >= 0) == s.masks[FIT, frame]).all()


def test_stage_is_skipped_when_switched_off():
    plan = [s.name for s in PIPELINES["multiview"].plan(MultiviewOptions(deformation=False))]
    assert "deformation" not in plan and "texture" in plan
    assert "deformation" in [s.name for s in PIPELINES["multiview"].plan(MultiviewOptions())]


def test_reference_frame_is_seen_by_most_views_nearest_the_middle():
    m = np.ones((3, 5, 4, 4), bool)
    assert shape_matching.reference_frame(m) == 2
    m[1, 2] = False  # the middle frame lost in one view
    assert shape_matching.reference_frame(m) in (1, 3)
    m[:, :4] = False
    assert shape_matching.reference_frame(m) == 4
