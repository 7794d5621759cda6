"""Several people in a calibrated capture: two synthetic people seen by four cameras are
matched across views and the most central one is followed; on two frames of Pose2Sim's
Demo_MultiPerson the multi-view perception stage says two people are there."""

from __future__ import annotations

import numpy as np
import pytest

from api_schemas.jobs import MultiviewOptions
from doppel.settings import Settings
from tests.helpers.reporters import Quiet
from tests.helpers.rigs import ring
from tests.servers import REAL
from worker.context import JobContext
from worker.multiview import association as A
from worker.perception.people import Detection
from worker.stages.multiview import ingest, perception
from worker.stages.multiview.state import MultiviewState

MULTI = REAL / "multiview_pose2sim" / "Demo_MultiPerson"


def _person(rng, at):
    """33 landmarks (metres) of a standing person whose hips are at `at`."""
    return np.asarray(at) + rng.normal(0, [0.15, 0.15, 0.45], (33, 3)) + [0, 0, 0.3]


def _detection(cam, X):
    uv, _ = cam.project(X)
    lm = np.concatenate([uv, np.zeros((33, 1)), np.ones((33, 1))], 1).astype(np.float32)
    return Detection(lm, np.zeros((33, 3), np.float32), np.zeros((1, 1), bool))


def test_two_people_are_matched_across_views_and_the_central_one_comes_first():
    rng = np.random.default_rng(0)
    cams = list(ring(4).values())  # they look at (0, 0, 1)
    central, aside = _person(rng, [0.1, 0.0, 0.7]), _person(rng, [1.0, 0.6, 0.7])
    # the views list the people in different orders; view 3 sees only the one aside
    dets = [[_detection(cams[0], aside), _detection(cams[0], central)],
            [_detection(cams[1], central), _detection(cams[1], aside)],
            [_detection(cams[2], central), _detection(cams[2], aside)],
            [_detection(cams[3], aside)]]
    groups = A.associate(cams, dets, 0.02 * 640)
    assert sorted(map(sorted, (g.items() for g in groups))) == sorted(
        [sorted({0: 1, 1: 0, 2: 0}.items()), sorted({0: 0, 1: 1, 2: 1, 3: 0}.items())])
    X = A.triangulate_person(cams, dets, next(g for g in groups if 3 not in g))
    np.testing.assert_allclose(X, central, atol=1e-6)
    # followed from probe to probe even where the other one passes nearer the centre
    hips = [[np.array([0.2, 0.0, 1.0]), np.array([1.0, 0.5, 1.0])],
            [np.array([1.0, 0.45, 1.0]), np.array([0.5, 0.0, 1.0])],
            [np.array([0.9, 0.0, 1.0]), np.array([0.05, 0.3, 1.0])]]
    assert A._follow(hips, np.array([0.0, 0.0, 1.0])) == [0, 1, 0]


@pytest.mark.real
def test_the_multi_person_demo_warns_that_two_people_are_there(tmp_path):
    inputs = [MULTI / "calibration" / "Calib.qca.txt", *sorted((MULTI / "videos").glob("cam*.mp4"))]
    opts = MultiviewOptions(max_frames=2, held_out_view=3)
    ctx = JobContext("t", opts, inputs, tmp_path / "work", Settings(), Quiet(),
                     plan=[("ingest", 1.0), ("perception", 1.0)])
    ctx.workdir.mkdir(parents=True)
    ctx.begin_stage(0)
    state = ingest.run(ctx, MultiviewState(opts))
    ctx.begin_stage(1)
    state = perception.run(ctx, state)
    people = ctx.metrics["perception"]["people"]
    assert people["count"] == 2 and people["reconstructed"] == "the most central"
    assert any(w.startswith("2 people are in the capture") for w in ctx.warnings), ctx.warnings
    # the followed person is the walking man near the middle of the platform: every view
    # finds them on both frames
    assert state.detections.fitted.tolist() == [0, 1]
