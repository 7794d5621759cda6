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


def identity_segments(landmarks: np.ndarray, found: np.ndarray, times_s: np.ndarray
                      ) -> np.ndarray:
    """Split the found frames into runs of one person each: (N,) int64 segment id per frame
    (-1 where not found). Crop tracking and MediaPipe's own tracker can hand over to
    somebody else after the person leaves or is lost; a detection far from where the
    previous two predict (constant velocity, `TRACK_GATE` + `TRACK_SPEED` x time, in body
    heights; `TRACK_FIRST_SPEED` while only one is known) or of a very different size
    starts a new segment.

    landmarks: (N, 33, 4) pixels; found: (N,) bool; times_s: (N,) seconds."""
    seg = np.full(len(found), -1, np.int64)
    prev: list[tuple[float, np.ndarray, float]] = []  # (time, hip centre, body height)
    sid = -1
    for i in np.flatnonzero(found):
        pts = landmarks[i]
        vis = pts[pts[:, 3] > VISIBLE, :2]
        if len(vis) < 2:
            vis = pts[:, :2]
        c = (pts[23, :2] + pts[24, :2]) / 2
        size = float(max(np.ptp(vis[:, 1]), np.ptp(vis[:, 0]), 1.0))
        t = float(times_s[i])
        same = False
        if prev:
            t1, c1, s1 = prev[-1]
            guess, speed = c1, TRACK_FIRST_SPEED
            if len(prev) > 1 and t1 > prev[-2][0]:
                t0, c0, _ = prev[-2]
                guess, speed = c1 + (c1 - c0) * (t - t1) / (t1 - t0), TRACK_SPEED
            gate = (TRACK_GATE + speed * (t - t1)) * s1
            same = np.linalg.norm(c - guess) <= gate and 0.6 <= size / s1 <= 1.6
        if not same:
            sid += 1
            prev = []
        prev.append((t, c, size))
        seg[i] = sid
    return seg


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


RECOVER_CROP = 1.6  # crop side around the predicted person, in body heights


def predicted_boxes(landmarks: np.ndarray, found: np.ndarray, times_s: np.ndarray
                    ) -> np.ndarray:
    """Per frame (N, 3): where the kept person should be, hip centre x, y and body height
    (px), interpolated over time between the frames where they were found (held at the
    ends); NaN everywhere when they were found nowhere."""
    out = np.full((len(found), 3), np.nan)
    idx = np.flatnonzero(found)
    if len(idx) == 0:
        return out
    c = (landmarks[idx, 23, :2] + landmarks[idx, 24, :2]) / 2
    size = np.array([max(np.ptp(p[p[:, 3] > VISIBLE, 1]) if (p[:, 3] > VISIBLE).sum() > 1
                         else np.ptp(p[:, 1]), 1.0) for p in landmarks[idx]])
    t = np.asarray(times_s, np.float64)
    for k, v in enumerate((c[:, 0], c[:, 1], size)):
        out[:, k] = np.interp(t, t[idx], v)
    return out


def recover_lost(frames: Frames, per: Perception, min_visible: float
                 ) -> tuple[Perception, int]:
    """Re-detect the kept person where they were lost or dropped as somebody else: MediaPipe
    (single image) on a crop around where the found frames put them (`predicted_boxes`),
    accepted when the detection passes the same checks as `detect`'s and its hips lie within
    `TRACK_GATE` body heights of the prediction (a jump the motion cannot explain is
    somebody else). Returns the completed perception and how many frames came back.
    frames: `doppel.media.Frames`."""
    from worker.perception.pose import CROP_SIDE, MIN_MASK_SUPPORT, crop_pose, mask_support

    lost = np.flatnonzero(~per.found)
    if len(lost) == 0 or not per.found.any():
        return per, 0
    box = predicted_boxes(per.landmarks, per.found, frames.times_s)
    lm, world, masks, found = (per.landmarks.copy(), per.world.copy(), per.masks.copy(),
                               per.found.copy())
    h, w = frames.images[0].shape[:2]
    import mediapipe as mp

    with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1,
                                enable_segmentation=True) as pose:
        for i in lost:
            cx, cy, size = box[i]
            side = RECOVER_CROP * size
            got = crop_pose(pose, frames.images[i], cx - side / 2, cy - side / 2, side,
                            CROP_SIDE, w, h)
            if got is None:
                continue
            pts, mask, wl = got
            hip = (pts[23, :2] + pts[24, :2]) / 2
            if np.linalg.norm(hip - (cx, cy)) > TRACK_GATE * size or \
                    (pts[:, 3] > VISIBLE).mean() < min_visible or \
                    mask_support(mask, pts) < MIN_MASK_SUPPORT:
                continue
            lm[i], world[i], masks[i], found[i] = pts, wl, mask, True
    return Perception(lm, world, masks, found), int(found.sum() - per.found.sum())
