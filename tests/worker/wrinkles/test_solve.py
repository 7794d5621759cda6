"""The wrinkle solve on a small synthetic case: driven by a wavy surface's normals, the
smooth avatar's rendered normals come closer to the wavy surface's in a frame it did not
use."""

from __future__ import annotations

import dataclasses

import numpy as np

from tests.helpers.avatars import synthetic_avatar
from worker.normals.data import normal_error_deg, normal_map
from worker.render.raster import vertex_normals
from worker.wrinkles.solve import wrinkles


def test_estimated_normals_bring_the_folds_back():
    av = synthetic_avatar()  # 8 frames turning once, 256 x 384
    rest = av.rest_vertices + av.offsets
    n = vertex_normals(rest, av.faces)
    z = av.rest_vertices[:, 2]
    torso = (np.abs(av.rest_vertices[:, 0]) < 0.18) & (z > -0.3) & (z < 0.4)
    folds = 0.004 * np.sin(z * 2 * np.pi / 0.08) * torso  # 4 mm folds, 8 cm apart
    truth = dataclasses.replace(av, offsets=(av.offsets + folds[:, None] * n).astype(np.float32))
    used, held = np.array([0, 2]), 1
    maps = [normal_map(truth.posed(int(t)), av.faces, av.camera) for t in used]

    def error(a) -> float:
        return normal_error_deg(a.posed(held), a.faces, truth.posed(held), av.faces,
                                av.camera)[0]

    res = wrinkles(av, used, [m for m, _ in maps], [v for _, v in maps], iterations=20)
    before, after = error(av), error(res.avatar)
    assert res.energy_end < 0.7 * res.energy_start
    assert after < before - 0.5, (before, after)
    # the displacements follow the folds where the frames see them
    seen = res.seen & torso
    assert np.corrcoef(res.h[seen], folds[seen])[0, 1] > 0.5
