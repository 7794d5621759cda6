"""MediaPipe Hands on a hand video's frames or on photos: 21 landmarks per frame of the one
hand followed (`HandDetection`), and the hand's silhouette from the skin colour around them
(`hand_masks`).

Landmark order (MediaPipe's): 0 wrist; thumb 1 CMC, 2 MCP, 3 IP, 4 tip; index 5 MCP,
6 PIP, 7 DIP, 8 tip; middle 9-12; ring 13-16; little 17-20 (the same four joints each).
Sides are the person's own: "L" is their left hand. MediaPipe labels handedness as if the
picture were mirrored (a selfie); frames here are as the camera saw them, so its label is
swapped.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from api_schemas.errors import DoppelError, ErrorCode

NUM_LANDMARKS = 21
LANDMARK_NAMES = (
    "wrist", "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip", "index_mcp", "index_pip",
    "index_dip", "index_tip", "middle_mcp", "middle_pip", "middle_dip", "middle_tip",
    "ring_mcp", "ring_pip", "ring_dip", "ring_tip", "little_mcp", "little_pip", "little_dip",
    "little_tip",
)
# bones drawn in previews and used for the hand's outline: (parent, child) landmarks
BONES = (
    (0, 1), (1, 2), (2, 3), (3, 4), (0, 5), (5, 6), (6, 7), (7, 8), (0, 9), (9, 10),
    (10, 11), (11, 12), (0, 13), (13, 14), (14, 15), (15, 16), (0, 17), (17, 18), (18, 19),
    (19, 20), (5, 9), (9, 13), (13, 17),
)
MIN_SCORE = 0.5  # MediaPipe's detection (palm) and tracking confidences
NO_HAND_HINT = ("film the hand close up, the whole hand in the picture, in good light, "
                "with the palm or the back of the hand towards the camera")


@dataclass
class HandDetection:
    """One hand's detections over N frames (or photos).

    landmarks: (N, 21, 2) float32 pixels (x right, y down) of the given frames; NaN where
        no hand was found.
    depth: (N, 21) float32 MediaPipe's relative depth, pixel-scaled (smaller is nearer the
        camera, the wrist at 0); NaN where lost.
    world: (N, 21, 3) float32 metres, MediaPipe's hand-centred 3D landmarks in camera axes
        (x right, y down, z away); NaN where lost.
    score: (N,) float32 handedness confidence 0..1 (0 where lost).
    sides: (N,) str, "L" / "R" per frame (the person's own), "" where lost.
    found: (N,) bool, frames where the hand was found.
    side: "L" or "R", the hand followed (the asked side, else the frames' majority).
    """

    landmarks: np.ndarray
    depth: np.ndarray
    world: np.ndarray
    score: np.ndarray
    sides: np.ndarray
    found: np.ndarray
    side: str

    @property
    def detection_rate(self) -> float:
        return float(self.found.mean()) if len(self.found) else 0.0


def detect_hand(frames: Sequence[np.ndarray], side: str | None = None,
                static: bool = False) -> HandDetection:
    """MediaPipe Hands (up to two hands per frame) on (H, W, 3) uint8 RGB frames.

    side: "L" / "R" keeps that hand of the person (frames showing only the other hand
        count as lost); None keeps the most confident hand of each frame, then only those
        of the majority side.
    static: photos (each frame on its own, MediaPipe's static mode) rather than a video
        (palm detection once, then tracking; the frames the tracker lost are then looked
        at on their own).
    Raises `DoppelError(no_hand)` when no frame shows a hand (of the asked side)."""
    if side not in (None, "L", "R"):
        raise ValueError(f"side must be 'L', 'R' or None, not {side!r}")
    os.environ.setdefault("GLOG_minloglevel", "2")
    import mediapipe as mp

    n = len(frames)
    lm = np.full((n, NUM_LANDMARKS, 2), np.nan, np.float32)
    depth = np.full((n, NUM_LANDMARKS), np.nan, np.float32)
    world = np.full((n, NUM_LANDMARKS, 3), np.nan, np.float32)
    score = np.zeros(n, np.float32)
    sides = np.full(n, "", dtype="<U1")
    # a video is tracked; the frames the tracker lost are looked at again on their own
    for mode in (True,) if static else (False, True):
        todo = [i for i in range(n) if sides[i] == ""]
        if not todo:
            break
        with mp.solutions.hands.Hands(static_image_mode=mode, max_num_hands=2,
                                      model_complexity=1, min_detection_confidence=MIN_SCORE,
                                      min_tracking_confidence=MIN_SCORE) as hands:
            for i in todo:
                hits = _hands(hands, np.ascontiguousarray(frames[i]))
                if side is not None:
                    hits = [h for h in hits if h[3] == side]
                if not hits:
                    continue
                pts, d, wl, sd, s, _ = max(hits, key=lambda h: h[4])
                lm[i], depth[i], world[i], score[i], sides[i] = pts, d, wl, s, sd
    found = sides != ""
    if not found.any():
        which = {"L": "left ", "R": "right "}.get(side or "", "")
        raise DoppelError(ErrorCode.no_hand, f"no {which}hand was found in the "
                          f"{'photos' if static else 'video'}", NO_HAND_HINT)
    if side is None:
        side = "L" if (sides == "L").sum() > (sides == "R").sum() else "R"
        other = found & (sides != side)
        lm[other], depth[other], world[other] = np.nan, np.nan, np.nan
        score[other], sides[other] = 0.0, ""
        found = sides != ""
    return HandDetection(lm, depth, world, score, sides, found, side)


def _hands(hands, img: np.ndarray) -> list[tuple]:
    """Each hand MediaPipe finds in img: (landmarks (21, 2) px, depth (21,), world (21, 3)
    metres, side "L"/"R", score, size) with size the landmarks' bounding-box diagonal."""
    res = hands.process(img)
    if not res.multi_hand_landmarks:
        return []
    h, w = img.shape[:2]
    out = []
    for pl, wl, hd in zip(res.multi_hand_landmarks, res.multi_hand_world_landmarks,
                          res.multi_handedness, strict=True):
        pts = np.array([(p.x * w, p.y * h) for p in pl.landmark], np.float32)
        d = np.array([p.z * w for p in pl.landmark], np.float32)
        world = np.array([(p.x, p.y, p.z) for p in wl.landmark], np.float32)
        c = hd.classification[0]
        sd = "R" if c.label == "Left" else "L"  # MediaPipe assumes a mirrored picture
        size = float(np.linalg.norm(pts.max(0) - pts.min(0)))
        out.append((pts, d, world, sd, float(c.score), size))
    return out


PALM = (0, 1, 5, 9, 13, 17)  # landmarks outlining the palm
GRABCUT_ITERS = 3


def hand_size_px(landmarks: np.ndarray) -> float:
    """A hand's size in pixels from its (21, 2) landmarks: wrist to middle-finger MCP plus
    index to little MCP (about the palm's length plus its width)."""
    return float(np.linalg.norm(landmarks[9] - landmarks[0])
                 + np.linalg.norm(landmarks[17] - landmarks[5]))


def beyond_wrist(points: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
    """(..., ) bool: pixels (..., 2) on the fingers' side of the wrist line, the line through
    the wrist landmark across the direction wrist -> middle-finger MCP (landmarks (21, 2))."""
    axis = landmarks[9] - landmarks[0]
    axis = axis / (np.linalg.norm(axis) + 1e-9)
    return (np.asarray(points) - landmarks[0]) @ axis > 0


def hand_mask(image: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
    """The hand's silhouette in one frame, cut at the wrist line: (H, W) uint8, 1 on it.

    image: (H, W, 3) uint8 RGB; landmarks: (21, 2) px. GrabCut on a box around the
    landmarks, seeded with the skeleton (bones drawn thin as sure hand, a finger's width
    wide as probably hand) and the box's outside as background; the components touching the
    skeleton are kept, then the side of the wrist line away from the fingers is dropped."""
    h, w = image.shape[:2]
    size = hand_size_px(landmarks)
    x0, y0 = np.floor(landmarks.min(0) - 0.35 * size).astype(int)
    x1, y1 = np.ceil(landmarks.max(0) + 0.35 * size).astype(int)
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    out = np.zeros((h, w), np.uint8)
    if x1 - x0 < 8 or y1 - y0 < 8:
        return out
    crop = cv2.cvtColor(np.ascontiguousarray(image[y0:y1, x0:x1]), cv2.COLOR_RGB2BGR)
    pts = np.round(landmarks - [x0, y0]).astype(np.int32)
    sure = np.zeros(crop.shape[:2], np.uint8)
    maybe = np.zeros_like(sure)
    thin, wide = max(1, round(0.03 * size)), max(3, round(0.16 * size))
    for a, b in BONES:
        cv2.line(sure, tuple(pts[a]), tuple(pts[b]), 1, thin)
        cv2.line(maybe, tuple(pts[a]), tuple(pts[b]), 1, wide)
    cv2.fillConvexPoly(maybe, cv2.convexHull(pts[list(PALM)]), 1)
    seed = np.full(sure.shape, cv2.GC_PR_BGD, np.uint8)
    seed[maybe > 0] = cv2.GC_PR_FGD
    seed[sure > 0] = cv2.GC_FGD
    border = np.zeros_like(sure)
    border[[0, -1], :] = border[:, [0, -1]] = 1
    seed[(border > 0) & (maybe == 0)] = cv2.GC_BGD
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.grabCut(crop, seed, None, bgd, fgd, GRABCUT_ITERS, cv2.GC_INIT_WITH_MASK)
    fg = ((seed == cv2.GC_FGD) | (seed == cv2.GC_PR_FGD)).astype(np.uint8)
    fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, lab = cv2.connectedComponents(fg)
    keep = np.unique(lab[sure > 0])
    fg = np.isin(lab, keep[keep > 0]).astype(np.uint8)
    ys, xs = np.mgrid[y0:y1, x0:x1]
    fg &= beyond_wrist(np.stack([xs, ys], -1).astype(np.float32), landmarks).astype(np.uint8)
    out[y0:y1, x0:x1] = fg
    return out


def hand_masks(frames: Sequence[np.ndarray], detection: HandDetection) -> np.ndarray:
    """(N, H, W) uint8 hand silhouettes (`hand_mask`) of the frames; 0 where lost."""
    h, w = frames[0].shape[:2]
    out = np.zeros((len(frames), h, w), np.uint8)
    for i in np.flatnonzero(detection.found):
        out[i] = hand_mask(frames[i], detection.landmarks[i])
    return out
