"""FaceDetection then FaceMesh on the real face clip: 478 landmarks inside the frame on
most sampled frames, the face about as high as the clip shows it, and a face mask."""

from __future__ import annotations

import numpy as np
import pytest

from doppel import media
from tests.servers import REAL
from worker.perception.face import NUM_LANDMARKS, detect_faces

FACE_CLIP = REAL / "face_clip" / "short_hamilton_clip.mp4"


@pytest.mark.real
def test_the_real_face_clip():
    frames = media.read_frames(FACE_CLIP, media.probe(FACE_CLIP), 8, 1280)
    track = detect_faces(frames.images)
    assert track.landmarks.shape == (8, NUM_LANDMARKS, 3)
    assert track.found.sum() >= 5
    xy = track.landmarks[track.found, :, :2]
    w, h = frames.size
    assert (xy[..., 0] >= 0).all() and (xy[..., 0] < w).all() and (xy[..., 1] < h).all()
    assert 60 < np.nanmedian(track.face_height_px()) < 160  # a medium close-up at 360 px
    masks = track.masks()
    assert masks[track.found].mean() > 0.02 and masks[~track.found].sum() == 0


def test_no_face_in_noise():
    rng = np.random.default_rng(0)
    track = detect_faces([rng.integers(0, 255, (128, 128, 3), np.uint8) for _ in range(2)])
    assert not track.found.any() and np.isnan(track.landmarks).all()
