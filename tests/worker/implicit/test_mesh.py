"""Marching cubes, the component cleanup, skin-weight transfer, unposing and the UV atlas
of the implicit surface, on synthetic shapes."""

from __future__ import annotations

import numpy as np
import pytest

from worker.body.model import lbs
from worker.implicit.mesh import (
    front_back_uv,
    largest_component,
    marching_cubes,
    signed_volume,
    transfer_skin,
    unpose,
)


def _grid(n: int = 40, h: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    lo = np.array([-0.2, -0.2, -0.2])
    ax = lo[0] + h * np.arange(n)
    X, Y, Z = np.meshgrid(ax, ax, ax, indexing="ij")
    return np.stack([X, Y, Z], -1), lo


def test_a_sphere_and_a_speck_give_the_sphere_closed_and_wound_outwards():
    p, lo = _grid()
    r = 0.12
    occ = (np.linalg.norm(p, axis=-1) < r).astype(np.float32)
    occ[np.linalg.norm(p - [0.17, 0.17, 0.17], axis=-1) < 0.02] = 1  # a detached speck
    v, f = marching_cubes(occ, lo, 0.01)
    v, f = largest_component(*marching_cubes(occ, lo, 0.01))
    assert np.abs(np.linalg.norm(v, axis=1) - r).max() < 0.012  # the speck is gone
    vol = signed_volume(v, f)
    assert vol == pytest.approx(4 / 3 * np.pi * r**3, rel=0.06)  # positive: outwards
    # closed: every edge is shared by exactly two faces
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert (counts == 2).all()


def test_no_surface_is_an_error():
    with pytest.raises(ValueError):
        marching_cubes(np.zeros((5, 5, 5)), np.zeros(3), 0.1)


def _two_bone_body() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points along x from -1 to 1: the left half on bone 0, the right on bone 1, a blend
    in the middle (K = 2 influences)."""
    x = np.linspace(-1, 1, 201)
    body = np.stack([x, np.zeros_like(x), np.zeros_like(x)], 1)
    w1 = np.clip((x + 0.1) / 0.2, 0, 1)
    return body, np.tile([0, 1], (len(x), 1)), np.stack([1 - w1, w1], 1).astype(np.float32)


def test_skin_weights_follow_the_nearest_body_part_and_sum_to_one():
    body, si, sw = _two_bone_body()
    pts = np.array([[-0.7, 0.05, 0.0], [0.6, -0.05, 0.02], [0.0, 0.1, 0.0]])
    idx, w = transfer_skin(pts, body, si, sw, bones=3, neighbours=6, influences=2)
    assert idx.shape == w.shape == (3, 2)
    assert np.allclose(w.sum(1), 1.0, atol=1e-6)
    dense = np.zeros((3, 3))
    np.put_along_axis(dense, idx, w, 1)
    assert dense[0, 0] > 0.99 and dense[1, 1] > 0.99  # each side its own bone
    assert 0.3 < dense[2, 0] < 0.7 and dense[2, 2] == 0  # the blend, smoothed; no bone 2


def test_unposing_then_skinning_gives_the_posed_points_back():
    body, si, sw = _two_bone_body()
    rest_bones = np.tile(np.eye(4), (2, 1, 1))
    rest_bones[1, 0, 3] = 0.0
    posed_bones = rest_bones.copy()
    c, s = np.cos(0.5), np.sin(0.5)
    posed_bones[1, :3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    posed_bones[1, :3, 3] = [0.0, 0.1, 0.0]
    rng = np.random.default_rng(0)
    rest = body + rng.normal(0, 0.02, body.shape)
    posed = lbs(rest, si, sw, posed_bones, rest_bones)
    back = unpose(posed, si, sw, posed_bones, rest_bones)
    assert np.abs(back - rest).max() < 1e-6  # lbs blends in float32 weights


def test_the_uv_atlas_puts_front_faces_left_and_back_faces_right():
    pix = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])
    faces = np.array([[0, 1, 2], [1, 3, 2]])
    normals = np.array([[0, 0, -1.0], [0, 0, 1.0]])  # the first faces the camera
    uv, face_uv = front_back_uv(pix, normals, faces)
    assert uv.shape == (8, 2) and face_uv.shape == (2, 3)
    assert (uv[face_uv[0], 0] < 0.5).all() and (uv[face_uv[1], 0] > 0.5).all()
    assert ((uv >= 0) & (uv <= 1)).all()
    assert uv[0, 1] > uv[4, 1]  # image top is v up
