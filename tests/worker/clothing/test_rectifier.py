"""The gradient rectification networks (seed 000 Sec. 3.3): the shipped consensus network
on a subject it never saw, and a tiny retraining from the training script."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from worker.bench import subjects as S
from worker.clothing.rectifier import data as D
from worker.clothing.rectifier import train
from worker.clothing.rectifier.features import NUM_FEATURES
from worker.clothing.rectifier.net import load, topology
from worker.clothing.rectifier.solve import CONSENSUS_ITERATIONS, ITERATIONS, network, rectify

# Measured on these cases (8 frames, 270 x 480 px, one network step, the weights of
# consensus.json): the clothed vertices' mean distance to the true clothed surface went
# from 22.7 to 8.7 mm on eli (skirt, 0.38 of it) and from 6.3 to 2.5 mm on ben (shorts,
# 0.40); floors with some margin, as shares of the naked body's distance.
FLOOR_SHARE = {"eli": 0.55, "ben": 0.6}


@pytest.mark.parametrize("name", ["eli", "ben"])
def test_consensus_network_on_an_unseen_subject(name):
    """Subjects of the bench's cast (eli: top + skirt, ben: loose top + shorts), another
    camera and seed than the training subjects: the shipped network's step brings the
    clothed vertices closer to the true clothed surface than the naked body is."""
    sub = next(s for s in S.default_subjects(0) if s.name == name)
    sc = D.scene(sub, np.random.default_rng(7), 8, 0, size=(270, 480), turns=1.0)
    rest = sc.avatar.rest_vertices.astype(np.float64)
    r = rectify(sc.avatar, rest, sc.masks, np.arange(8), network("consensus"),
                CONSENSUS_ITERATIONS)
    assert 1 <= r.iterations <= CONSENSUS_ITERATIONS <= ITERATIONS
    naked = np.linalg.norm(rest - sc.target, axis=1)
    after = np.linalg.norm(rest + r.offsets - sc.target, axis=1)
    clothed = naked > 0.003
    assert after[clothed].mean() < FLOOR_SHARE[name] * naked[clothed].mean(), (
        after[clothed].mean(), naked[clothed].mean())


def test_retrains_from_its_script(tmp_path):
    """One subject, one epoch, one held-out subject at 4 frames: weights and the report
    with training and held-out numbers are written beside each other."""
    train.main(["--subjects", "1", "--epochs", "1", "--frames", "4", "--held-out", "1",
                "--held-out-frames", "4", "--data", str(tmp_path / "data"),
                "--out", str(tmp_path / "out")])
    for kind in ("consensus", "frame"):
        assert (tmp_path / "out" / f"{kind}.pt").is_file()
        rep = json.loads((tmp_path / "out" / f"{kind}.json").read_text())
        assert rep["training_samples"] >= 1 and rep["held_out"], rep
        assert np.isfinite(rep["data_term_mm_per_epoch"][0])
    net = load(tmp_path / "out" / "consensus.pt")
    f = torch.zeros(len(topology()["patch"]), NUM_FEATURES)
    assert torch.isfinite(net(f)).all()
