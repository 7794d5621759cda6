"""The learned start: on evidence synthesised from motions it never saw (held-out CMU
motions, a seed it was not trained with) it lands nearer the true pose than the rest pose,
within a floor measured on the shipped weights."""

from __future__ import annotations

import numpy as np
import roma
import torch

from worker.body.motion_prior.train import DATA, HELD_OUT
from worker.fitting.learned_start import model as M
from worker.fitting.learned_start.synth import make_batch
from worker.fitting.learned_start.train import _angle_deg, load_poses


def test_learned_start_on_unseen_projected_poses():
    assert M.WEIGHTS_PATH.stat().st_size < 1_000_000
    data = load_poses(DATA, 24, HELD_OUT)
    rv = np.concatenate([v[0] for v in data.values()])
    root = np.concatenate([v[1] for v in data.values()])
    rng = np.random.default_rng(777)
    i = rng.choice(len(rv), 200, replace=False)
    b = make_batch(rv[i], root[i], rng)
    pred, _ = M.load_default().predict(b.xy, b.conf, b.world)
    assert pred.shape == (200, 35, 3) and np.isfinite(pred).all()
    def rot(v):
        return roma.rotvec_to_rotmat(torch.tensor(v, dtype=torch.float64)).numpy()

    err = _angle_deg(rot(pred), rot(b.rotvecs)).mean()
    rest = _angle_deg(np.eye(3), rot(b.rotvecs)).mean()
    assert err < FLOOR_DEG and err < 0.7 * rest


FLOOR_DEG = 10.0  # measured 7.9 on 2000 held-out samples (start.json)
