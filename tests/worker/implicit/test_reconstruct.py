"""The body's core in the implicit occupancy: the hands' inside is occupied from a
shallower depth than the rest of the body's (they are thinner than twice the core's
depth), and nothing else changes."""

from __future__ import annotations

import numpy as np

from tests.helpers.avatars import anny_avatar
from worker.fitting import silhouette
from worker.implicit import net
from worker.implicit.features import make_scene
from worker.implicit.reconstruct import (
    CORE_LEVEL,
    THIN_CORE_DEPTH_M,
    body_occupancy,
    thin_vertices,
)
from worker.render.camera import look_at_camera


def test_the_hands_inside_is_core_from_a_shallower_depth():
    from worker.body.model import model

    cam = look_at_camera([0.0, -3.0, 0.9], [0.0, 0.0, 0.9], 256, 384, fov_y_deg=45.0)
    av = anny_avatar(np.tile(np.eye(4), (1, len(model().bone_labels), 1, 1)), cam, 1.0)
    body = cam.to_camera(av.posed(0, with_offsets=False))
    mask = silhouette.render_mask(av.posed(0), av.faces, cam).astype(np.uint8)
    photo = np.zeros((384, 256, 3), np.uint8)
    thin = thin_vertices(av)
    assert 0.1 * len(thin) < thin.sum() < 0.3 * len(thin)  # anny's fingers are finely meshed
    weights = net.load(net.WEIGHTS)
    args = (weights, body, av.faces, av.rest_vertices, cam.K, mask, photo, 96)
    plain, lo, h = body_occupancy(*args)
    cored, lo2, h2 = body_occupancy(*args, thin=thin)
    assert np.allclose(lo, lo2) and h == h2
    axes = [lo[a] + h * np.arange(plain.shape[a]) for a in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    sdf, near = make_scene(body, av.faces, av.rest_vertices, cam.K, mask, photo).body_sdf(pts)
    in_hand = thin[near] & (sdf < -THIN_CORE_DEPTH_M)
    assert in_hand.sum() > 10
    assert (cored.ravel()[in_hand] >= CORE_LEVEL).all()
    assert np.array_equal(cored.ravel()[~thin[near]], plain.ravel()[~thin[near]])
