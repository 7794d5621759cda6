"""Where offsets may grow, and the mesh operators the shape solver uses."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from worker.body import model as body
from worker.clothing import offsets


def rest_mesh():
    m = body.model()
    out = m(pose_parameters=torch.eye(4).repeat(1, len(m.bone_labels), 1, 1))
    return out["rest_vertices"][0].numpy(), m.faces.numpy().astype(np.int64)


def test_regions_keep_face_and_hands_fixed_but_let_hair_grow():
    rest, faces = rest_mesh()
    reg = offsets.regions(rest, faces)
    assert reg.hands.sum() > 500 and reg.face.sum() > 200
    assert not (reg.free & reg.hands).any() and not (reg.free & reg.face).any()
    top = rest[:, 2].argmax()  # the crown of the head: hair grows there
    assert reg.free[top]
    assert reg.free.mean() > 0.45  # measured 0.53: the hands hold many vertices


def test_laplacian_annihilates_constants_and_mirror_is_an_involution():
    rest, faces = rest_mesh()
    lap = offsets.laplacian(faces, len(rest))
    ones = torch.ones(len(rest), 1)
    assert torch.sparse.mm(lap, ones).abs().max() < 1e-5
    mir = offsets.mirror_map(rest)
    assert (mir[mir] == np.arange(len(rest))).mean() > 0.95
    assert np.abs(rest[mir, 0] + rest[:, 0]).mean() < 0.002


def test_matching_at_half_size_gives_the_frames_pixels():
    """`observe` at scale 0.5 (option outline_side) renders and matches at half size, and
    its targets land where the full-size match puts them, in the frame's pixels."""
    from dataclasses import replace

    from tests.helpers.avatars import anny_avatar, normal_offsets, silhouettes, turning_poses
    from worker.render.camera import look_at_camera
    from worker.render.raster import vertex_normals

    cam = look_at_camera([0.0, -3.0, 0.1], [0.0, 0.0, 0.0], 320, 448, fov_y_deg=45.0)
    av = anny_avatar(turning_poses(1, 30.0), cam, fps=10.0)
    mask = silhouettes(replace(av, offsets=normal_offsets(
        av, np.full(len(av.rest_vertices), 0.03))))[0]
    normals = vertex_normals(av.rest_vertices, av.faces)
    zero = np.zeros(len(av.rest_vertices))
    assert offsets.working_scale(cam, None) == 1.0 and offsets.working_scale(cam, 224) == 0.5
    full = offsets.observe(av, 0, av.rest_vertices, zero, normals, mask, 40.0)
    half = offsets.observe(av, 0, av.rest_vertices, zero, normals, mask, 40.0, scale=0.5)
    assert len(half.vertices) > 0.3 * len(full.vertices) > 30
    # the same vertex's target, full size against half size: pixels of the same frame
    common, i, j = np.intersect1d(full.vertices, half.vertices, return_indices=True)
    gap = np.linalg.norm(full.targets[i] - half.targets[j], axis=1)
    # measured: 533 matches full size, 424 half size, 151 vertices in both, median 2.5 px
    # apart (one half-size pixel is two of the frame's)
    assert len(common) > 50 and np.median(gap) < 4.0, np.median(gap)


def test_solve_energy_and_gradient_match_autograd():
    """The solver's hand-written energy and gradient (numpy, all observations in one
    array) equal torch autograd over the energy written term by term, per observation."""
    from dataclasses import replace

    from tests.helpers.avatars import anny_avatar, normal_offsets, silhouettes, turning_poses
    from worker.render.camera import look_at_camera
    from worker.render.raster import vertex_normals

    cam = look_at_camera([0.0, -3.0, 0.1], [0.0, 0.0, 0.0], 240, 320, fov_y_deg=45.0)
    av = anny_avatar(turning_poses(2, 40.0), cam, fps=10.0)
    n = len(av.rest_vertices)
    masks = silhouettes(replace(av, offsets=normal_offsets(av, np.full(n, 0.03))))
    normals = vertex_normals(av.rest_vertices, av.faces)
    rng = np.random.default_rng(0)
    d0 = rng.uniform(0.0, 0.02, n)
    obs = [offsets.observe(av, t, av.rest_vertices, d0, normals, masks[t], 30.0)
           for t in range(2)]
    assert all(len(o.vertices) > 30 for o in obs)
    free = offsets.regions(av.rest_vertices, av.faces).free
    lap = offsets.laplacian(av.faces, n)
    mir = offsets.mirror_map(av.rest_vertices)
    w = offsets.OffsetWeights()
    d = d0 + rng.normal(0.0, 0.005, n)
    e, g = offsets._Energy(obs, d0, free, lap, mir, cam, w)(d)

    dt = torch.tensor(d, dtype=torch.float64, requires_grad=True)
    dd = dt * torch.tensor(free, dtype=torch.float64)
    diag = float(np.hypot(cam.width, cam.height))
    ref = torch.zeros((), dtype=torch.float64)
    for o in obs:
        base = torch.tensor(o.base, dtype=torch.float64)
        dirn = torch.tensor(o.direction, dtype=torch.float64)
        uv, _ = cam.project_torch(base + dd[torch.tensor(o.vertices), None] * dirn)
        ref = ref + (((uv - torch.tensor(o.targets, dtype=torch.float64)) / diag) ** 2).sum()
    ref = ref / sum(len(o.vertices) for o in obs) * w.data
    lap_d = torch.sparse.mm(lap.double(), dd[:, None])[:, 0]
    ref = ref + w.laplacian * (lap_d**2).sum()
    ref = ref + w.symmetry * ((dd - dd[torch.tensor(mir)]) ** 2).sum()
    ref = ref + w.step * ((dd - torch.tensor(d0)) ** 2).sum() + w.l2 * (dd**2).sum()
    ref.backward()
    assert e == pytest.approx(float(ref.detach()), rel=1e-6)
    np.testing.assert_allclose(g, dt.grad.numpy(), rtol=1e-5, atol=1e-9 * np.abs(g).max())
