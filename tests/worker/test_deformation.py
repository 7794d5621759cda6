"""The embedded deformation graph and the semantic silhouette fit, on the synthetic clothed
body of `tests.helpers.scenes` (naked fitted body, known clothing offset, five views)."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.helpers.scenes import scene
from worker.bench.metrics import Surface
from worker.body import parts
from worker.clothing import deformation as D
from worker.clothing.partmasks import part_masks

FIT, HELD = [0, 1, 2, 3], 4
FAST = D.schedule((0.08, 0.04), steps=2)


@functools.lru_cache(maxsize=1)
def _setup():
    s = scene()
    av = s.avatar
    lab = parts.anny_vertex_parts()
    adj = parts.adjacency(av.bone_labels, av.bone_parents)
    v = av.posed(0).astype(np.float64)
    return s, lab, adj, v


@functools.lru_cache(maxsize=1)
def _fitted():
    s, lab, adj, v = _setup()
    cams = [s.cameras[i] for i in FIT]
    targets = part_masks(v, s.avatar.faces, lab, cams, s.masks[FIT, 0])
    return D.fit(v, s.avatar.rest_vertices, s.avatar.faces, lab, adj, cams, targets, FAST)


def test_graph_covers_the_body_at_its_spacing_and_respects_parts():
    s, lab, adj, v = _setup()
    counts = []
    for spacing in (0.08, 0.04):
        g = D.build_graph(v, s.avatar.rest_vertices, lab, adj, spacing)
        counts.append(g.num_nodes)
        rest_nodes = s.avatar.rest_vertices[g.node_vertex]
        d = np.linalg.norm(s.avatar.rest_vertices[:, None] - rest_nodes[None], axis=2).min(1)
        assert d.max() < spacing + 1e-9
        np.testing.assert_allclose(g.vertex_weights.sum(1), 1.0, atol=1e-12)
        used = g.vertex_weights > 0
        assert adj[lab[:, None].repeat(g.vertex_nodes.shape[1], 1)[used],
                   g.node_parts[g.vertex_nodes][used]].all()
        np.testing.assert_array_equal(g.nodes, v[g.node_vertex])
    # measured: 134 nodes at 80 mm, 511 at 40 mm, 1876 at 20 mm (the paper: ~200 to 2500)
    assert 100 < counts[0] < 200 and 400 < counts[1] < 650


def test_zero_parameters_are_the_identity_and_a_shared_affine_map_is_reproduced():
    s, lab, adj, v = _setup()
    g = D.build_graph(v, s.avatar.rest_vertices, lab, adj, 0.08)
    B = D.blend_matrix(g, v)
    zero = np.zeros((g.num_nodes, D.NODE_PARAMS))
    np.testing.assert_array_equal(D.deform(g, zero, v, B), v)
    # every node the same rotation about the origin: v' = R v (the blend is affine-exact)
    R = Rotation.from_rotvec([0.1, -0.2, 0.05]).as_matrix()
    p = np.zeros_like(zero)
    p[:, :9] = (R - np.eye(3)).ravel()
    p[:, 9:] = g.nodes @ R.T - g.nodes
    np.testing.assert_allclose(D.deform(g, p, v, B), v @ R.T, atol=1e-10)
    # ... which costs nothing in smoothness or rigidity
    assert np.abs(D.smooth_rows(g, p, 1.0)[1]).max() < 1e-12
    assert np.abs(D.rigid_rows(g, p, 1.0)[1]).max() < 1e-12


def test_jacobians_match_finite_differences():
    s, lab, adj, v = _setup()
    g = D.build_graph(v, s.avatar.rest_vertices, lab, adj, 0.08)
    B = D.blend_matrix(g, v)
    cam = s.cameras[0]
    m = D.match(v, s.avatar.faces, lab, cam, s.truth_parts[0, 0], 30.0)
    assert len(m.vertex) > 200
    rng = np.random.default_rng(0)
    x = rng.normal(0, 0.02, g.num_nodes * D.NODE_PARAMS)
    dx = rng.normal(0, 1e-6, x.shape)

    def data(xx):
        return D.data_rows(m, v + (B @ xx).reshape(-1, 3), cam, B, 20.0)

    for fn in (data, lambda xx: D.rigid_rows(g, xx.reshape(-1, 12), 3.0),
               lambda xx: D.smooth_rows(g, xx.reshape(-1, 12), 3.0)):
        J, r = fn(x)
        _, r2 = fn(x + dx)
        np.testing.assert_allclose(r2 - r, J @ dx, rtol=1e-3, atol=1e-12)


def test_matches_are_part_and_normal_aware():
    s, lab, _, v = _setup()
    cam = s.cameras[1]
    target = s.truth_parts[1, 0]
    m = D.match(v, s.avatar.faces, lab, cam, target, 30.0)
    got = target[m.target[:, 1].astype(int), m.target[:, 0].astype(int)]
    np.testing.assert_array_equal(got, lab[m.vertex])  # same part
    pix, _ = cam.project(v[m.vertex])
    # the naked body lies inside the clothed mask: targets are outwards along the normal
    assert np.median(((m.target - pix) * m.normal).sum(1)) > 0
    assert m.inner > 0  # seams between parts were found and left out


def test_deformation_lowers_held_out_silhouette_and_surface_error():
    s, lab, adj, v = _setup()
    res = _fitted()
    faces = s.avatar.faces
    iou0, be0 = D.silhouette_scores(v, faces, s.cameras[HELD], s.masks[HELD, 0])
    iou1, be1 = D.silhouette_scores(res.vertices, faces, s.cameras[HELD], s.masks[HELD, 0])
    truth = Surface(s.clothed[0], faces)
    e0 = truth.closest(v[::2])[1].mean() * 1000  # mm, every other vertex
    e1 = truth.closest(res.vertices[::2])[1].mean() * 1000
    print(f"held-out IoU {iou0:.4f} -> {iou1:.4f}, boundary {be0:.2f} -> {be1:.2f} px, "
          f"surface {e0:.2f} -> {e1:.2f} mm, {res.seconds:.1f} s, {res.levels}")
    assert iou1 > iou0 + 0.04 and be1 < 0.7 * be0
    assert e1 < 0.85 * e0
    assert [lv["nodes"] for lv in res.levels] == [134, 511]


@pytest.mark.parametrize("n", [3])
def test_schedule_follows_the_paper(n):
    lv = D.schedule(steps=2)
    assert len(lv) == n
    assert [x.spacing for x in lv] == [0.08, 0.04, 0.02]
    assert lv[0].lambda_m == 20 and lv[-1].lambda_m == pytest.approx(80)
    assert lv[0].lambda_r == 10 and lv[-1].lambda_r == pytest.approx(0.8)


def test_target_contours_leave_out_borders_with_touching_parts():
    ix = parts.PART_INDEX
    s, _, adj, _ = _setup()
    lab = np.full((40, 60), -1, np.int8)
    lab[5:35, 5:55] = ix["torso"]
    lab[15:25, 20:30] = ix["hand.L"]  # a hand over the torso: a silhouette
    lab[15:25, 30:40] = ix["lowerarm.L"]  # the forearm it joins: a seam
    pts, _ = D.contour_normals(lab, adj)
    hand = {tuple(p) for p in pts[ix["hand.L"]].astype(int)}
    assert (20, 20) in hand and (25, 15) in hand  # borders with the torso
    assert (29, 20) not in hand  # the border with the forearm
    all_pts, _ = D.contour_normals(lab)
    assert (29, 20) in {tuple(p) for p in all_pts[ix["hand.L"]].astype(int)}
