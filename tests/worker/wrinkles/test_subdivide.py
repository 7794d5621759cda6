"""The avatar on the subdivided mesh: the same body, posed the same, its texture mapping
the same, and its avatar.glb still valid."""

from __future__ import annotations

import dataclasses

import numpy as np

from tests.helpers.avatars import synthetic_avatar
from tests.helpers.textures import known_texture, render_frames
from worker.export import gltf, validate
from worker.wrinkles.subdivide import subdivide


def test_subdivided_avatar_poses_renders_and_exports_like_the_original(tmp_path):
    av = synthetic_avatar(frames=2)
    fine = subdivide(av)
    V, F = len(av.rest_vertices), len(av.faces)
    E = len(np.unique(np.sort(np.concatenate([av.faces[:, [0, 1]], av.faces[:, [1, 2]],
                                              av.faces[:, [2, 0]]]), 1), axis=0))
    assert fine.rest_vertices.shape == (V + E, 3) and fine.faces.shape == (4 * F, 3)
    assert fine.frame_offsets.shape == (2, V + E, 3)
    np.testing.assert_allclose(fine.skin_weights.sum(1), 1, atol=1e-5)
    # the first V vertices are the original ones, posed exactly as before; the surface's
    # area stays within 0.2 % (the middles skinned with merged weights)
    p, q = av.posed(1), fine.posed(1)
    np.testing.assert_allclose(q[:V], p, atol=1e-5)
    tri_area = 0.5 * np.linalg.norm(np.cross(q[fine.faces[:, 1]] - q[fine.faces[:, 0]],
                                             q[fine.faces[:, 2]] - q[fine.faces[:, 0]]), axis=1)
    area0 = 0.5 * np.linalg.norm(np.cross(p[av.faces[:, 1]] - p[av.faces[:, 0]],
                                          p[av.faces[:, 2]] - p[av.faces[:, 0]]), axis=1)
    assert abs(tri_area.sum() / area0.sum() - 1) < 0.002
    # the texture maps the same: renders of both with a known texture agree
    tex = known_texture(256)
    a, ma = render_frames(av, tex)
    b, mb = render_frames(fine, tex)
    both = (ma[0] > 0) & (mb[0] > 0)
    assert both.sum() > 0.99 * (ma[0] > 0).sum()
    diff = np.abs(a[0].astype(int) - b[0].astype(int))[both]
    assert np.median(diff) <= 1 and (diff.max(1) > 40).mean() < 0.01
    fine = dataclasses.replace(fine, texture=tex)
    path = gltf.write_avatar_glb(fine, tmp_path / "avatar.glb")
    doc, _ = gltf.read_glb(path)
    assert len(doc["meshes"]) == 1
    if validate.available():
        assert validate.summary(validate.validate(path))["errors"] == 0
