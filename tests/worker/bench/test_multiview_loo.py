"""The leave-one-camera-out bench's own parts: a prepared state held out as the job would
hold it out, and its table."""

from __future__ import annotations

import numpy as np

from api_schemas.jobs import MultiviewOptions
from worker.bench.multiview_loo import hold_out, table
from worker.perception.pose import Perception
from worker.stages.multiview.state import Detections, MultiviewState, Views


def _state() -> MultiviewState:
    T, C = 5, 3
    found = np.array([[1, 1, 1, 0, 1], [1, 0, 1, 1, 1], [0, 1, 1, 1, 0]], bool)
    pers = [Perception(np.zeros((T, 33, 4), np.float32), np.zeros((T, 33, 3), np.float32),
                       np.zeros((T, 2, 2), np.uint8), found[c]) for c in range(C)]
    fitted = np.flatnonzero(found.sum(0) >= 2)  # every view fitted: frames 0..4
    names = ["a", "b", "c"]
    views = Views(names=names, frames=[], sources=[], calibration=[], cameras=[],
                  fit=np.ones(C, bool), records=[{"name": n, "fit": True} for n in names])
    images = np.arange(C * len(fitted)).reshape(C, len(fitted), 1, 1, 1) * np.ones(
        (1, 1, 2, 2, 3), np.uint8)
    det = Detections(pers, fitted, images, np.ones((C, len(fitted), 2, 2), bool))
    return MultiviewState(MultiviewOptions(), views=views, detections=det)


def test_a_held_out_view_leaves_the_frames_only_it_made_two_views():
    s = _state()
    h = hold_out(s, 0)
    assert h.options.held_out_view == 0
    assert h.views.fit.tolist() == [False, True, True]
    assert [r["fit"] for r in h.views.records] == [False, True, True]
    # b and c both see frames 2 and 3 only; the others had a as their second view
    assert h.detections.fitted.tolist() == [2, 3]
    assert h.detections.images.shape[1] == 2
    np.testing.assert_array_equal(h.detections.images[:, :, 0, 0, 0],
                                  s.detections.images[:, 2:4, 0, 0, 0])


def test_the_table_has_a_row_per_camera_and_a_mean():
    rows = [{"held_out": n, "skeleton_reprojection_px_median": px, "iou_fitted": i,
             "iou_deformed": d, "keypoint_px_median": k, "keypoint_px_mean": k + 2,
             "cpu_s": {"body fit": 10.0}}
            for n, px, i, d, k in (("a", 10.0, 0.7, 0.8, 12.0), ("b", 20.0, 0.5, None, 14.0),
                                   ("c", 30.0, 0.6, 0.6, 30.0))]
    lines = table(rows).splitlines()
    assert len(lines) == 2 + 3 + 1
    assert lines[3].startswith("| b | 20.0 | 0.500 | - | 14.0 / 16.0 |")
    # IoU deformed: the mean of the rows that have it; keypoints: the median of medians
    assert lines[-1] == "| mean | 20.0 | 0.600 | 0.700 | 14.0 / 20.7 | |"
