"""Left/right and facing: MediaPipe's back-for-front mistakes are found and undone."""

from __future__ import annotations

import numpy as np

from worker.body import keypoints


def turning_world(yaws: np.ndarray) -> np.ndarray:
    """(T, 33, 3) landmarks whose hips/shoulders point their left axis along each yaw."""
    w = np.zeros((len(yaws), 33, 3))
    left = np.stack([np.cos(yaws), np.zeros_like(yaws), np.sin(yaws)], 1) * 0.15
    for li, ri, y in ((11, 12, -0.5), (23, 24, 0.0)):
        w[:, li] = left + [0, y, 0]
        w[:, ri] = -left + [0, y, 0]
    return w


def test_a_turn_with_the_back_taken_for_the_front_is_repaired():
    true = np.radians(np.arange(0, 360, 20))
    world = turning_world(true)
    wrong = np.zeros(len(true), bool)
    wrong[7:11] = True  # 140..200 degrees: labelled as if facing the camera
    lm = np.zeros((len(true), 33, 4))
    lm[..., 0] = np.arange(33)
    bad_lm, bad_world = keypoints.unflip(lm, world, wrong)
    flips = keypoints.facing_flips(bad_world)
    assert (flips == wrong).all()
    fixed_lm, fixed_world = keypoints.unflip(bad_lm, bad_world, flips)
    np.testing.assert_allclose(fixed_world, world)
    np.testing.assert_allclose(fixed_lm, lm)


def test_a_clean_turn_is_left_alone():
    world = turning_world(np.radians(np.arange(0, 720, 25)))
    assert not keypoints.facing_flips(world).any()
