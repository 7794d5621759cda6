"""Perception's identity check: one person's run of detections, not whoever the tracker
hands over to."""

import numpy as np

from worker.stages.perception import Perception, identity_segments, keep_one_person


def _person(cx: float, cy: float, height: float) -> np.ndarray:
    """33 MediaPipe landmarks (33, 4) of a standing person centred at the hips."""
    pts = np.zeros((33, 4), np.float32)
    pts[:, 0] = cx + np.linspace(-0.15, 0.15, 33) * height
    pts[:, 1] = cy + np.linspace(-0.5, 0.5, 33) * height
    pts[23, :2] = pts[24, :2] = (cx, cy)
    pts[:, 3] = 0.9
    return pts


def test_a_walker_then_somebody_else():
    t = np.arange(12) / 5.0  # 5 samples a second
    lm = np.full((12, 33, 4), np.nan, np.float32)
    found = np.zeros(12, bool)
    for i in range(8):  # walks left at 1 body height a second
        lm[i], found[i] = _person(1000 - 300 * t[i], 500, 300), True
    for i in (10, 11):  # after two lost frames the tracker sits on a person far away
        lm[i], found[i] = _person(750, 380, 280), True
    seg = identity_segments(lm, found, t)
    assert list(seg[:8]) == [0] * 8 and list(seg[8:10]) == [-1, -1]
    assert seg[10] == seg[11] == 1
    # a fast but steady walker stays one person
    fast = np.stack([_person(1000 - 900 * x, 500, 300) for x in t])
    assert set(identity_segments(fast, np.ones(12, bool), t)) == {0}

    masks = np.zeros((12, 8, 8), np.uint8)
    masks[found] = 1
    per = Perception(lm.copy(), np.zeros((12, 33, 3), np.float32), masks, found.copy())
    assert keep_one_person(per, t) == 2
    assert per.found.sum() == 8 and not per.found[10:].any() and per.masks[10:].sum() == 0


def _star(cx: float, cy: float, reach: float) -> np.ndarray:
    """Landmarks (33, 4) of a person with arms and legs spread: the skeleton's box is
    mostly background."""
    pts = np.zeros((33, 4), np.float32)
    pts[:, :2] = (cx, cy)
    pts[:, 3] = 0.9
    pts[11, :2], pts[12, :2] = (cx + 20, cy - 60), (cx - 20, cy - 60)  # shoulders
    pts[23, :2], pts[24, :2] = (cx + 15, cy + 20), (cx - 15, cy + 20)  # hips
    for (j, k), (dx, dy) in {(13, 15): (1, -0.6), (14, 16): (-1, -0.6),
                             (25, 27): (0.5, 1), (26, 28): (-0.5, 1)}.items():
        root = pts[11 if j == 13 else 12 if j == 14 else 23 if j == 25 else 24, :2]
        pts[j, :2] = root + np.array([dx, dy]) * reach / 2
        pts[k, :2] = root + np.array([dx, dy]) * reach
    return pts


def _draw_bones(pts: np.ndarray, size: int) -> np.ndarray:
    import cv2

    from worker.stages.perception import BONES

    mask = np.zeros((size, size), np.uint8)
    for a, b in BONES:
        cv2.line(mask, tuple(int(v) for v in pts[a, :2]), tuple(int(v) for v in pts[b, :2]),
                 1, 12)
    return mask


def test_mask_support_holds_for_spread_limbs_and_drops_a_ghost():
    from worker.stages.perception import MIN_MASK_SUPPORT, mask_support

    pts = _star(200, 200, 150)
    mask = _draw_bones(pts, 400)
    # the body covers a small share of its skeleton's box, yet the skeleton lies on it
    box = mask[int(pts[:, 1].min()):int(pts[:, 1].max()), int(pts[:, 0].min()):
               int(pts[:, 0].max())]
    assert box.mean() < 0.3
    assert mask_support(mask, pts) > 0.9
    # a skeleton over empty background (the mask is somebody else's) has no support
    assert mask_support(np.roll(mask, 150, axis=1), pts) < MIN_MASK_SUPPORT
    hidden = pts.copy()
    hidden[:, 3] = 0.1
    assert mask_support(mask, hidden) == 0.0
