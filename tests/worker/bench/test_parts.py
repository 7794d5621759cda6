"""The parts bench's head video score: a head placed off in depth (the head video's focal
length is assumed, so the fit's distance is off) scores its shape, not where ICP lands."""

from types import SimpleNamespace

import numpy as np


def test_a_true_head_far_off_in_depth_scores_zero():
    from worker.bench.parts import head_video_p2s
    from worker.fitting.head import rest_body
    from worker.fitting.monocular import camera_for
    from worker.fusion.geometry import head_vertices

    cam = camera_for(SimpleNamespace(size=(256, 256), scale=1.0), None)
    body = rest_body(cam)
    v = cam.to_camera(body.rest_vertices)
    truth = SimpleNamespace(mesh=lambda frame, naked=False: (v, body.faces))
    for depth in (0.1, 0.3):  # translation ICP alone from there scored 10.0 and 16.2 mm
        avatar = SimpleNamespace(frame_indices=np.zeros(1, np.int64),
                                 camera=SimpleNamespace(to_camera=lambda x: x),
                                 posed=lambda t, dz=depth: v + [0.0, 0.0, dz])
        assert head_video_p2s(avatar, truth, [0], head_vertices(body)) < 0.01


def test_the_head_alignment_runs_until_it_settles():
    """A head 6 cm beside the true one (the body fit's head in the body frames was 2-7 cm
    off after the whole body's alignment): ten fixed ICP steps left it centimetres away."""
    from worker.bench import metrics as M
    from worker.bench.parts import translation_icp
    from worker.fitting.head import rest_body
    from worker.fitting.monocular import camera_for
    from worker.fusion.geometry import head_vertices

    cam = camera_for(SimpleNamespace(size=(256, 256), scale=1.0), None)
    body = rest_body(cam)
    head = head_vertices(body)
    v = body.rest_vertices.astype(np.float64)
    surf = M.Surface(v, body.faces)
    moved = translation_icp(v[head] + [0.06, 0.0, 0.0], surf)
    assert np.abs(moved - v[head]).mean() < 0.001
