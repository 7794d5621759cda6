"""The pose prior learned from CMU motion: the retargeting keeps real poses, the shipped
weights reproduce their held-out numbers, the training script runs on a tiny subset, and
the fits' prior switch keeps the classical prior."""

from __future__ import annotations

import json

import numpy as np
import torch

from worker.body import model as body
from worker.body import prior
from worker.body.motion_prior import gmm, train

MOTION = train.DATA  # ../shared/data/motion/cmu_asfamc


def test_shipped_prior_reproduces_its_held_out_numbers():
    shipped = json.loads(gmm.WEIGHTS_PATH.with_suffix(".json").read_text())
    assert gmm.WEIGHTS_PATH.stat().st_size < 1_000_000
    held = train.load(MOTION, 16, train.HELD_OUT)
    x = np.concatenate(list(held.values()))
    ll = gmm.load_default().log_likelihood(x)
    # measured 141.99 on every 4th frame; every 16th frame of the same motions gives ~the same
    assert ll.mean() > 135.0 and abs(ll.mean() - shipped["loglik_held_out"]) < 6.0
    # real held-out poses are far likelier than the same poses with 10 degrees of noise,
    # and than anny's A-pose (arms out, which CMU people rarely hold)
    noisy = x + np.random.default_rng(1).normal(0, np.radians(10) / np.sqrt(3), x.shape)
    assert ll.mean() > gmm.load_default().log_likelihood(noisy).mean() + 100
    assert ll.mean() > shipped["loglik_rest_pose"] + 200


def test_training_script_runs_on_a_tiny_subset(tmp_path):
    out = tmp_path / "g.npz"
    assert train.main(["--data", str(MOTION), "--motions", "02_01", "--components", "2",
                       "--iters", "5", "--step", "16", "--out", str(out)]) == 0
    rep = json.loads(out.with_suffix(".json").read_text())
    assert rep["motions_train"] == ["02_01"] and rep["frames_train"] > 20
    assert rep["loglik_train"] > rep["loglik_held_out_10deg_noise"]
    assert gmm.PoseGMM.load(out).means.shape == (2, 105)


def test_the_fits_prior_switch():
    rv = torch.tensor(np.random.default_rng(0).normal(0, 0.3, (4, 35, 3)), dtype=torch.float32)
    lim, pull = (torch.tensor(a) for a in prior.bone_rules(list(body.FIT_BONES[1:])))
    assert torch.isclose(prior.pose_energy("classical")(rv), prior.pose_prior(rv, lim, pull))
    learned = prior.pose_energy("learned")
    rv.requires_grad_()
    e = learned(rv)
    e.backward()
    assert torch.isfinite(e) and rv.grad.abs().sum() > 0
    # the most likely component's mean costs about nothing; a twisted pose a lot
    mu = torch.tensor(gmm.load_default().means, dtype=torch.float32).reshape(-1, 35, 3)
    costs = [float(learned(mu[k:k + 1])) for k in range(len(mu))]
    assert min(costs) < 0.01 and max(costs) < 10 < float(learned(rv.detach()))
