"""Whether a clothed mesh kept every limb of the fitted body (seed 001's failure mode of
pixel-only methods: broken or missing limbs), with no ground truth.

Each vertex of the body and of the clothed mesh gets its body part from its skinning
weights (`worker.body.parts.vertex_parts`; the clothed mesh's weights are carried over from
the nearest body vertices). A part is kept when at least `KEPT_SHARE` of the body's
vertices of that part have a clothed-mesh vertex of the same part within `REACH_M`: a limb
the cleanup dropped, or that the occupancy left out, has none near it.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from worker.body.avatar import Avatar
from worker.body.parts import PARTS, vertex_parts
from worker.implicit.mesh import vertex_components

REACH_M = 0.06  # a body vertex is covered by clothed-mesh vertices this close, metres
KEPT_SHARE = 0.5  # share of a part's body vertices that must be covered


def part_coverage(clothed: Avatar, body: Avatar) -> dict[str, float]:
    """Per body part (`worker.body.parts.PARTS`), the share of the body's vertices of that
    part that have a clothed-mesh vertex of the same part within `REACH_M`, both in frame
    0 (world, metres). clothed: the clothed avatar; body: the fitted naked body."""
    bv = body.posed(0, with_offsets=False)
    cv = clothed.posed(0)
    bp = vertex_parts(body.skin_indices, body.skin_weights, body.bone_labels)
    cp = vertex_parts(clothed.skin_indices, clothed.skin_weights, clothed.bone_labels)
    out: dict[str, float] = {}
    for i, name in enumerate(PARTS):
        mine = bp == i
        theirs = cp == i
        if not mine.any():
            continue
        if not theirs.any():
            out[name] = 0.0
            continue
        d, _ = cKDTree(cv[theirs]).query(bv[mine], workers=1)
        out[name] = float((d <= REACH_M).mean())
    return out


def components(faces: np.ndarray, vertices: int) -> int:
    """Connected components (by shared vertices) of a mesh with `vertices` vertices and
    faces (F, 3), counting only vertices some face uses."""
    _, label = vertex_components(faces, vertices)
    return int(len(np.unique(label[np.unique(faces)])))


def limb_scores(clothed: Avatar, body: Avatar) -> dict:
    """limbs_missing: how many body parts the clothed mesh lost (coverage below
    `KEPT_SHARE`), limbs_missing_names: which, limb_coverage: the share per part,
    components: the clothed mesh's connected pieces (1 when whole)."""
    cov = part_coverage(clothed, body)
    lost = [k for k, v in cov.items() if v < KEPT_SHARE]
    return {"limbs_missing": len(lost), "limbs_missing_names": lost,
            "limb_coverage": {k: round(v, 3) for k, v in cov.items()},
            "components": components(clothed.faces, len(clothed.rest_vertices))}
