"""The triangulation stage on a synthetic rig whose calibration has two principal points
off: the shifts are reported, and applied (the later stages get the re-aimed cameras)
only with DOPPEL_MULTIVIEW_REAIM_CAMERAS."""

from __future__ import annotations

import numpy as np
import pytest

from api_schemas.jobs import MultiviewOptions
from doppel.settings import Settings
from tests.helpers.reporters import Quiet
from tests.helpers.rigs import ring
from worker.context import JobContext
from worker.multiview import refinement
from worker.perception.pose import Perception
from worker.stages.multiview import triangulate
from worker.stages.multiview.state import Detections, MultiviewState, Views

TRUTH = np.array([[0.0, 0.0], [8.0, -5.0], [-7.0, 6.0], [0.0, 0.0]])


def _state(T: int = 8) -> MultiviewState:
    rng = np.random.default_rng(3)
    cams = list(ring(4).values())
    pers = []
    X = rng.normal([0, 0, 1.0], [0.2, 0.2, 0.5], (T, 33, 3))
    for c in cams:
        uv = c.project(X)[0] + rng.normal(0, 0.5, (T, 33, 2))
        lm = np.concatenate([uv, np.zeros((T, 33, 1)), np.ones((T, 33, 1))], -1)
        pers.append(Perception(lm.astype(np.float32), np.zeros((T, 33, 3), np.float32),
                               np.zeros((T, 1, 1), np.uint8), np.ones(T, bool)))
    wrong = [refinement.shifted(c, -s) for c, s in zip(cams, TRUTH, strict=True)]
    names = [f"cam{i:02d}" for i in range(4)]
    views = Views(names=names, frames=[], sources=[], calibration=[], cameras=wrong,
                  fit=np.ones(4, bool), records=[{"name": n} for n in names])
    h, w = cams[0].height, cams[0].width
    det = Detections(per_view=pers, fitted=np.arange(T),
                     images=np.zeros((4, T, h, w, 3), np.uint8),
                     masks=np.zeros((4, T, h, w), bool))
    return MultiviewState(MultiviewOptions(), views=views, detections=det)


@pytest.mark.parametrize("reaim", [False, True])
def test_principal_point_shifts_are_reported_and_applied_when_asked(tmp_path, reaim):
    state = _state()
    ctx = JobContext("t", state.options, [], tmp_path / "work",
                     Settings(multiview_reaim_cameras=reaim), Quiet(),
                     plan=[("triangulation", 1.0)])
    ctx.workdir.mkdir(parents=True)
    ctx.begin_stage(0)
    out = triangulate.run(ctx, state)
    m = ctx.metrics["triangulation"]["camera_refinement"]
    got = np.array(list(m["principal_point_shift_px"].values()))
    # up to what 8 frames of one synthetic person can tell apart from moving the world
    assert np.abs(got - TRUTH).max() < 4.0, got
    assert m["disagreement_px_after"] < 0.5 * m["disagreement_px_before"], m
    assert m["applied"] is reaim
    moved = np.array([c.K[:2, 2] - w.K[:2, 2] for c, w in
                      zip(out.views.cameras, state.views.cameras, strict=True)])
    if reaim:
        np.testing.assert_allclose(moved, got, atol=0.006)  # reported to 0.01 px
        assert out.views.records[1]["principal_point_shift_px"] == m[
            "principal_point_shift_px"]["cam01"]
        after = ctx.metrics["triangulation"]["reprojection_px_median"]
        assert max(after.values()) < 0.5 * max(m["reprojection_px_median_as_calibrated"].values())
    else:
        assert (moved == 0).all() and "reported only" in m["reason"]
