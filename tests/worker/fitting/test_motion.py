"""Body-fit helpers with known answers."""

import numpy as np

from worker.fitting.motion import acceleration, interpolate_frames, interpolate_rotvecs


def test_acceleration_over_uneven_samples_is_exact_for_a_parabola():
    t = np.array([0.0, 0.1, 0.35, 0.4, 0.9])
    a = np.array([1.0, -2.0, 9.81])  # m/s^2
    x = 0.5 * a * t[:, None] ** 2 + np.array([0.3, 0.0, -1.0]) * t[:, None]
    acc = acceleration(x[:, None, :], t)
    assert acc.shape == (3, 1, 3)
    assert np.allclose(acc[:, 0], a, atol=1e-9)


def test_values_between_keyframes_are_linear_and_held_at_the_ends():
    """The multi-view deformation's per-frame residuals between its fitted frames."""
    keys = np.array([1, 4, 6])
    values = np.array([[0.0, 1.0], [3.0, 4.0], [5.0, -2.0]])[:, None]  # (K, 1, 2)
    out = interpolate_frames(values, keys, 8)
    assert out.shape == (8, 1, 2)
    np.testing.assert_allclose(out[keys], values)
    np.testing.assert_allclose(out[0], values[0])  # held before the first
    np.testing.assert_allclose(out[7], values[2])  # and after the last
    np.testing.assert_allclose(out[2, 0], [1.0, 2.0])
    np.testing.assert_allclose(out[5, 0], [4.0, 1.0])
    np.testing.assert_allclose(interpolate_frames(values[:1], keys[:1], 3),
                               np.repeat(values[:1], 3, 0))


def test_rotations_between_keyframes_take_the_short_way_round():
    """A body turning on the spot: 170 then -170 degrees about Z (20 degrees apart across
    half a turn); halfway lies 180 degrees, not 0 as a blend of the vectors would give."""
    z = np.array([0.0, 0.0, 1.0])
    keys = np.array([0, 2])
    rv = np.radians([[170.0], [-170.0]]) * z  # (K, 3)
    out = interpolate_rotvecs(rv, keys, 4)
    assert out.shape == (4, 3)
    np.testing.assert_allclose(out[[0, 2]], rv, atol=1e-9)
    assert np.isclose(np.linalg.norm(out[1]), np.pi, atol=1e-6)  # 180 degrees
    np.testing.assert_allclose(out[3], rv[1], atol=1e-9)  # held after the last
