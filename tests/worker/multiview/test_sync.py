"""Frame offsets between views, recovered from detections of a moving skeleton."""

from __future__ import annotations

import numpy as np

from tests.helpers.rigs import ring
from worker.multiview import sync


def _moving(N: int, J: int = 23, seed: int = 0) -> np.ndarray:
    """(N, J, 3) metres: joints swinging on their own smooth paths (about 1 m/s)."""
    rng = np.random.default_rng(seed)
    base = rng.normal([0, 0, 1.0], [0.25, 0.25, 0.45], (J, 3))
    amp = rng.uniform(0.1, 0.3, (J, 3))
    freq = rng.uniform(0.5, 1.5, (J, 3))
    phase = rng.uniform(0, 2 * np.pi, (J, 3))
    t = np.arange(N)[:, None, None] / 30.0
    return base + amp * np.sin(2 * np.pi * freq * t + phase)


def test_late_and_early_views_are_found_and_a_synchronised_rig_is_left_alone():
    cams = list(ring(4).values())
    N, true = 60, [0, 0, 3, -2]
    X = _moving(N + 10)
    rng = np.random.default_rng(1)
    # view c's frame n shows the moment n - offset of the reference's clock
    xy = np.stack([c.project(X[5 - o:5 - o + N])[0] for c, o in zip(cams, true, strict=True)])
    xy = xy + rng.normal(0, 0.5, xy.shape)
    conf = np.ones(xy.shape[:3])
    offsets, info = sync.estimate_offsets(cams, xy, conf, max_shift=6)
    assert offsets.tolist() == true
    assert info["disagreement_px_after"] < 0.5 * info["disagreement_px_before"]

    still = np.stack([c.project(X[5:5 + N])[0] for c in cams]) + rng.normal(0, 0.5, xy.shape)
    offsets, info = sync.estimate_offsets(cams, still, conf, max_shift=6)
    assert not offsets.any()
    assert info["disagreement_px_after"] == info["disagreement_px_before"]


def test_shifted_keeps_only_the_frames_every_view_has():
    xy = np.arange(2 * 10 * 1 * 2, dtype=float).reshape(2, 10, 1, 2)
    ok = np.ones((2, 10, 1), bool)
    xs, oks = sync.shifted(xy, ok, [0, 3])
    assert xs.shape == (2, 7, 1, 2) and oks.shape == (2, 7, 1)
    assert (xs[1, 0] == xy[1, 3]).all() and (xs[0, 0] == xy[0, 0]).all()
