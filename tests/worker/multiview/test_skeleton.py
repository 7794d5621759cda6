"""Left/right labels made to agree across views (`unswap`, `unswap_against`) on a known
skeleton seen by a ring of cameras, with some views' sides exchanged as MediaPipe does."""

from __future__ import annotations

import numpy as np

from tests.helpers.rigs import ring
from worker.multiview.skeleton import MIRROR, SWAP_GROUPS, unswap, unswap_against


def scene(T: int = 3, seed: int = 0):
    """A skeleton (T, 23, 3) whose left points are 15-25 cm from their right ones, its
    projections (C, T, 23, 2) with 1 px noise into 5 cameras, confidences 1."""
    rng = np.random.default_rng(seed)
    cams = list(ring(5).values())
    X = rng.normal([0, 0, 1.0], [0.05, 0.05, 0.5], (T, 23, 3))
    left = np.array([1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21])
    X[:, left, 0] += rng.uniform(0.15, 0.25, (T, len(left)))  # anny's left is +X
    X[:, MIRROR[left], 0] -= rng.uniform(0.15, 0.25, (T, len(left)))
    xy = np.stack([c.project(X)[0] for c in cams]) + rng.normal(0, 1.0, (len(cams), T, 23, 2))
    return cams, X, xy, np.ones(xy.shape[:-1])


def swap(xy, conf, c, t, g):
    group = SWAP_GROUPS[g]
    xy[c, t, group], conf[c, t, group] = xy[c, t, MIRROR[group]], conf[c, t, MIRROR[group]]


def test_swapped_views_are_found_and_put_back():
    cams, X, xy, conf = scene()
    bad_xy, bad_conf = xy.copy(), conf.copy()
    truth = np.zeros((5, 3, 2), bool)
    for c, t, g in ((1, 0, 1), (1, 2, 1), (3, 1, 0), (2, 2, 0), (2, 2, 1)):
        swap(bad_xy, bad_conf, c, t, g)
        truth[c, t, g] = True
    got_xy, got_conf, swapped = unswap(cams, bad_xy, bad_conf, 50.0)
    assert (swapped == truth).all()
    assert np.allclose(got_xy, xy) and np.allclose(got_conf, conf)


def test_agreeing_views_are_left_alone():
    cams, X, xy, conf = scene(seed=1)
    got_xy, _, swapped = unswap(cams, xy, conf, 50.0)
    assert not swapped.any() and np.array_equal(got_xy, xy)
    _, _, swapped = unswap(cams[:2], xy[:2], conf[:2], 50.0)  # two views always meet
    assert not swapped.any()


def test_a_held_out_view_is_put_back_against_the_skeleton():
    cams, X, xy, conf = scene(seed=2)
    bad_xy, bad_conf = xy[:1].copy(), conf[:1].copy()
    swap(bad_xy, bad_conf, 0, 1, 1)
    got_xy, _, swapped = unswap_against(cams[:1], X, bad_xy, bad_conf, 50.0)
    assert swapped[0, :, 1].tolist() == [False, True, False] and not swapped[..., 0].any()
    assert np.allclose(got_xy, xy[:1])
