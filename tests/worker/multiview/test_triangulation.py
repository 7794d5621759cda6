"""Triangulation on known geometry: exact DLT, RANSAC against a wrong view."""

from __future__ import annotations

import numpy as np

from tests.helpers.rigs import ring
from worker.multiview import triangulation as tri


def scene(T: int = 3, J: int = 23, seed: int = 0):
    rng = np.random.default_rng(seed)
    cams = list(ring(5).values())
    X = rng.normal([0, 0, 1.0], [0.3, 0.3, 0.5], (T, J, 3))
    xy = np.stack([c.project(X)[0] for c in cams])  # (C, T, J, 2)
    return cams, X, xy


def test_dlt_is_exact_with_perfect_2d():
    cams, X, xy = scene()
    w = np.random.default_rng(1).uniform(0.2, 1.0, xy.shape[:-1])
    got = tri.dlt(tri.projections(cams), np.moveaxis(xy, 0, 2), np.moveaxis(w, 0, 2))
    assert np.abs(got - X).max() < 1e-6


def test_dlt_needs_two_views():
    cams, X, xy = scene(T=1, J=2)
    w = np.zeros(xy.shape[:-1])
    w[0] = 1.0
    got = tri.dlt(tri.projections(cams), np.moveaxis(xy, 0, 2), np.moveaxis(w, 0, 2))
    assert np.isnan(got).all()


def test_ransac_ignores_a_wrong_view_that_breaks_plain_dlt():
    cams, X, xy = scene(T=4)
    rng = np.random.default_rng(2)
    noisy = xy + rng.normal(0, 1.0, xy.shape)
    noisy[1] += 150.0  # view 1 is wrong everywhere
    conf = np.ones(xy.shape[:-1])
    plain = tri.dlt(tri.projections(cams), np.moveaxis(noisy, 0, 2), np.moveaxis(conf, 0, 2))
    robust, inl = tri.ransac(cams, noisy, conf, thresh_px=15.0)
    e_plain = np.linalg.norm(plain - X, axis=-1).mean()
    e_robust = np.linalg.norm(robust - X, axis=-1).mean()
    assert e_robust < 0.01 < e_plain
    assert not inl[1].any() and inl[[0, 2, 3, 4]].mean() > 0.95


def test_leave_one_out_residual_flags_the_wrong_view():
    cams, X, xy = scene(T=2)
    bad = xy.copy()
    bad[3, :, 5] += 80.0
    r = tri.loo_residuals(cams, bad, np.ones(xy.shape[:-1]))
    assert (r[3, :, 5] > 40).all() and np.nanmedian(r[:, :, :5]) < 1e-3


def test_a_view_following_somebody_else_is_flagged_per_frame():
    from worker.multiview.skeleton import other_person

    cams, X, xy = scene(T=4)
    conf = np.ones(xy.shape[:3])
    bad = xy.copy()
    bad[2, 1] += 200.0  # view 2 tracked a bystander 200 px away in frame 1
    bad[1, 3, :5] += 300.0  # view 1 got five joints wrong in frame 3: still the person
    flags = other_person(cams, X, bad, conf, 20.0)
    assert flags.shape == conf.shape[:2]
    assert flags[2, 1] and flags.sum() == 1
    few = conf.copy()
    few[2, 1, 3:] = 0.0  # three confident joints are too few to judge
    assert not other_person(cams, X, bad, few, 20.0)[2, 1]
