"""The geometry of a parts job's avatar: one phenotype and one scale for every part, the
head's fitted face replacing the body's face with a blended seam.

Every part is fitted on the same anny body (the body video's phenotype, or anny's average
when only the head was filmed), so the parts already share their rest skeleton and their
scale: a head video alone cannot tell a head's size from its distance, and the body's is
kept. The head's shape offsets come with a coverage (`worker.fitting.head.HeadFit`): 1 on
the face, falling smoothly to 0 a few centimetres outside it. The fused offsets are

    D_fused = (1 - c) * D_body + c * D_head   (and each body frame's refinement * (1 - c)),

so the seam is a Gaussian ramp, not a cut; with no body video D_body is zero. The face's
expressions (anny's facial actions, `worker.body.expressions`) ride along as the avatar's
``expressions``.

A head video alone yields a head avatar: the head part of anny's mesh (neck included,
`worker.body.parts`), its triangles, skin and expressions cut out of the whole body
(`head_only`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from worker.body.avatar import Avatar
from worker.body.expressions import Expressions, action_deltas
from worker.body.parts import PART_INDEX, vertex_parts
from worker.fitting.head import HeadFit


def fuse_head(body: Avatar, fit: HeadFit, fps: float) -> Avatar:
    """`body` (the body video's avatar, or `rest_body`) with the head's face blended in and
    its expression track (`fit.weights` at `fps`) attached."""
    names, deltas = action_deltas()
    c = fit.coverage[:, None].astype(np.float32)
    offsets = ((1.0 - c) * body.offsets + fit.offsets).astype(np.float32)
    frame_offsets = None
    if body.frame_offsets is not None:
        frame_offsets = (body.frame_offsets * (1.0 - c)[None]).astype(np.float32)
    return replace(body, offsets=offsets, frame_offsets=frame_offsets,
                   expressions=Expressions(tuple(names), deltas, fit.weights, fps))


def seam_width_mm(fit: HeadFit, rest_vertices: np.ndarray) -> float:
    """Median distance (mm, rest pose) between the vertices where the face's coverage is
    0.9 and those where it is 0.1: how wide the blended seam is."""
    c = fit.coverage
    inner = rest_vertices[(c > 0.85) & (c < 0.95)]
    outer = rest_vertices[(c > 0.05) & (c < 0.15)]
    if not len(inner) or not len(outer):
        return 0.0
    d = np.linalg.norm(outer[:, None] - inner[None], axis=2).min(1)
    return float(np.median(d) * 1000)


def head_vertices(avatar: Avatar) -> np.ndarray:
    """(V,) bool, the head part's vertices (head and neck bones, `worker.body.parts`)."""
    lab = vertex_parts(avatar.skin_indices, avatar.skin_weights, avatar.bone_labels)
    return lab == PART_INDEX["head"]


def head_only(avatar: Avatar) -> tuple[Avatar, np.ndarray]:
    """The head part of `avatar` as an avatar of its own (same skeleton, UVs and camera):
    returns (it, (V',) int64 the kept vertices' indices in `avatar`)."""
    keep = head_vertices(avatar)
    faces = np.asarray(avatar.faces)
    fk = keep[faces].all(1)
    ids = np.flatnonzero(keep)
    new = np.full(len(keep), -1, np.int64)
    new[ids] = np.arange(len(ids))
    out = replace(
        avatar, rest_vertices=avatar.rest_vertices[ids], offsets=avatar.offsets[ids],
        faces=new[faces[fk]], face_uv=np.asarray(avatar.face_uv)[fk],
        skin_indices=avatar.skin_indices[ids], skin_weights=avatar.skin_weights[ids],
        frame_offsets=None if avatar.frame_offsets is None else avatar.frame_offsets[:, ids],
        expressions=None if avatar.expressions is None else avatar.expressions.subset(ids))
    return out, ids
