"""The limb check on anny's own body: whole, it keeps every part; with a forearm cut off
(as the cleanup cut a piece off on a real photo) that part is reported lost."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from tests.helpers.avatars import anny_avatar
from worker.body.parts import PART_INDEX, vertex_parts
from worker.implicit.limbs import limb_scores


def _without(av, drop: np.ndarray):
    """The avatar with the vertices `drop` (V,) bool and their faces removed."""
    keep = ~drop
    faces = av.faces[keep[av.faces].all(1)]
    remap = np.cumsum(keep) - 1
    return replace(av, rest_vertices=av.rest_vertices[keep], offsets=av.offsets[keep],
                   skin_indices=av.skin_indices[keep], skin_weights=av.skin_weights[keep],
                   faces=remap[faces], face_uv=remap[faces])


def test_a_whole_body_keeps_every_limb_and_a_cut_forearm_is_missing():
    from worker.body.model import model

    av = anny_avatar(np.tile(np.eye(4), (1, len(model().bone_labels), 1, 1)), None, 1.0)
    whole = limb_scores(av, av)
    assert whole["limbs_missing"] == 0
    assert whole["components"] == 4  # anny's mesh: the body, the eyes and the eyelashes apart
    assert min(whole["limb_coverage"].values()) > 0.99
    parts = vertex_parts(av.skin_indices, av.skin_weights, av.bone_labels)
    cut = _without(av, (parts == PART_INDEX["lowerarm.L"]) | (parts == PART_INDEX["hand.L"]))
    got = limb_scores(cut, av)
    assert sorted(got["limbs_missing_names"]) == ["hand.L", "lowerarm.L"]
    assert got["limb_coverage"]["lowerarm.R"] > 0.99
