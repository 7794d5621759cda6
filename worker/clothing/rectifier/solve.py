"""Inference with the rectification networks (seed 000 Eq. 3.7): X <- X + F(X, dE/dX), at
most `ITERATIONS` times for the consensus shape, once per frame for the frame stage.

The shipped weights sit beside this file: `consensus.pt` / `frame.pt` (torch state
dicts), with their training and held-out numbers in `consensus.json` / `frame.json`
(written by `python -m worker.clothing.rectifier.train`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from worker.body.avatar import Avatar
from worker.clothing import offsets
from worker.clothing.rectifier.features import gradient, vertex_features
from worker.clothing.rectifier.net import Rectifier, load

HERE = Path(__file__).parent
ITERATIONS = 3  # the seed's claim: converged in at most 3
CONSENSUS_ITERATIONS = 1  # what the shipped consensus network runs (measured: steps 2 and 3
# overshoot, the training states lie only on the way from the naked body to X_GT; see
# consensus.json "held_out_per_iteration")
MIN_STEP_MM = 0.5  # stop early when the mean update is smaller than this


@functools.lru_cache(maxsize=2)
def network(name: str) -> Rectifier:
    """The shipped network `name` ("consensus" or "frame")."""
    return load(HERE / f"{name}.pt")


@dataclass
class Rectified:
    """offsets: (V, 3) float32 metres, rest pose, on top of the rest vertices given;
    iterations: how many ran; step_mm: mean update per iteration (mm)."""

    offsets: np.ndarray
    iterations: int
    step_mm: list[float]


def rectify(av: Avatar, rest: np.ndarray, masks: np.ndarray, frames: np.ndarray,
            net: Rectifier, iterations: int = ITERATIONS, free: np.ndarray | None = None,
            progress: Callable[[float], None] | None = None) -> Rectified:
    """Run F on the rest mesh `rest` (V, 3) metres posed in the avatar frames `frames`
    against masks (N, H, W) (indexed by ``av.sample_indices``). free: (V,) bool, where
    the update may act (None: everywhere)."""
    x = np.asarray(rest, np.float64).copy()
    mirror = offsets.mirror_map(av.rest_vertices)
    centre = av.rest_vertices.astype(np.float64).mean(0)
    keep = np.ones(len(x)) if free is None else free.astype(np.float64)
    steps: list[float] = []
    for i in range(iterations):
        g = gradient(av, x, masks, frames)
        f = vertex_features(x, av.faces, g, mirror, centre)
        with torch.no_grad():
            u = net(torch.from_numpy(f)).numpy().astype(np.float64) * keep[:, None]
        x = x + u
        steps.append(float(np.linalg.norm(u, axis=1).mean() * 1000))
        if progress:
            progress((i + 1) / iterations)
        if steps[-1] < MIN_STEP_MM:
            break
    return Rectified((x - rest).astype(np.float32), len(steps), steps)
