"""What perception shows a person: the frame with its mask tinted and skeleton drawn, and a
contact sheet of a few frames (``preview.png``), and the ``keypoints.json`` document."""

from __future__ import annotations

import cv2
import numpy as np

from doppel.media import Frames
from worker.perception.pose import BONES, LANDMARK_NAMES, VISIBLE, Perception


def draw(img: np.ndarray, landmarks: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """The frame with the mask tinted and the skeleton drawn; (H, W, 3) uint8 RGB."""
    out = img.copy()
    if mask is not None and mask.any():
        tint = np.array([40, 160, 255], np.float32)
        m = mask.astype(bool)
        out[m] = (0.6 * out[m] + 0.4 * tint).astype(np.uint8)
    if not np.isnan(landmarks).all():
        r = max(2, round(max(img.shape[:2]) / 200))
        for a, b in BONES:
            if landmarks[a, 3] > VISIBLE and landmarks[b, 3] > VISIBLE:
                pa = tuple(int(v) for v in landmarks[a, :2])
                pb = tuple(int(v) for v in landmarks[b, :2])
                cv2.line(out, pa, pb, (255, 255, 255), r, cv2.LINE_AA)
        for x, y, _, v in landmarks:
            if v > VISIBLE:
                cv2.circle(out, (int(x), int(y)), r + 1, (255, 60, 60), -1, cv2.LINE_AA)
    return out


def contact_sheet(frames: Frames, per: Perception, count: int = 4, side: int = 384
                  ) -> np.ndarray:
    """Up to `count` evenly spaced frames with their detections, side by side; RGB."""
    idx = np.flatnonzero(per.found)
    if len(idx) == 0:
        idx = np.arange(len(frames.images))
    pick = idx[np.linspace(0, len(idx) - 1, min(count, len(idx))).round().astype(int)]
    tiles = []
    for i in pick:
        tile = draw(frames.images[i], per.landmarks[i], per.masks[i])
        s = side / tile.shape[0]
        tiles.append(cv2.resize(tile, (round(tile.shape[1] * s), side),
                                interpolation=cv2.INTER_AREA))
    return np.concatenate(tiles, axis=1)


def keypoints_doc(frames: Frames, per: Perception) -> dict:
    """The ``keypoints.json`` document: per frame, pixel landmarks of the sampled frames
    (see ``image_size`` and ``scale`` to map back to the source) and world landmarks."""
    out = []
    for i, t in enumerate(frames.times_s):
        f = {"index": int(frames.indices[i]), "time_s": round(float(t), 4),
             "found": bool(per.found[i])}
        if per.found[i]:
            f["landmarks"] = np.round(per.landmarks[i], 2).tolist()
            f["world_landmarks"] = np.round(per.world[i], 4).tolist()
        out.append(f)
    return {
        "format": "mediapipe-pose-33",
        "landmark_names": list(LANDMARK_NAMES),
        "landmark_fields": ["x_px", "y_px", "z", "visibility"],
        "world_fields": ["x_m", "y_m", "z_m"],
        "image_size": list(frames.size),
        "source_size": list(frames.source_size),
        "scale": frames.scale,
        "fps": frames.fps,
        "frames": out,
    }
