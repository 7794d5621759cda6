"""The deformation's per-frame residuals between fitted frames: linear in time, held
beyond the ends (`worker.clothing.shape_matching._interp_frames`)."""

from __future__ import annotations

import numpy as np

from worker.clothing.shape_matching import _interp_frames


def test_residuals_between_fitted_frames_are_linear_and_held_at_the_ends():
    keys = np.array([1, 4, 6])
    values = np.array([[0.0, 1.0], [3.0, 4.0], [5.0, -2.0]])[:, None]  # (K, 1, 2)
    out = _interp_frames(values, keys, 8)
    assert out.shape == (8, 1, 2)
    np.testing.assert_allclose(out[keys], values)
    np.testing.assert_allclose(out[0], values[0])  # held before the first
    np.testing.assert_allclose(out[7], values[2])  # and after the last
    np.testing.assert_allclose(out[2, 0], [1.0, 2.0])
    np.testing.assert_allclose(out[5, 0], [4.0, 1.0])
    np.testing.assert_allclose(_interp_frames(values[:1], keys[:1], 3),
                               np.repeat(values[:1], 3, 0))
