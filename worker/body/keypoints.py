"""Matching MediaPipe's 33 pose landmarks to anny's 23 regressed keypoints.

anny's `KeypointsRegressor.coco` gives 17 COCO points and 6 foot points; MediaPipe names
the same places (left and right are the person's own in both). Each pair has a weight:
the face points and hips are defined a little differently by the two, so they count less.
"""

from __future__ import annotations

import numpy as np

# anny keypoint index -> (MediaPipe landmark index, weight); -1: no MediaPipe counterpart.
ANNY_TO_MEDIAPIPE: tuple[tuple[int, float], ...] = (
    (0, 0.5),  # nose
    (2, 0.5), (5, 0.5),  # eyes
    (7, 0.5), (8, 0.5),  # ears
    (11, 1.0), (12, 1.0),  # shoulders
    (13, 1.0), (14, 1.0),  # elbows
    (15, 1.0), (16, 1.0),  # wrists
    (23, 0.7), (24, 0.7),  # hips
    (25, 1.0), (26, 1.0),  # knees
    (27, 1.0), (28, 1.0),  # ankles
    (31, 0.6), (32, 0.6),  # big toes ~ foot index
    (-1, 0.0), (-1, 0.0),  # small toes
    (29, 0.6), (30, 0.6),  # heels
)
NAMES = ("nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder",
         "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
         "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
         "left_big_toe", "right_big_toe", "left_small_toe", "right_small_toe", "left_heel",
         "right_heel")  # anny's 23 keypoints, in order
MP_INDEX = np.array([m for m, _ in ANNY_TO_MEDIAPIPE])
WEIGHTS = np.array([w for _, w in ANNY_TO_MEDIAPIPE], np.float32)

# Limb segments (parent point, child point) in anny keypoint indices, for 3D directions.
SEGMENTS = ((5, 7), (7, 9), (6, 8), (8, 10), (11, 13), (13, 15), (12, 14), (14, 16),
            (5, 6), (11, 12), (5, 11), (6, 12))


def targets(landmarks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MediaPipe landmarks (T, 33, 4) -> anny-ordered 2D targets (T, 23, 2) pixels and
    confidences (T, 23) = visibility x pair weight (0 where there is no counterpart)."""
    idx = np.where(MP_INDEX >= 0, MP_INDEX, 0)
    xy = landmarks[:, idx, :2].astype(np.float32)
    conf = landmarks[:, idx, 3].astype(np.float32) * WEIGHTS[None]
    conf[:, MP_INDEX < 0] = 0.0
    return np.nan_to_num(xy), np.nan_to_num(conf)


def world_targets(world: np.ndarray) -> np.ndarray:
    """MediaPipe world landmarks (T, 33, 3) -> anny-ordered (T, 23, 3) metres, MediaPipe
    axes (x right, y down, z away from the camera: the OpenCV camera's axes)."""
    idx = np.where(MP_INDEX >= 0, MP_INDEX, 0)
    return np.nan_to_num(world[:, idx].astype(np.float32))


# MediaPipe's left/right landmark pairs.
MP_MIRROR = np.arange(33)
for _a, _b in ((1, 4), (2, 5), (3, 6), (7, 8), (9, 10), (11, 12), (13, 14), (15, 16), (17, 18),
               (19, 20), (21, 22), (23, 24), (25, 26), (27, 28), (29, 30), (31, 32)):
    MP_MIRROR[_a], MP_MIRROR[_b] = _b, _a


def facing_flips(world: np.ndarray, flip_cost: float = 0.3) -> np.ndarray:
    """(T,) bool: frames where MediaPipe most likely took the back for the front.

    Seen from behind, a person without a visible face is often labelled as if facing the
    camera: left and right swap, which turns the torso's heading by 180 degrees. Headings
    change smoothly over a video, so a two-state Viterbi pass (heading as labelled, or
    turned by 180 degrees) picks the smoothest sequence; each flip costs `flip_cost`
    radians so that, all else equal, MediaPipe's labels win.

    world: (T, 33, 3) MediaPipe world landmarks (camera axes), NaN where lost.
    """
    w = np.nan_to_num(world)
    left = (w[:, 11] + w[:, 23]) - (w[:, 12] + w[:, 24])
    yaw = np.arctan2(left[:, 2], left[:, 0])
    T = len(yaw)
    if T < 2:
        return np.zeros(T, bool)
    cand = np.stack([yaw, yaw + np.pi], 1)  # (T, 2)

    def dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.abs((a - b + np.pi) % (2 * np.pi) - np.pi)

    cost = np.array([0.0, flip_cost])
    back = np.zeros((T, 2), int)
    for t in range(1, T):
        trans = cost[:, None] + dist(cand[t - 1][:, None], cand[t][None, :])  # (from, to)
        back[t] = trans.argmin(0)
        cost = trans.min(0) + np.array([0.0, flip_cost])
    states = np.zeros(T, int)
    states[-1] = int(cost.argmin())
    for t in range(T - 1, 0, -1):
        states[t - 1] = back[t, states[t]]
    return states.astype(bool)


def unflip(landmarks: np.ndarray, world: np.ndarray, flips: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    """Swap left and right landmarks (pixel (T, 33, 4) and world (T, 33, 3)) of flipped
    frames."""
    lm, wd = landmarks.copy(), world.copy()
    lm[flips] = lm[flips][:, MP_MIRROR]
    wd[flips] = wd[flips][:, MP_MIRROR]
    return lm, wd
