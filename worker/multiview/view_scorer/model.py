"""The learned view scorer: a small MLP over `worker.multiview.view_scorer.features`, run in numpy.

Its weights (`view_scorer.npz`, a few kB) are trained by `worker.multiview.view_scorer.train` on
synthetic multi-view data; `ViewScorer.weights` turns its scores into DLT weights.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from worker.multiview import triangulation
from worker.multiview.view_scorer.features import features

WEIGHTS_PATH = Path(__file__).with_name("view_scorer.npz")
KEEP = 0.5  # a view whose score is below this does not count for the joint


@dataclass(frozen=True)
class ViewScorer:
    """layers: [(W (in, out), b (out,)), ...], ReLU between, sigmoid at the end."""

    layers: tuple[tuple[np.ndarray, np.ndarray], ...]

    def score(self, f: np.ndarray) -> np.ndarray:
        """Features (..., F) -> probability (...,) that the detection is right."""
        h = f.astype(np.float32)
        for i, (W, b) in enumerate(self.layers):
            h = h @ W + b
            if i < len(self.layers) - 1:
                h = np.maximum(h, 0.0)
        return 1.0 / (1.0 + np.exp(-h[..., 0]))

    def weights(self, cams, xy: np.ndarray, conf: np.ndarray, X: np.ndarray,
                inliers: np.ndarray, tau: float) -> np.ndarray:
        """DLT weights (C, T, J): confidence x score, zero below `KEEP`; where fewer than
        two views would remain, RANSAC's inliers keep their confidence."""
        p = self.score(features(cams, xy, conf, X, inliers, tau))
        w = np.where(p >= KEEP, conf * p, 0.0)
        few = (w > 0).sum(0) < 2
        return np.where(few[None], np.where(inliers, np.maximum(conf, 1e-3), 0.0), w)

    def save(self, path: Path) -> None:
        np.savez(path, **{f"W{i}": W for i, (W, _) in enumerate(self.layers)},
                 **{f"b{i}": b for i, (_, b) in enumerate(self.layers)})

    @classmethod
    def load(cls, path: Path) -> ViewScorer:
        d = np.load(path)
        n = len([k for k in d.files if k.startswith("W")])
        return cls(tuple((d[f"W{i}"], d[f"b{i}"]) for i in range(n)))


@functools.lru_cache(maxsize=1)
def load_default() -> ViewScorer | None:
    """The shipped scorer, or None when its weights file is missing."""
    return ViewScorer.load(WEIGHTS_PATH) if WEIGHTS_PATH.exists() else None


def triangulate(cams, xy: np.ndarray, conf: np.ndarray, tau: float,
                scorer: ViewScorer | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RANSAC, then (with a scorer) the scorer-weighted DLT. Returns (X (T, J, 3) metres,
    RANSAC inliers (C, T, J), DLT weights used (C, T, J))."""
    X, inl = triangulation.ransac(cams, xy, conf, tau)
    w = np.where(inl, np.maximum(conf, 1e-3), 0.0)
    if scorer is None:
        return X, inl, w
    w = scorer.weights(cams, xy, conf, X, inl, tau)
    X2 = triangulation.dlt(triangulation.projections(cams), np.moveaxis(xy, 0, 2),
                           np.moveaxis(w, 0, 2))
    return np.where(np.isnan(X2), X, X2), inl, w
