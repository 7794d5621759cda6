"""The learned view scorer: its features, its shipped weights (small), and a gain over
RANSAC on synthetic cases it was not trained on."""

from __future__ import annotations

import numpy as np
import pytest

from worker.multiview import triangulation
from worker.multiview.view_scorer import model as M
from worker.multiview.view_scorer.features import NUM_FEATURES, features
from worker.multiview.view_scorer.synth import make_case, random_keypoints
from worker.multiview.view_scorer.train import SCORED


@pytest.fixture(scope="module")
def cases():
    rng = np.random.default_rng(12345)  # not a training seed
    return [make_case(kp, rng) for kp in random_keypoints(60, rng)]


def test_features_are_finite_and_flag_a_swapped_view(cases):
    k = cases[0]
    X, inl = triangulation.ransac(k.cams, k.xy, k.conf, k.tau)
    f = features(k.cams, k.xy, k.conf, X, inl, k.tau)
    assert f.shape == (*k.conf.shape, NUM_FEATURES) and np.isfinite(f).all()
    assert 0.5 < np.mean([c.good[c.conf > 0.1].mean() for c in cases]) < 0.95


def test_shipped_weights_are_small_and_beat_ransac_on_unseen_cases(cases):
    assert M.WEIGHTS_PATH.stat().st_size < 1_000_000
    scorer = M.load_default()
    err_r, err_s = [], []
    dropped = 0
    for k in cases:
        Xr, _, _ = M.triangulate(k.cams, k.xy, k.conf, k.tau, None)
        Xs, inl, w = M.triangulate(k.cams, k.xy, k.conf, k.tau, scorer)
        # a weight is the detection's confidence times a probability, or zero
        assert (w <= np.maximum(k.conf, 1e-3) + 1e-9).all()
        dropped += int(((w == 0) & inl).sum())
        err_r.append(np.linalg.norm(Xr - k.truth, axis=-1)[0, SCORED])
        err_s.append(np.linalg.norm(Xs - k.truth, axis=-1)[0, SCORED])
    er, es = np.concatenate(err_r), np.concatenate(err_s)
    assert dropped > 0  # the scorer overrules RANSAC somewhere: it is really used
    assert np.nanpercentile(es, 90) < np.nanpercentile(er, 90)
    assert np.nanmedian(es) <= np.nanmedian(er)
