"""Body-fit helpers with known answers."""

import numpy as np

from worker.fitting.motion import acceleration


def test_acceleration_over_uneven_samples_is_exact_for_a_parabola():
    t = np.array([0.0, 0.1, 0.35, 0.4, 0.9])
    a = np.array([1.0, -2.0, 9.81])  # m/s^2
    x = 0.5 * a * t[:, None] ** 2 + np.array([0.3, 0.0, -1.0]) * t[:, None]
    acc = acceleration(x[:, None, :], t)
    assert acc.shape == (3, 1, 3)
    assert np.allclose(acc[:, 0], a, atol=1e-9)
