"""The parts fusion's geometry: the head's offsets replace the body's where the face's
coverage is 1, the body's stay where it is 0, the seam between is a blend; the head-only
avatar keeps the head part's vertices, their skin and expressions, and a closed-up index."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from tests.helpers.avatars import synthetic_avatar
from worker.body.expressions import action_deltas
from worker.fitting.head import HeadFit
from worker.fusion.geometry import fuse_head, head_only, head_vertices


def _fit(av, coverage, offsets) -> HeadFit:
    names, _ = action_deltas()
    T = 3
    return HeadFit(np.arange(T), np.array([True, False, True]), np.tile(np.eye(4), (T, 1, 1)),
                   np.full((T, len(names)), 0.1, np.float32), tuple(names),
                   offsets.astype(np.float32), coverage.astype(np.float32),
                   np.zeros((T, 468), np.float32), av.camera)


def test_head_offsets_replace_the_body_s_over_a_seam():
    av = synthetic_avatar(frames=2)
    V = len(av.rest_vertices)
    cov = np.zeros(V)
    cov[:100], cov[100:200] = 1.0, 0.5
    head = np.zeros((V, 3))
    head[:200, 2] = 0.01 * cov[:200]
    out = fuse_head(av, _fit(av, cov, head), fps=5.0)
    assert np.allclose(out.offsets[:100], head[:100], atol=1e-7)  # the head's
    assert np.allclose(out.offsets[300:], av.offsets[300:])  # the body's
    assert np.allclose(out.offsets[150], 0.5 * av.offsets[150] + head[150], atol=1e-7)
    assert np.allclose(out.frame_offsets[:, :100], 0) and out.expressions.num_frames == 3
    assert out.expressions.fps == 5.0 and len(out.expressions.names) == 52


def test_a_head_alone():
    av = synthetic_avatar(frames=2)
    V = len(av.rest_vertices)
    fused = fuse_head(replace(av, frame_offsets=None), _fit(av, np.zeros(V),
                                                            np.zeros((V, 3))), fps=5.0)
    head, kept = head_only(fused)
    keep = head_vertices(av)
    assert np.array_equal(kept, np.flatnonzero(keep)) and 3000 < len(kept) < 6000
    assert head.faces.max() == len(kept) - 1 and head.faces.min() == 0
    assert np.array_equal(head.rest_vertices, av.rest_vertices[kept])
    assert head.expressions.deltas.shape == (52, len(kept), 3)
    assert np.abs(head.expressions.deltas).max() > 0.02  # the face's actions are kept
