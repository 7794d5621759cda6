"""The learned pose prior: a Gaussian mixture over the local rotation vectors of anny's
fitted bones (`worker.body.model.FIT_BONES[1:]`, 35 x 3 numbers a frame), as SMPLify's
over SMPL's, trained on CMU motion retargeted to anny by
`python -m worker.body.motion_prior.train` (weights `pose_gmm.npz`, numbers `pose_gmm.json`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

WEIGHTS_PATH = Path(__file__).with_name("pose_gmm.npz")


@dataclass(frozen=True)
class PoseGMM:
    """weights: (K,); means: (K, D); chol: (K, D, D) lower Cholesky factors of the
    precisions (P = L L^T), D = 3 x bones, radians."""

    weights: np.ndarray
    means: np.ndarray
    chol: np.ndarray

    def log_likelihood(self, x: np.ndarray) -> np.ndarray:
        """(N, D) -> (N,) log density (nats)."""
        return self.log_likelihood_torch(torch.tensor(x, dtype=torch.float64)).numpy()

    def log_likelihood_torch(self, x: torch.Tensor) -> torch.Tensor:
        """(N, D) -> (N,) log density, differentiable; in x's dtype."""
        mu = torch.tensor(self.means, dtype=x.dtype)
        L = torch.tensor(self.chol, dtype=x.dtype)
        logw = torch.log(torch.tensor(self.weights, dtype=x.dtype))
        z = torch.einsum("nkd,kde->nke", x[:, None] - mu[None], L)
        logdet = torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
        D = x.shape[-1]
        comp = logw + logdet - 0.5 * (z**2).sum(-1) - 0.5 * D * math.log(2 * math.pi)
        return torch.logsumexp(comp, -1)

    def save(self, path: Path) -> None:
        np.savez(path, weights=self.weights.astype(np.float32),
                 means=self.means.astype(np.float32), chol=self.chol.astype(np.float32))

    @classmethod
    def load(cls, path: Path) -> PoseGMM:
        d = np.load(path)
        return cls(d["weights"].astype(np.float64), d["means"].astype(np.float64),
                   d["chol"].astype(np.float64))


@functools.lru_cache(maxsize=1)
def load_default() -> PoseGMM:
    """The shipped prior."""
    return PoseGMM.load(WEIGHTS_PATH)


class LearnedPrior:
    """The pose prior energy of fitted rotation vectors under the shipped GMM: the mean over
    frames of the negative log-likelihood above that of the most likely component's mean
    (so a likely pose costs about 0), divided by the number of dimensions."""

    def __init__(self, gmm: PoseGMM | None = None) -> None:
        self.gmm = gmm or load_default()
        best = self.gmm.log_likelihood(self.gmm.means).max()
        self.offset = float(best)
        self.dims = self.gmm.means.shape[1]

    def __call__(self, rotvecs: torch.Tensor) -> torch.Tensor:
        """rotvecs: (T, N, 3) radians -> scalar."""
        x = rotvecs.reshape(len(rotvecs), -1)
        ll = self.gmm.log_likelihood_torch(x.double()).to(rotvecs.dtype)
        return (self.offset - ll).mean() / self.dims
