"""The learned start: a small MLP from one frame's MediaPipe evidence (the 23 anny-ordered
2D targets normalised by the person's box, their confidences, the 23 world targets) to
anny's pose (rotation vectors of `worker.body.model.FIT_BONES[1:]`) and the root's
orientation in camera axes (6D, two columns of the matrix).

Its weights (`start.npz`) are trained by `python -m worker.fitting.learned_start.train` on
CMU motion retargeted to anny (`worker.body.motion_prior.retarget`), posed, projected
through random cameras and corrupted like MediaPipe (`synth.py`); `start.json` beside
them holds how it was trained and its held-out errors.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import roma
import torch

WEIGHTS_PATH = Path(__file__).with_name("start.npz")
BONES = 35
NUM_FEATURES = 23 * 2 + 23 + 23 * 3
NUM_OUTPUTS = BONES * 3 + 6
HIDDEN = 256


def features(xy: np.ndarray, conf: np.ndarray, world: np.ndarray) -> np.ndarray:
    """xy: (T, 23, 2) px; conf: (T, 23); world: (T, 23, 3) metres, camera axes (as
    `worker.body.keypoints.targets` / `world_targets` give them) -> (T, NUM_FEATURES).
    The 2D points are centred on and scaled by the box of the confident ones; the world
    points are centred on the hips' midpoint."""
    T = len(xy)
    ok = conf > 0.2
    big = np.where(ok[..., None], xy, np.nan)
    lo, hi = np.nanmin(big, 1), np.nanmax(big, 1)
    lo = np.where(np.isfinite(lo), lo, xy.min(1))
    hi = np.where(np.isfinite(hi), hi, xy.max(1))
    centre = (lo + hi) / 2
    scale = np.maximum((hi - lo).max(-1), 1.0)
    u = (xy - centre[:, None]) / scale[:, None, None]
    w = world - world[:, [11, 12]].mean(1, keepdims=True)
    return np.concatenate([u.reshape(T, -1), conf, w.reshape(T, -1)], 1).astype(np.float32)


def net() -> torch.nn.Sequential:
    return torch.nn.Sequential(torch.nn.Linear(NUM_FEATURES, HIDDEN), torch.nn.ReLU(),
                               torch.nn.Linear(HIDDEN, HIDDEN), torch.nn.ReLU(),
                               torch.nn.Linear(HIDDEN, NUM_OUTPUTS))


def decode(out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Network output (T, NUM_OUTPUTS) -> (rotation vectors (T, 35, 3), root rotation in
    camera axes (T, 3, 3))."""
    rv = out[:, :BONES * 3].reshape(-1, BONES, 3)
    R = roma.special_gramschmidt(out[:, BONES * 3:].reshape(-1, 3, 2))
    return rv, R


class LearnedStart:
    def __init__(self, module: torch.nn.Sequential) -> None:
        self.module = module.eval()

    def predict(self, xy: np.ndarray, conf: np.ndarray, world: np.ndarray,
                ) -> tuple[np.ndarray, np.ndarray]:
        """(rotation vectors (T, 35, 3) radians, root rotation in camera axes (T, 3, 3))."""
        with torch.no_grad():
            rv, R = decode(self.module(torch.tensor(features(xy, conf, world))))
        return rv.numpy(), R.numpy()

    def save(self, path: Path) -> None:
        np.savez(path, **{k: v.detach().numpy() for k, v in self.module.state_dict().items()})

    @classmethod
    def load(cls, path: Path) -> LearnedStart:
        d = np.load(path)
        m = net()
        m.load_state_dict({k: torch.tensor(d[k]) for k in d.files})
        return cls(m)


@functools.lru_cache(maxsize=1)
def load_default() -> LearnedStart:
    """The shipped start network."""
    return LearnedStart.load(WEIGHTS_PATH)
