"""MediaPipe Hands on a real photo, its hand mask, and `no_hand` where there is none."""

import cv2
import numpy as np
import pytest

from api_schemas.errors import DoppelError, ErrorCode
from tests.servers import REAL

PHOTO = REAL / "hands_hamer" / "test1.jpg"  # a right hand, palm to the camera


def _photo() -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(PHOTO)), cv2.COLOR_BGR2RGB)


def test_a_real_photo_gives_21_landmarks_on_the_hand_and_its_mask():
    from worker.perception.hands import NUM_LANDMARKS, detect_hand, hand_masks

    img = _photo()
    det = detect_hand([img], static=True)
    h, w = img.shape[:2]
    assert det.found.tolist() == [True] and det.side == "R" and det.score[0] > 0.5
    pts = det.landmarks[0]
    assert pts.shape == (NUM_LANDMARKS, 2) and np.isfinite(pts).all()
    assert (pts >= 0).all() and (pts[:, 0] < w).all() and (pts[:, 1] < h).all()
    mask = hand_masks([img], det)[0]
    # the mask holds the fingers' landmarks (the wrist lies on its cut) and little else
    ij = np.round(pts[1:]).astype(int)
    assert mask[ij[:, 1], ij[:, 0]].mean() > 0.9
    span = np.ptp(pts, axis=0)
    assert 0.2 < mask.sum() / (span[0] * span[1]) < 1.0


def test_no_hand_in_a_wall_photo_or_video_is_no_hand():
    from worker.perception.hands import detect_hand

    rng = np.random.default_rng(0)
    ramp = np.linspace(150, 200, 640)[None, :, None] * np.ones((480, 1, 3))
    wall = np.clip(ramp + rng.normal(0, 4, (480, 640, 3)), 0, 255).astype(np.uint8)
    with pytest.raises(DoppelError) as e:
        detect_hand([wall], static=True)
    assert e.value.code == ErrorCode.no_hand and e.value.info.hint
    with pytest.raises(DoppelError) as e:
        detect_hand([wall] * 3)
    assert e.value.code == ErrorCode.no_hand
    # a hand of the other side than asked for is no hand either
    with pytest.raises(DoppelError) as e:
        detect_hand([_photo()], side="L", static=True)
    assert e.value.code == ErrorCode.no_hand and "left" in e.value.info.message
