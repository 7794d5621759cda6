"""Silhouette helpers, and seed 000's Appendix A correspondence search on known sets."""

from __future__ import annotations

import numpy as np

from worker.fitting import silhouette


def test_correspondence_takes_the_farthest_voter():
    source = np.array([[0.0, 0.0], [10.0, 0.0]])
    # targets near source 0 at distances 1, 3 (and 2); one near source 1 at distance 2
    target = np.array([[1.0, 0.0], [0.0, 3.0], [12.0, 0.0], [-2.0, 0.0]])
    k, y = silhouette.correspondences(source, target)
    got = {int(a): tuple(b) for a, b in zip(k, y, strict=True)}
    assert got == {0: (0.0, 3.0), 1: (12.0, 0.0)}


def test_a_source_no_target_votes_for_gets_none():
    source = np.array([[0.0, 0.0], [100.0, 100.0]])
    k, _ = silhouette.correspondences(source, np.array([[1.0, 1.0], [2.0, 2.0]]))
    assert list(k) == [0]


def test_covers_a_hidden_leg_that_closest_point_misses():
    # rendered: one leg (x 10..20); observed: two legs (x 10..20 and 30..40) — the second
    # leg's far side must be reached, as in Fig. 3.2
    rendered = np.zeros((60, 60), np.uint8)
    rendered[10:50, 10:20] = 1
    observed = rendered.copy()
    observed[10:50, 30:40] = 1
    src = silhouette.boundary_pixels(rendered)
    tgt = silhouette.misaligned(rendered, observed)
    _, y = silhouette.correspondences(src, tgt)
    assert y[:, 0].max() == 39  # the far edge of the missing leg


def test_outside_distance_and_iou():
    m = np.zeros((20, 20), np.uint8)
    m[5:15, 5:15] = 1
    d = silhouette.outside_distance(m)
    assert d[10, 10] == 0 and abs(d[10, 18] - 4) < 0.5
    assert silhouette.iou(m, m) == 1.0
    half = m.copy()
    half[5:15, 10:15] = 0
    assert abs(silhouette.iou(m, half) - 0.5) < 1e-9
