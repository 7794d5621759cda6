"""View-consistent part masks on a synthetic clothed body in five views: the naked fitted
body's parts, voted, refined against the clothed person masks and reconciled on the visual
hull, agree with the clothed body's true part render."""

from __future__ import annotations

import functools

import numpy as np

from tests.helpers.scenes import scene
from worker.body import parts
from worker.clothing import partmasks as PM


@functools.lru_cache(maxsize=1)
def _maps():
    s = scene()
    lab = parts.anny_vertex_parts()
    v = s.avatar.posed(0)
    masks = s.masks[:, 0]
    flab = parts.face_parts(s.avatar.faces, lab)
    raw = np.stack([PM.render_parts(v, s.avatar.faces, flab, c)[0] for c in s.cameras])
    refined = PM.part_masks(v, s.avatar.faces, lab, s.cameras, masks, consistent=False)
    consistent, hull = PM.reconcile(refined, masks, s.cameras, v, lab)
    return s, raw, refined, consistent, hull


def test_refined_labels_cover_exactly_the_person_mask():
    s, _, refined, consistent, _ = _maps()
    for out in (refined, consistent):
        assert out.shape == s.masks[:, 0].shape and out.dtype == np.int8
        assert ((out >= 0) == s.masks[:, 0]).all()


def test_part_masks_agree_with_the_true_part_render():
    s, raw, refined, consistent, _ = _maps()
    truth = s.truth_parts[:, 0]
    fg = s.masks[:, 0]
    acc = {k: float((m == truth)[fg].mean()) for k, m in
           (("raw", raw), ("refined", refined), ("consistent", consistent))}
    iou = PM.part_iou(consistent, truth)
    # measured (240x320, 5 views): pixel accuracy raw 0.830, refined 0.960, consistent
    # 0.967; per-part IoU of the consistent maps 0.857 (hand.R) to 0.978 (head)
    assert acc["raw"] < acc["refined"] <= acc["consistent"]
    assert acc["consistent"] > 0.95
    assert np.nanmin(iou) > 0.82 and np.nanmean(iou) > 0.92


def test_visual_hull_contains_the_true_surface():
    s, _, _, _, hull = _maps()
    from scipy.spatial import cKDTree

    d, _ = cKDTree(hull.points).query(s.clothed[0])
    # every true surface point lies within a few voxels of the hull's surface layer
    assert np.percentile(d, 95) < 4 * hull.voxel
    # the hull's labels are the true parts of the clothed surface nearest to them, and
    # the views mostly agree on them (measured: 0.971 right, 0.878 with agreement >= 0.8)
    _, near = cKDTree(s.clothed[0]).query(hull.points)
    assert (hull.labels == parts.anny_vertex_parts()[near]).mean() > 0.95
    assert (hull.agreement >= 0.8).mean() > 0.8


def test_fill_nearest_and_vote():
    lab = np.full((5, 7), -1, np.int8)
    lab[:, :2] = 3
    lab[:, 5:] = 4
    where = np.ones((5, 7), bool)
    where[0, 0] = False
    out = PM.fill_nearest(lab, where)
    assert out[2, 2] == 3 and out[2, 4] == 4 and out[0, 0] == -1
    voted, count = PM.vote(lab, 1)
    assert voted[2, 2] == 3 and count[2, 3] == 0 and voted[2, 3] == -1
