"""One identity per track: a detection its track's motion cannot explain is somebody else
(crop tracking and MediaPipe's own tracker can hand over to a bystander)."""

from __future__ import annotations

import numpy as np

from doppel.media import Frames
from worker.perception.pose import VISIBLE, Perception

# How far the tracked person may plausibly move from where their last two detections
# predict: a margin for pose changes plus a speed, both in body heights.
TRACK_GATE = 0.35  # body heights

TRACK_SPEED = 1.0  # body heights a second beyond constant velocity

TRACK_FIRST_SPEED = 4.0  # body heights a second, before a velocity is known (a sprint)


def within_gate(prev: list[tuple[float, np.ndarray, float]], t: float, c: np.ndarray,
                size: float) -> bool:
    """Can the person of the earlier sightings `prev` ((time s, centre px (2,), body height
    px), oldest first, at least one) be the one seen at time t at centre c, body height
    size? Within `TRACK_GATE` + speed x time body heights of where the last two predict
    (constant velocity at `TRACK_SPEED`; `TRACK_FIRST_SPEED` from one sighting) and of a
    size within 0.6-1.6 times the last."""
    t1, c1, s1 = prev[-1]
    guess, speed = c1, TRACK_FIRST_SPEED
    if len(prev) > 1 and t1 > prev[-2][0]:
        t0, c0, _ = prev[-2]
        guess, speed = c1 + (c1 - c0) * (t - t1) / (t1 - t0), TRACK_SPEED
    gate = (TRACK_GATE + speed * abs(t - t1)) * s1
    return bool(np.linalg.norm(c - guess) <= gate and 0.6 <= size / s1 <= 1.6)


def identity_segments(landmarks: np.ndarray, found: np.ndarray, times_s: np.ndarray
                      ) -> np.ndarray:
    """Split the found frames into runs of one person each: (N,) int64 segment id per frame
    (-1 where not found). Crop tracking and MediaPipe's own tracker can hand over to
    somebody else after the person leaves or is lost; a detection its run's motion cannot
    explain (`within_gate`) starts a new segment.

    landmarks: (N, 33, 4) pixels; found: (N,) bool; times_s: (N,) seconds."""
    seg = np.full(len(found), -1, np.int64)
    prev: list[tuple[float, np.ndarray, float]] = []  # (time, hip centre, body height)
    sid = -1
    for i in np.flatnonzero(found):
        c, size = hip_and_height(landmarks[i])
        t = float(times_s[i])
        if not prev or not within_gate(prev, t, c, size):
            sid += 1
            prev = []
        prev.append((t, c, size))
        seg[i] = sid
    return seg


def hip_and_height(pts: np.ndarray) -> tuple[np.ndarray, float]:
    """One detection's hip centre (2,) px and body height px (the larger side of its
    visible landmarks' box, at least 1). pts: (33, 4) MediaPipe landmarks."""
    vis = pts[pts[:, 3] > VISIBLE, :2]
    if len(vis) < 2:
        vis = pts[:, :2]
    size = float(max(np.ptp(vis[:, 1]), np.ptp(vis[:, 0]), 1.0))
    return (pts[23, :2] + pts[24, :2]) / 2, size


def keep_one_person(per: Perception, times_s: np.ndarray) -> tuple[Perception, int]:
    """`per` with only its most prominent identity segment (largest summed mask area) kept,
    and how many found frames showed somebody else and were dropped; `per` itself is not
    changed. times_s: (N,) seconds of the frames."""
    seg = identity_segments(per.landmarks, per.found, times_s)
    if seg.max() <= 0:
        return per, 0
    area = np.array([per.masks[seg == k].sum() for k in range(seg.max() + 1)], np.float64)
    other = per.found & (seg != int(area.argmax()))
    found, landmarks = per.found.copy(), per.landmarks.copy()
    world, masks = per.world.copy(), per.masks.copy()
    found[other] = False
    landmarks[other] = np.nan
    world[other] = np.nan
    masks[other] = 0
    return Perception(landmarks, world, masks, found), int(other.sum())


RECOVER_CROPS = (1.6, 2.4)
"""Crop sides around the predicted person, in body heights, tried in turn: the larger one
gives MediaPipe the context it needs where the person is cut by the frame's edge."""

EXTRAPOLATE_S = 1.0
"""How long past the last sighting the person's motion is carried on (constant velocity)
to say where to look; beyond it they are not looked for."""

VELOCITY_S = 0.5  # the velocity at either end is fitted over this much of the sightings


def predicted_box(times_s: np.ndarray, sightings: dict[int, tuple[np.ndarray, float]],
                  i: int) -> tuple[np.ndarray, float, float] | None:
    """Where the person should be in frame i from their sightings {frame: (hip centre (2,)
    px, body height px)}: between two sightings on the line joining them; before the first
    or after the last carried on at the velocity of the nearest `VELOCITY_S` of sightings
    (held where only one is known), for at most `EXTRAPOLATE_S`. Returns (hip centre (2,),
    body height, seconds to the nearest sighting), or None (no sighting near enough)."""
    t = times_s[i]
    seen = np.array(sorted(sightings))
    before, after = seen[seen < i], seen[seen > i]
    if len(before) and len(after):
        a, b = before[-1], after[0]
        w = (t - times_s[a]) / (times_s[b] - times_s[a])
        c = (1 - w) * sightings[a][0] + w * sightings[b][0]
        size = (1 - w) * sightings[a][1] + w * sightings[b][1]
        return c, float(size), float(min(t - times_s[a], times_s[b] - t))
    side = before if len(before) else after
    if not len(side):
        return None
    near = side[-1] if len(before) else side[0]
    dt = abs(t - times_s[near])
    if dt > EXTRAPOLATE_S:
        return None
    run = side[np.abs(times_s[side] - times_s[near]) <= VELOCITY_S]
    c = sightings[near][0]
    if len(run) > 1 and np.ptp(times_s[run]) > 0:
        ts = times_s[run] - times_s[near]
        hips = np.array([sightings[k][0] for k in run])
        vel = np.polyfit(ts, hips, 1)[0]  # (2,) px per second
        c = c + vel * (t - times_s[near])
    return c, float(sightings[near][1]), float(dt)


def predicted_boxes(landmarks: np.ndarray, found: np.ndarray, times_s: np.ndarray
                    ) -> np.ndarray:
    """Per frame (N, 3): where the kept person should be, hip centre x, y and body height
    (px), from the frames where they were found (`predicted_box`); NaN where no sighting is
    near enough, everywhere when they were found nowhere."""
    out = np.full((len(found), 3), np.nan)
    seen = {int(i): hip_and_height(landmarks[i]) for i in np.flatnonzero(found)}
    t = np.asarray(times_s, np.float64)
    for i in range(len(found)):
        got = predicted_box(t, seen, i) if seen else None
        if got is not None:
            out[i] = (*got[0], got[1])
    return out


def recover_lost(frames: Frames, per: Perception, min_visible: float
                 ) -> tuple[Perception, int]:
    """Re-detect the kept person where they were lost or dropped as somebody else: MediaPipe
    (single image) on a crop around where their sightings put them (`predicted_box`;
    `RECOVER_CROPS`, smaller first), accepted when the detection passes the same checks as
    `detect`'s and its motion is explained (`TRACK_GATE` + `TRACK_SPEED` x the time to the
    nearest sighting, in body heights; size within 0.6-1.6 times). Frames are looked at
    nearest a sighting first, and each recovered frame is a sighting for the next: a
    person walking out of the crop is followed to the frame's edge. Returns the completed
    perception and how many frames came back. frames: `doppel.media.Frames`."""
    from worker.perception.pose import CROP_SIDE, MIN_MASK_SUPPORT, crop_pose, mask_support

    if per.found.all() or not per.found.any():
        return per, 0
    t = np.asarray(frames.times_s, np.float64)
    seen = {int(i): hip_and_height(per.landmarks[i]) for i in np.flatnonzero(per.found)}
    todo = set(np.flatnonzero(~per.found).tolist())
    lm, world, masks, found = (per.landmarks.copy(), per.world.copy(), per.masks.copy(),
                               per.found.copy())
    h, w = frames.images[0].shape[:2]
    import mediapipe as mp

    with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1,
                                enable_segmentation=True) as pose:
        guesses: dict = {}
        stale = True
        while todo:
            if stale:  # a new sighting moves the guesses (only then)
                guesses = {i: g for i in todo if (g := predicted_box(t, seen, i)) is not None}
                stale = False
            if not guesses:
                break
            i = min(guesses, key=lambda k: guesses[k][2])
            todo.discard(i)
            (cx, cy), size, dt = guesses.pop(i)
            for scale in RECOVER_CROPS:
                side = scale * size
                got = crop_pose(pose, frames.images[i], cx - side / 2, cy - side / 2, side,
                                CROP_SIDE, w, h)
                if got is None:
                    continue
                pts, mask, wl = got
                hip, height = hip_and_height(pts)
                if np.linalg.norm(hip - (cx, cy)) > (TRACK_GATE + TRACK_SPEED * dt) * size \
                        or not 0.6 <= height / size <= 1.6 \
                        or (pts[:, 3] > VISIBLE).mean() < min_visible \
                        or mask_support(mask, pts) < MIN_MASK_SUPPORT:
                    continue
                lm[i], world[i], masks[i], found[i] = pts, wl, mask, True
                seen[i] = (hip, height)
                stale = True
                break
    return Perception(lm, world, masks, found), int(found.sum() - per.found.sum())
