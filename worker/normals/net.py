"""The normal estimator: a small U-Net over the person crop.

Input (B, 4, S, S) float32: the crop's RGB (0..1, zero off the person) and the person mask
(0/1). Output (B, 3, S, S) float32 unit camera-frame normals (x right, y down, z forward).
Four levels (S, S/2, S/4, S/8), `WIDTH` channels at the top doubling down, two 3x3
convolutions per level with group normalisation; the output is the normalised sum of a
facing-the-camera prior (0, 0, -1) and the network's residual.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

WEIGHTS = Path(__file__).with_name("weights.pt")
WIDTH = 12
IN_CHANNELS = 4


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1), nn.GroupNorm(4, cout), nn.ReLU(),
                         nn.Conv2d(cout, cout, 3, padding=1), nn.GroupNorm(4, cout), nn.ReLU())


class NormalNet(nn.Module):
    """Crop (B, 4, S, S) -> unit normals (B, 3, S, S); S divisible by 8."""

    def __init__(self, width: int = WIDTH) -> None:
        super().__init__()
        w = [width, 2 * width, 4 * width, 8 * width]
        self.down = nn.ModuleList([_block(IN_CHANNELS, w[0]), _block(w[0], w[1]),
                                   _block(w[1], w[2]), _block(w[2], w[3])])
        self.up = nn.ModuleList([_block(w[3] + w[2], w[2]), _block(w[2] + w[1], w[1]),
                                 _block(w[1] + w[0], w[0])])
        self.head = nn.Conv2d(w[0], 3, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        h = x
        for i, blk in enumerate(self.down):
            h = blk(h if i == 0 else F.max_pool2d(h, 2))
            skips.append(h)
        for blk, s in zip(self.up, reversed(skips[:-1]), strict=True):
            h = blk(torch.cat([F.interpolate(h, size=s.shape[-2:], mode="bilinear",
                                             align_corners=False), s], 1))
        prior = torch.zeros_like(h[:, :3])
        prior[:, 2] = -1.0
        return F.normalize(prior + self.head(h), dim=1)


def inputs(rgb: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The network's input (B, 4, S, S) from rgb (B, 3, S, S) uint8 and mask (B, S, S)."""
    m = mask.float()[:, None]
    return torch.cat([rgb.float() / 255.0 * m, m], 1)


def load(path: Path = WEIGHTS) -> NormalNet:
    """The shipped estimator, in eval mode."""
    net = NormalNet()
    net.load_state_dict(torch.load(path, map_location="cpu", weights_only=True)["model"])
    return net.eval()
