"""The checks on one detection: its person mask must hold its skeleton."""

import numpy as np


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

    from worker.perception.pose import BONES

    mask = np.zeros((size, size), np.uint8)
    for a, b in BONES:
        cv2.line(mask, tuple(int(v) for v in pts[a, :2]), tuple(int(v) for v in pts[b, :2]),
                 1, 12)
    return mask


def test_mask_support_holds_for_spread_limbs_and_drops_a_ghost():
    from worker.perception.pose import MIN_MASK_SUPPORT, mask_support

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
