"""What the implicit network sees, on a synthetic sphere "body": the semantic voxels, the
signed distance, the per-point inputs; and the network's shapes and gradients."""

from __future__ import annotations

import numpy as np
import torch

from worker.implicit.features import CROP, GRID, IMAGE_CHANNELS, VOXEL_CHANNELS, make_scene
from worker.implicit.net import ImplicitNet


def _sphere(r: float = 0.3, n: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere (vertices (V, 3), faces wound outwards) of radius r at the origin."""
    th = np.linspace(0, np.pi, n)[1:-1]
    ph = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    v = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    v = np.concatenate([v, [[0, 0, 1], [0, 0, -1]]]) * r
    rows, cols = len(th), len(ph)
    f = []
    for i in range(rows - 1):
        for j in range(cols):
            a, b = i * cols + j, i * cols + (j + 1) % cols
            c, d = a + cols, b + cols
            f += [[a, c, b], [b, c, d]]
    top, bot = len(v) - 2, len(v) - 1
    for j in range(cols):
        f.append([top, j, (j + 1) % cols])
        base = (rows - 1) * cols
        f.append([bot, base + (j + 1) % cols, base + j])
    return v, np.array(f)


def _scene():
    v, f = _sphere()
    body = v + [0.0, 0.0, 3.0]  # 3 m in front of the camera
    K = np.array([[400.0, 0, 160], [0, 400.0, 120], [0, 0, 1]])
    mask = np.zeros((240, 320), np.uint8)
    mask[60:180, 100:220] = 1
    photo = np.zeros((240, 320, 3), np.uint8)
    photo[..., 0] = 200  # red everywhere: only the part inside the mask is seen
    return make_scene(body, f, v, K, mask, photo), body


def test_the_semantic_voxels_and_the_signed_distance_of_a_sphere():
    sc, body = _scene()
    assert sc.grid.shape == (VOXEL_CHANNELS, GRID, GRID, GRID)
    assert sc.image.shape == (IMAGE_CHANNELS, CROP, CROP)
    # the body's silhouette is inside the crop, centred
    sil = sc.image[1]
    ys, xs = np.nonzero(sil > 0.5)
    assert abs(xs.mean() - CROP / 2) < 3 and abs(ys.mean() - CROP / 2) < 3
    # the colours are the photo's inside the mask, black outside it
    inside = sc.image[0] > 0.99
    assert np.allclose(sc.image[2][inside], 200 / 255, atol=1e-3)
    assert np.all(sc.image[2][sc.image[0] < 0.01] == 0) and np.all(sc.image[3:5] == 0)
    # the body's normals: unit on the body, facing the camera (negative z), zero off it
    on = sil > 0.99
    n = sc.image[5:8][:, on]
    assert np.allclose(np.linalg.norm(n, axis=0), 1, atol=0.05) and (n[2] < 0).all()
    assert np.all(sc.image[5:8][:, sil < 0.01] == 0)
    # inside voxels: the sphere's volume share of the box (4/3 pi r^3 / box volume)
    box = np.prod(sc.hi - sc.lo)
    share = 4 / 3 * np.pi * 0.3**3 / box
    assert abs(sc.grid[0].mean() - share) < 0.03
    c = np.array([0.0, 0.0, 3.0])
    sdf, _ = sc.body_sdf(np.array([c, c + [0.5, 0, 0], c + [0, 0.29, 0]]))
    assert sdf[0] < -0.25 and 0.15 < sdf[1] < 0.25 and abs(sdf[2]) < 0.03  # nearest vertex


def test_point_inputs_map_the_box_and_the_crop_to_minus_one_one():
    sc, body = _scene()
    pts = np.array([sc.lo + 1e-6, sc.hi - 1e-6, (sc.lo + sc.hi) / 2])
    gc, uv, extra = sc.point_inputs(pts)
    assert np.allclose(gc[0], -1, atol=1e-4) and np.allclose(gc[1], 1, atol=1e-4)
    assert np.allclose(gc[2], 0, atol=1e-6) and np.allclose(uv[2], 0, atol=0.02)
    assert extra[2, 0] == -1  # deep inside: clipped
    assert gc.dtype == uv.dtype == extra.dtype == np.float32


def test_the_network_gives_one_logit_a_point_and_learns():
    sc, _ = _scene()
    net = ImplicitNet()
    n_params = sum(p.numel() for p in net.parameters())
    assert n_params < 50_000  # small weights: 4 bytes each
    rng = np.random.default_rng(0)
    pts = rng.uniform(sc.lo, sc.hi, (256, 3))
    occ = torch.tensor(sc.body_sdf(pts)[0] < 0, dtype=torch.float32)[None]
    ins = [torch.from_numpy(x)[None] for x in sc.point_inputs(pts)]
    img, grid = torch.from_numpy(sc.image)[None], torch.from_numpy(sc.grid)[None]
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    losses = []
    for _ in range(15):
        logit = net(img, grid, *ins)
        loss = torch.nn.functional.binary_cross_entropy_with_logits(logit, occ)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert logit.shape == (1, 256)
    assert losses[-1] < 0.5 * losses[0]
