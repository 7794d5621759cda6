"""The shipped normal estimator on a subject it never saw (beats the fitted body's normals
by a margin measured at shipping), and its training script runs end to end."""

from __future__ import annotations

import functools
import json

import numpy as np
import torch

from worker.normals import data, train
from worker.normals.estimate import shipped
from worker.normals.net import inputs

# Measured with the shipped weights on this view: the estimator 16.4 degrees, the
# stand-in fitted body 35.5, the true naked body (the true pose, exactly aligned) 10.4.
FLOOR_DEG = 20.0


@functools.lru_cache(maxsize=1)
def held_view() -> data.View:
    """One view of a subject of neither split (generator seeded [5000, 0])."""
    rng = np.random.default_rng([5000, 0])
    return data.views(data.random_subject(rng, "unseen"), 1, rng, seed=7)[0]


def test_shipped_estimator_beats_the_fitted_body_on_an_unseen_subject():
    v = held_view()
    d = {k: torch.from_numpy(np.asarray(getattr(v, k))[None]) for k in train.KEYS}
    e = train.evaluate(shipped(), d)
    assert e["mean_angle_deg"] < FLOOR_DEG
    assert e["mean_angle_deg"] < e["mean_angle_deg_fitted_body"] - 10
    # unit normals, camera-facing on the person
    pred = shipped()(inputs(d["rgb"], d["mask"]))[0]
    m = d["mask"][0] > 0
    assert torch.allclose(pred.norm(dim=0)[m], torch.ones(int(m.sum())), atol=1e-4)
    assert (pred[2][m] < 0).float().mean() > 0.95


def test_training_script_trains_resumes_and_reports(tmp_path):
    # the cache holds one subject a split (the unseen view, so nothing is rendered here)
    v = held_view()
    cache = tmp_path / "cache"
    cache.mkdir()
    for split in ("train", "held"):
        np.savez_compressed(train.cache_path(cache, split, 0, 0, 1),
                            **{k: np.asarray(getattr(v, k))[None] for k in train.KEYS})
    train.main(["--cache", str(tmp_path / "cache"), "--out", str(tmp_path / "out"),
                "--train-subjects", "1", "--held-subjects", "1", "--views", "1",
                "--steps", "2"])
    rep = json.loads((tmp_path / "out" / "weights.json").read_text())
    assert rep["steps"] == 2 and rep["train_subjects"] == 1 and rep["held_out"]["views"] == 1
    for split in ("train", "held_out"):
        assert 0 < rep[split]["mean_angle_deg"] < 90
        assert 0 < rep[split]["mean_angle_deg_fitted_body"] < 90
    assert (tmp_path / "out" / "weights.pt").exists()
    assert rep["train"]["mean_angle_deg_fitted_body"] == rep["held_out"][
        "mean_angle_deg_fitted_body"]
    # a second run resumes from the checkpoint
    train.main(["--cache", str(tmp_path / "cache"), "--out", str(tmp_path / "out"),
                "--train-subjects", "1", "--held-subjects", "1", "--views", "1",
                "--steps", "3"])
    assert json.loads((tmp_path / "out" / "weights.json").read_text())["steps"] == 3
