"""The triangulation stage on a synthetic rig whose calibration has two principal points
off: the cameras' bundle adjustment is reported, and applied (the later stages get the
moved cameras) only with DOPPEL_MULTIVIEW_REAIM_CAMERAS."""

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
def test_camera_moves_are_reported_and_applied_when_asked(tmp_path, reaim):
    state = _state()
    ctx = JobContext("t", state.options, [], tmp_path / "work",
                     Settings(multiview_reaim_cameras=reaim), Quiet(),
                     plan=[("triangulation", 1.0)])
    ctx.workdir.mkdir(parents=True)
    ctx.begin_stage(0)
    out = triangulate.run(ctx, state)
    m = ctx.metrics["triangulation"]["camera_refinement"]
    assert set(m["moves"]) == {"cam00", "cam01", "cam02", "cam03"}
    assert m["moves"]["cam00"]["rotation_deg"] == 0 and m["moves"]["cam00"]["centre_mm"] == [
        0, 0, 0]  # the first view holds the world
    assert m["disagreement_px_after"] < 0.5 * m["disagreement_px_before"], m
    assert m["applied"] is reaim
    moved = [not (np.allclose(c.K, w.K) and np.allclose(c.R, w.R) and np.allclose(c.t, w.t))
             for c, w in zip(out.views.cameras, state.views.cameras, strict=True)]
    if reaim:
        assert moved[1] and moved[2]
        assert out.views.records[1]["refined"] == m["moves"]["cam01"]
        after = ctx.metrics["triangulation"]["reprojection_px_median"]
        assert max(after.values()) < 0.5 * max(m["reprojection_px_median_as_calibrated"].values())
    else:
        assert not any(moved) and "reported only" in m["reason"]
