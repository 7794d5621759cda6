"""The gradient rectification network F (seed 000 Sec. 3.3.5, Fig. 3.5), small enough for
a CPU: a PointNet++-style encoder over fixed clusters of anny's vertices and a per-vertex
decoder with a skip connection.

Clusters are pre-defined, as in the seed: farthest-point samples of anny's rest mesh at
the default phenotype (`CLUSTERS` patches, about 6 cm apart, then `COMPONENTS`
components), every vertex in its nearest patch, every patch in its nearest component.
The encoder pools per-vertex features (mean and max) into patches, patches into
components, components into one global feature. The decoder runs per patch (its own
feature as the skip connection, its component's, the global one and a positional
encoding of its centre) and outputs a 3D update per patch (tanh, at most `MAX_STEP_M`
per axis); every vertex takes the inverse-distance blend of its 3 nearest patches'
updates (fixed weights), then two uniform-Laplacian passes over the mesh smooth it. The
update is so dense (vertices no frame sees get their patch's) and smooth by
construction, and training costs a patch decoder instead of a vertex one (measured:
the per-vertex decoder of the first version learned too slowly on a 2-core CPU).

Input: `worker.clothing.rectifier.features.vertex_features` (V, 14); output (V, 3)
metres, rest pose: the update of X (Eq. 3.7 with alpha = 1).
"""

from __future__ import annotations

import functools

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import nn

from worker.clothing.offsets import laplacian
from worker.clothing.rectifier.features import NUM_FEATURES

CLUSTERS = 512
COMPONENTS = 32
MAX_STEP_M = 0.12
POS_FREQS = 4


def _fps(points: np.ndarray, n: int) -> np.ndarray:
    picks = [0]
    dist = np.linalg.norm(points - points[0], axis=1)
    for _ in range(n - 1):
        i = int(dist.argmax())
        picks.append(i)
        dist = np.minimum(dist, np.linalg.norm(points - points[i], axis=1))
    return np.asarray(picks)


def _interp(points: np.ndarray, centres: np.ndarray, k: int = 3
            ) -> tuple[np.ndarray, np.ndarray]:
    d, j = cKDTree(centres).query(points, k)
    w = 1.0 / np.maximum(d, 1e-4)
    return j.astype(np.int64), (w / w.sum(1, keepdims=True)).astype(np.float32)


@functools.lru_cache(maxsize=1)
def topology() -> dict[str, torch.Tensor]:
    """The fixed clusters of anny's mesh: vertex -> patch (V,), patch -> component (C,),
    interpolation indices/weights (V, 3) for patches and components, the Laplacian."""
    from worker.body.model import model, rest_model

    m = model()
    rest = rest_model(torch.full((6,), 0.5))["rest_vertices"][0].detach().numpy()
    rest = rest.astype(np.float64)
    faces = m.faces.numpy().astype(np.int64)
    pc = rest[_fps(rest, CLUSTERS)]
    patch = cKDTree(pc).query(rest)[1]
    pc = np.stack([rest[patch == i].mean(0) for i in range(CLUSTERS)])
    cc = pc[_fps(pc, COMPONENTS)]
    comp = cKDTree(cc).query(pc)[1]
    cc = np.stack([pc[comp == i].mean(0) for i in range(COMPONENTS)])
    pj, pw = _interp(rest, pc)
    cj, cw = _interp(rest, cc)
    return {"patch": torch.tensor(patch), "comp": torch.tensor(comp),
            "pj": torch.tensor(pj), "pw": torch.tensor(pw),
            "cj": torch.tensor(cj), "cw": torch.tensor(cw),
            "lap": laplacian(faces, len(rest))}


def _mlp(*sizes: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers)


def _pool(x: torch.Tensor, index: torch.Tensor, n: int) -> torch.Tensor:
    """Mean and max of rows x (N, C) per group index (N,) -> (n, 2C)."""
    C = x.shape[1]
    s = torch.zeros(n, C).index_add_(0, index, x)
    cnt = torch.zeros(n).index_add_(0, index, torch.ones(len(index))).clamp(min=1)
    mx = torch.full((n, C), -1e4).index_reduce_(0, index, x, "amax", include_self=True)
    return torch.cat([s / cnt[:, None], mx], 1)


def positional(x: torch.Tensor, freqs: int = POS_FREQS) -> torch.Tensor:
    """(V, 3) metres -> (V, 6 * freqs) sines and cosines."""
    f = 2.0 ** torch.arange(freqs, dtype=x.dtype) * np.pi
    a = x[:, :, None] * f
    return torch.cat([torch.sin(a), torch.cos(a)], 2).reshape(len(x), -1)


class Rectifier(nn.Module):
    """F: per-vertex features (V, 14) -> rest-pose update (V, 3) metres."""

    def __init__(self, width: int = 32) -> None:
        super().__init__()
        w = width
        self.geo = _mlp(6, w // 2)
        self.grad = _mlp(NUM_FEATURES - 6, w // 2)
        self.local = _mlp(w, w)
        self.patch = _mlp(2 * w + 3, 2 * w, 2 * w)
        self.comp = _mlp(4 * w + 3, 2 * w, 2 * w)
        self.glob = _mlp(4 * w, 2 * w)
        dec_in = 2 * w + 2 * w + 2 * w + 6 * POS_FREQS
        self.dec1 = _mlp(dec_in, 2 * w)
        self.dec2 = _mlp(2 * w + dec_in, w)
        self.out = nn.Linear(w, 3)
        nn.init.zeros_(self.out.bias)
        nn.init.normal_(self.out.weight, std=1e-3)

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        topo = topology()
        patch, comp = topo["patch"], topo["comp"]
        pos = feats[:, :3]
        h = torch.cat([self.geo(feats[:, :6]), self.grad(feats[:, 6:])], 1)
        h = self.local(h)
        npatch, ncomp = int(patch.max()) + 1, int(comp.max()) + 1
        pcen = _pool(pos, patch, npatch)[:, :3]
        hp = self.patch(torch.cat([_pool(h, patch, npatch), pcen], 1))
        ccen = _pool(pcen, comp, ncomp)[:, :3]
        hc = self.comp(torch.cat([_pool(hp, comp, ncomp), ccen], 1))
        hg = self.glob(_pool(hc, torch.zeros(ncomp, dtype=torch.int64), 1))
        # decode per patch (skip connection from its own feature), then interpolate
        z = torch.cat([hp, hc[comp], hg.expand(npatch, -1), positional(pcen)], 1)
        y = self.dec2(torch.cat([self.dec1(z), z], 1))
        a = torch.tanh(self.out(y)) * MAX_STEP_M  # (P, 3)
        u = (a[topo["pj"]] * topo["pw"][..., None]).sum(1)
        lap = topo["lap"]
        for _ in range(2):
            u = u - 0.5 * torch.sparse.mm(lap, u)
        return u


def load(path) -> Rectifier:
    """The network with the weights at `path` (a torch state dict)."""
    net = Rectifier()
    net.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
    net.eval()
    return net
