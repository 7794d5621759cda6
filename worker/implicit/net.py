"""The implicit occupancy network (seed 001 Sec. 3, small): a tiny CNN over the image
crop (the person mask, the photo's colours in it, the fitted body's silhouette and
normals) gives pixel-aligned features, a tiny 3D CNN over the fitted body's semantic voxel
grid gives voxel-aligned features, and an MLP maps both (plus the body's signed distance
and the depth) to the occupancy logit of a point."""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from worker.implicit.features import IMAGE_CHANNELS, VOXEL_CHANNELS

WEIGHTS = Path(__file__).with_name("weights.pt")  # the shipped weights
PIXEL_FEATURES = 8
VOXEL_FEATURES = 8
HIDDEN = 64


class ImplicitNet(nn.Module):
    """Occupancy logits of query points from a photo's `worker.implicit.features.Scene`."""

    def __init__(self) -> None:
        super().__init__()
        self.image = nn.Sequential(
            nn.Conv2d(IMAGE_CHANNELS, 8, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(8, 16, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(16, PIXEL_FEATURES, 3, padding=1))
        self.voxels = nn.Sequential(
            nn.Conv3d(VOXEL_CHANNELS, 8, 3, padding=1), nn.ReLU(),
            nn.Conv3d(8, VOXEL_FEATURES, 3, padding=1))
        self.mlp = nn.Sequential(
            nn.Linear(PIXEL_FEATURES + VOXEL_FEATURES + 2, HIDDEN), nn.ReLU(),
            nn.Linear(HIDDEN, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, 1))

    def encode(self, image: torch.Tensor, grid: torch.Tensor) -> tuple[torch.Tensor,
                                                                        torch.Tensor]:
        """Feature maps: image (B, 8, S, S) -> (B, 8, S/4, S/4); grid (B, 5, G, G, G) ->
        (B, 8, G, G, G)."""
        return self.image(image), self.voxels(grid)

    def decode(self, maps: tuple[torch.Tensor, torch.Tensor], gc: torch.Tensor,
               uv: torch.Tensor, extra: torch.Tensor) -> torch.Tensor:
        """Logits (B, N) at points given by grid coordinates gc (B, N, 3) x y z in -1..1,
        crop coordinates uv (B, N, 2) in -1..1 and extra (B, N, 2) (see
        `Scene.point_inputs`)."""
        fi, fv = maps
        pix = F.grid_sample(fi, uv[:, :, None, :], align_corners=False)[..., 0]  # (B, C, N)
        vox = F.grid_sample(fv, gc[:, :, None, None, :], align_corners=False)[..., 0, 0]
        x = torch.cat([pix.transpose(1, 2), vox.transpose(1, 2), extra], -1)
        return self.mlp(x)[..., 0]

    def forward(self, image, grid, gc, uv, extra) -> torch.Tensor:
        return self.decode(self.encode(image, grid), gc, uv, extra)


def load(path: Path = WEIGHTS) -> ImplicitNet:
    """The network with the weights at `path` (FileNotFoundError when there are none)."""
    net = ImplicitNet()
    state = torch.load(path, map_location="cpu", weights_only=True)
    net.load_state_dict(state["model"] if "model" in state else state)
    return net.eval()


def widen_from(net: ImplicitNet, path: Path) -> list[str]:
    """Start `net` from the weights at `path` of a network that saw fewer image channels
    (the first ones of ours, in the same order): the image CNN's first filters get zeros
    for the new channels, so the start computes what the old network did. Returns the
    names of the widened tensors."""
    old = torch.load(path, map_location="cpu", weights_only=True)
    old = old.get("model", old)
    new = net.state_dict()
    widened = []
    for k, v in old.items():
        if v.shape != new[k].shape:
            if v.dim() != 4 or v.shape[1] > new[k].shape[1] or v.shape[0] != new[k].shape[0]:
                raise ValueError(f"{k}: {tuple(v.shape)} does not widen to "
                                 f"{tuple(new[k].shape)}")
            w = torch.zeros_like(new[k])
            w[:, :v.shape[1]] = v
            v = w
            widened.append(k)
        new[k] = v
    net.load_state_dict(new)
    return widened
