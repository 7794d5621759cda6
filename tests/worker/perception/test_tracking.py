"""Perception's identity check: one person's run of detections, not whoever the tracker
hands over to."""

import numpy as np

from worker.perception.pose import Perception
from worker.perception.tracking import identity_segments, keep_one_person, predicted_boxes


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
    kept, dropped = keep_one_person(per, t)
    assert dropped == 2 and per.found.sum() == 10  # the input is left as it was
    per = kept
    assert per.found.sum() == 8 and not per.found[10:].any() and per.masks[10:].sum() == 0


def test_the_lost_walker_is_looked_for_where_the_walk_predicts():
    t = np.arange(12) / 5.0
    lm = np.stack([_person(1000 - 300 * x, 500, 300) for x in t])
    found = np.ones(12, bool)
    found[[0, 5, 6, 11]] = False
    lm[~found] = np.nan
    box = predicted_boxes(lm, found, t)
    # between found frames and before and after them: on the walk's line (the walk's
    # velocity carried on past the ends)
    assert np.allclose(box[:, 0], 1000 - 300 * t, atol=1)
    assert np.allclose(box[:, 1], 500) and np.all(box[:, 2] > 250)
    assert np.isnan(predicted_boxes(lm, np.zeros(12, bool), t)).all()
    # more than a second past the last sighting nobody is looked for
    late = np.arange(20) / 5.0
    lm2 = np.stack([_person(1000 - 300 * x, 500, 300) for x in late])
    seen = late < 1.0
    box = predicted_boxes(lm2, seen, late)
    assert np.allclose(box[late <= 1.8, 0], 1000 - 300 * late[late <= 1.8], atol=1)
    assert np.isnan(box[late > 1.8 + 1e-9]).all()


def test_the_walker_is_kept_while_a_bystander_jumps_down():
    """The real walk: a woman walks right to left across the park (in full view in source
    frames 44-196 of 230) while a man on a box dances, then jumps down and runs across
    behind her (frames 184-216). Perception alone (no fit), 40 sampled frames."""
    from doppel import media
    from tests.helpers.clips import WALK
    from worker.perception.pose import detect
    from worker.perception.tracking import recover_lost

    frames = media.read_frames(WALK, "video/mp4", max_frames=40, max_side=1280)
    per, _ = keep_one_person(detect(frames, 0.5), frames.times_s)
    per, _ = recover_lost(frames, per, 0.5)
    in_view = (frames.indices >= 44) & (frames.indices <= 196)
    # measured: all 25 of the frames she is in full view in, 1 more as she steps out from
    # behind the tree (before the tracker carried her motion on: 23 of 25)
    assert (per.found & in_view).sum() >= 24 and (per.found & ~in_view).sum() <= 2
    hip_x = (per.landmarks[per.found, 23, 0] + per.landmarks[per.found, 24, 0]) / 2
    assert np.all(np.diff(hip_x) < 10), hip_x  # always her: walking left, never the man
