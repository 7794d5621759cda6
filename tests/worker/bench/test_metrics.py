"""Benchmark geometry: surface distances, alignment, joint errors, image scores."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from worker.bench import metrics as M
from worker.bench.subjects import body_model
from worker.render import vertex_normals


@pytest.fixture(scope="module")
def body():
    import torch

    m = body_model()
    with torch.no_grad():
        v = m(phenotype_kwargs=torch.full((1, 6), 0.5))["vertices"][0].double().numpy()
    return v, m.faces.numpy()


@pytest.fixture(scope="module")
def sphere():
    s = trimesh.creation.icosphere(subdivisions=4, radius=0.3)
    return np.asarray(s.vertices), np.asarray(s.faces)


def test_closest_point_is_exact_against_brute_force(sphere):
    v, f = sphere
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(300, 3)) * 0.2
    pts[:100] *= 3.0  # some far away, some inside
    pts[-100:] = pts[-100:] / np.linalg.norm(pts[-100:], axis=1, keepdims=True) * (
        0.3 + rng.normal(size=(100, 1)) * 1e-4)  # some within a fraction of a mm
    _, d, face = M.Surface(v, f).closest(pts)
    tri = v[f]
    brute = np.empty(len(pts))
    for i, p in enumerate(pts):
        q = M.closest_point_on_triangles(np.repeat(p[None], len(f), 0), tri[:, 0], tri[:, 1],
                                         tri[:, 2])
        brute[i] = np.linalg.norm(q - p, axis=1).min()
    np.testing.assert_allclose(d, brute, atol=1e-12)


def test_closest_point_takes_the_nearer_of_two_near_tied_triangles():
    # p is 0.2 mm from an edge of A and 0.22 mm straight below B: squared distances
    # 4e-8 and 4.84e-8 m^2. (trimesh.proximity.closest_point treats squared distances within
    # 1e-8 as a tie and takes the face whose normal points at p: B, 0.02 mm too far.)
    p = np.array([[-1e-4, 0.0, np.sqrt(0.75) * 2e-4]])
    zb = p[0, 2] + 2.2e-4
    v = np.array([[0, -1, 0], [0, 1, 0], [1, 0, 0],
                  [p[0, 0] - 1, -1, zb], [p[0, 0], 1, zb], [p[0, 0] + 1, -1, zb]], float)
    q, d, face = M.Surface(v, np.array([[0, 2, 1], [3, 4, 5]])).closest(p)
    assert face[0] == 0
    np.testing.assert_allclose(q[0], 0.0, atol=1e-15)
    assert d[0] == pytest.approx(2e-4, rel=1e-12)


def test_closest_point_on_triangle_regions():
    a, b, c = np.array([[0.0, 0, 0]]), np.array([[1.0, 0, 0]]), np.array([[0.0, 1, 0]])
    cases = {(0.2, 0.2, 0.5): (0.2, 0.2, 0.0), (-1, -1, 0): (0, 0, 0), (2, -0.5, 0): (1, 0, 0),
             (0.5, -1, 1): (0.5, 0, 0), (1, 1, 0): (0.5, 0.5, 0), (-0.5, 0.5, 0): (0, 0.5, 0)}
    for p, q in cases.items():
        got = M.closest_point_on_triangles(np.array([p], float), a, b, c)[0]
        np.testing.assert_allclose(got, q, atol=1e-12)


def test_mesh_against_itself_scores_zero(body):
    v, f = body
    assert M.point_to_surface(v[::7], v, f).max() < 1e-6
    assert M.chamfer(v, f, v, f, samples=3000) < 1e-6
    assert M.normal_consistency(v, f, v, f, samples=3000) == pytest.approx(1.0, abs=1e-9)


def test_offset_along_normals_by_5mm_scores_5mm(sphere, body):
    v, f = sphere
    off = v + 0.005 * vertex_normals(v, f)
    assert M.point_to_surface_mean(off, v, f) == pytest.approx(5.0, abs=0.2)
    assert M.chamfer(off, f, v, f, samples=4000) == pytest.approx(5.0, abs=0.2)
    bv, bf = body
    d = M.point_to_surface(bv[::5] + 0.005 * vertex_normals(bv, bf)[::5], bv, bf)
    # thin parts (fingers, ears) bring some offset points closer to other surface patches
    assert np.median(d) == pytest.approx(5.0, abs=0.2)
    assert d.max() <= 5.0 + 0.2


def test_alignment_undoes_translation_and_scale(body):
    v, f = body
    pred = 1.07 * (v - v.mean(0)) + [0.3, -0.2, 0.11]
    al = M.align_height_translation(pred, v, f)
    assert al.scale == pytest.approx(1 / 1.07, rel=1e-6)
    assert np.abs(al.apply(pred) - v).max() < 5e-4
    assert M.aligned_point_to_surface(pred[::3], v, f) < 0.5


def test_alignment_only_uses_translation(body):
    v, f = body
    th = np.radians(10)
    R = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    pred = v[::10] @ R.T
    # a rotation is not undone: the score stays well above zero
    assert M.aligned_point_to_surface(pred, v, f) > 3.0


def test_the_seed_001_alignment_also_undoes_a_turn(body):
    v, f = body
    th = np.radians(8)  # about the vertical axis, the turn a one-photo fit gets wrong
    R = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    pred = 1.05 * (v - v.mean(0)) @ R.T + [0.2, 0.1, -0.3]
    al = M.align_height_rigid(pred, v, f)
    assert al.scale == pytest.approx(1 / 1.05, rel=1e-6)
    assert np.abs(al.apply(pred) - v).max() < 3e-3
    strict = M.align_height_translation(pred, v, f)
    p2s = [M.point_to_surface_mean(a.apply(pred[::5]), v, f) for a in (al, strict)]
    assert p2s[0] < 0.5 < 3.0 < p2s[1]


def test_mpjpe_and_pa_mpjpe_on_known_transforms():
    rng = np.random.default_rng(0)
    gt = rng.normal(size=(5, 17, 3)) * 0.3
    shifted = gt + [0.01, 0.0, 0.0]
    assert M.mpjpe(shifted, gt) == pytest.approx(10.0)
    assert M.mpjpe(shifted, gt, root=0) == pytest.approx(0.0, abs=1e-9)
    q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    q *= np.sign(np.linalg.det(q))
    sim = 1.3 * gt @ q.T + [0.5, -1.0, 2.0]
    assert M.mpjpe(sim, gt) > 100.0
    assert M.pa_mpjpe(sim, gt) == pytest.approx(0.0, abs=1e-9)
    noisy = gt + rng.normal(size=gt.shape) * 0.02
    assert M.pa_mpjpe(noisy, gt) < M.mpjpe(noisy, gt)
    # one joint 30 mm off, the others exact: 30 / 17 mm
    one = gt[0].copy()
    one[3] += [0.0, 0.03, 0.0]
    assert M.mpjpe(one, gt[0]) == pytest.approx(30.0 / 17)


def test_silhouette_iou_and_psnr():
    a = np.zeros((10, 10), bool)
    b = np.zeros((10, 10), bool)
    a[:, :6] = True
    b[:, 4:] = True
    assert M.silhouette_iou(a, b) == pytest.approx(20 / 100)
    assert M.silhouette_iou(a, a) == 1.0
    img = np.full((8, 8, 3), 100.0)
    assert M.psnr(img, img) == float("inf")
    assert M.psnr(img + 10.0, img) == pytest.approx(10 * np.log10(255**2 / 100.0))
