"""The shipped normal estimator on a frame: the person's camera-frame surface normals."""

from __future__ import annotations

import functools

import numpy as np
import torch

from worker.normals.crop import crop_matrix, from_crop, to_crop, unit
from worker.normals.net import WEIGHTS, NormalNet, load


@functools.lru_cache(maxsize=1)
def shipped() -> NormalNet:
    """The shipped weights (`net.WEIGHTS`), loaded once per process."""
    return load(WEIGHTS)


@torch.no_grad()
def estimate(image: np.ndarray, mask: np.ndarray, net: NormalNet | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
    """Normals of the person in one frame.

    image: (H, W, 3) uint8 RGB; mask: (H, W) the person (nonzero or True).
    Returns (normals (H, W, 3) float32 unit, camera frame: x right, y down, z forward,
    zero off the person; valid (H, W) bool: the person's pixels that got a normal)."""
    net = shipped() if net is None else net
    m = np.asarray(mask) > 0
    H, W = m.shape
    M = crop_matrix(m)
    mc = to_crop(m.astype(np.float32), M) > 0.5
    rgb = np.clip(to_crop(image, M), 0, 255) * mc[..., None]
    x = torch.cat([torch.from_numpy(np.ascontiguousarray(np.moveaxis(rgb, 2, 0)))[None] / 255,
                   torch.from_numpy(mc.astype(np.float32))[None, None]], 1)
    pred = net(x.float())[0].permute(1, 2, 0).numpy()
    n = unit(from_crop(pred, M, W, H))
    valid = m & (np.linalg.norm(n, axis=-1) > 0.5)
    return (n * valid[..., None]).astype(np.float32), valid
