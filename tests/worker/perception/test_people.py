"""Several people: iterative-masking detections split by skeleton, and tracks that keep
each person's identity when two people cross."""

import numpy as np

from worker.perception.people import (
    Detection,
    link_tracks,
    split_masks,
    track_people,
)


def _skeleton(cx: float, cy: float, height: float) -> np.ndarray:
    """33 MediaPipe landmarks (33, 4) of a standing person centred at the hips (x, y px)."""
    pts = np.zeros((33, 4), np.float32)
    pts[:, 0] = cx + np.linspace(-0.12, 0.12, 33) * height
    pts[:, 1] = cy + np.linspace(-0.5, 0.5, 33) * height
    pts[23, :2] = pts[24, :2] = (cx, cy)
    pts[11, :2], pts[12, :2] = (cx - 0.1 * height, cy - 0.3 * height), \
        (cx + 0.1 * height, cy - 0.3 * height)
    pts[:, 3] = 0.9
    return pts


def _detection(cx: float, cy: float, height: float, shape=(400, 800)) -> Detection:
    mask = np.zeros(shape, bool)
    x0, x1 = int(cx - 0.15 * height), int(cx + 0.15 * height)
    y0, y1 = int(cy - 0.5 * height), int(cy + 0.5 * height)
    mask[max(0, y0):y1, max(0, x0):x1] = True
    return Detection(_skeleton(cx, cy, height), np.zeros((33, 3), np.float32), mask)


def crossing(frames: int = 16, hidden: tuple[int, ...] = (7, 8)):
    """Two people walking past each other (A left to right, near and tall; B right to
    left, farther and smaller), B hidden behind A in `hidden` frames. Returns the
    per-frame detections (in a shuffled order per frame) and the true identity of each."""
    rng = np.random.default_rng(0)
    dets, who = [], []
    for i in range(frames):
        f = [("A", _detection(100 + 40 * i, 220, 300))]
        if i not in hidden:
            f.append(("B", _detection(700 - 36 * i, 200, 240)))
        order = rng.permutation(len(f))
        dets.append([f[j][1] for j in order])
        who.append([f[j][0] for j in order])
    return dets, who


def test_crossing_people_keep_their_identities():
    dets, who = crossing()
    times = np.arange(len(dets)) / 10.0
    tracks = link_tracks(dets, times)
    assert len(tracks) == 2
    for tr in tracks:  # each track holds one person only: no identity switch
        assert len({who[i][b] for i, b in tr.items()}) == 1
    lengths = sorted(len(tr) for tr in tracks)
    assert lengths == [14, 16]  # B resumes after being hidden for two frames

    people = track_people(dets, times, max_people=4, shape=(400, 800))
    assert len(people.persons) == 2 and people.left_out == 0
    a, b = people.persons  # most prominent first: the near person
    assert a.found.all() and list(np.flatnonzero(~b.found)) == [7, 8]
    assert np.allclose(a.landmarks[:, 23, 0], 100 + 40 * np.arange(16))

    one = track_people(dets, times, max_people=1, shape=(400, 800))
    assert len(one.persons) == 1 and one.left_out == 1
    assert one.persons[0].found.all()


def test_a_glimpse_is_not_a_person():
    dets, _ = crossing(frames=12, hidden=tuple(range(2, 12)))  # B seen in 2 of 12 frames
    people = track_people(dets, np.arange(12) / 10.0, max_people=4, shape=(400, 800))
    assert len(people.persons) == 1 and people.glimpses == 1 and people.left_out == 0


def test_pixels_two_masks_claim_go_to_the_nearer_skeleton():
    a = _detection(300, 200, 300)
    b = _detection(400, 200, 300)
    spill = Detection(a.landmarks, a.world, a.mask | b.mask)  # MediaPipe's mask of A spills
    sa, sb = split_masks([spill, b])
    assert not (sa.mask & sb.mask).any()
    assert (sa.mask | sb.mask).sum() == (a.mask | b.mask).sum()
    # A keeps its own side, B gets its side back from A's spilled mask
    assert sa.mask[:, :300].sum() == spill.mask[:, :300].sum()
    assert not sa.mask[:, 400:].any() and sb.mask[:, 400:].sum() == b.mask[:, 400:].sum()


def test_a_crop_detection_stays_with_its_track():
    """Where the motion alone would hand two people's detections to the wrong tracks (they
    are where the other was predicted), the crop tracker's {detection: track} wins, within
    the motion gate."""
    from worker.perception.people import Linker

    link = Linker()
    a, b = _detection(300, 200, 300), _detection(420, 200, 300)
    link.step(0, 0.0, [a, b])
    link.step(1, 0.1, [_detection(310, 200, 300), _detection(410, 200, 300)])
    # frame 2: each near where the other track predicts
    swapped = [_detection(405, 200, 300), _detection(325, 200, 300)]
    free = Linker()
    free.step(0, 0.0, [a, b])
    free.step(1, 0.1, [_detection(310, 200, 300), _detection(410, 200, 300)])
    free.step(2, 0.2, swapped)
    assert free.tracks[0][2] == 1 and free.tracks[1][2] == 0  # by motion
    link.step(2, 0.2, swapped, given={0: 0, 1: 1})
    assert link.tracks[0][2] == 0 and link.tracks[1][2] == 1 and len(link.tracks) == 2
