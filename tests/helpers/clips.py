"""The real footage the tests read, and video files written from frames."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from tests.servers import REAL

SELF_ROTATION = REAL / "self_rotation_iper" / "input.gif"
WALK = REAL / "walk_sports2d" / "demo.mp4"
SINGLE_PERSON_3DPW = REAL / "clips_3dpw" / "single_person_demo.mp4"


def write_video(path: Path, frames: list[np.ndarray], fps: float = 30.0) -> Path:
    """frames: (H, W, 3) uint8 RGB; written as MP4 (mp4v)."""
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    for f in frames:
        vw.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    vw.release()
    return path


def read_frames(path: Path) -> list[np.ndarray]:
    """Every frame OpenCV decodes from the video at path, (H, W, 3) uint8 RGB."""
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, f = cap.read()
        if not ok:
            cap.release()
            return out
        out.append(cv2.cvtColor(f, cv2.COLOR_BGR2RGB))


def gif_frames() -> list[np.ndarray]:
    """Every frame of the real self-rotation clip, (H, W, 3) uint8 RGB."""
    return read_frames(SELF_ROTATION)
