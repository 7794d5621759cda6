"""The hands' seam: the blend weight is 1 well inside the hand region, 0 well outside it,
and ramps in between over a few rings of the mesh (no cut at the wrist)."""

from __future__ import annotations

import numpy as np

from tests.helpers.avatars import synthetic_avatar
from worker.fitting.hands import hand_region
from worker.fusion.hands import seam_weight


def test_the_wrist_seam_ramps():
    av = synthetic_avatar(frames=2)
    ids, _ = hand_region("L")
    w = seam_weight(av.faces, len(av.rest_vertices), ids)
    inside = np.zeros(len(w), bool)
    inside[ids] = True
    assert (w >= 0).all() and (w <= 1).all()
    assert np.median(w[inside]) == 1.0 and (w[~inside] > 0.5).sum() < 0.05 * inside.sum()
    ramp = (w > 0.02) & (w < 0.98)
    assert 10 < ramp.sum() < 400  # a band round the wrist, not the whole arm
    far = np.linalg.norm(av.rest_vertices - av.rest_vertices[ids].mean(0), axis=1) > 0.3
    assert (w[far] == 0).all()
