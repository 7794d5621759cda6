"""MediaPipe face landmarks per frame of a head video: FaceDetection (full range) finds the
face, then FaceMesh (478 landmarks, irises refined) runs on a square crop twice the
detection's size, resized to `CROP_SIDE` pixels (field notes: FaceMesh misses small faces
in whole 720p frames). Landmarks come back in the pixels of the sampled frames.

`FaceTrack` also holds a face mask per frame (the convex hull of the landmarks), which the
head fit uses as its silhouette and the texture bake as the region the face was seen in.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

NUM_LANDMARKS = 478  # FaceMesh with refine_landmarks=True (468 + 2 x 5 iris points)
CROP_SCALE = 2.0  # crop side / detection box side
CROP_SIDE = 384  # pixels of the square crop FaceMesh sees
MIN_DETECTION = 0.5  # FaceDetection confidence kept

# A few landmark indices of FaceMesh's topology that the fit and previews name.
NOSE_TIP = 1
CHIN = 152
FOREHEAD = 10
EYE_OUTER = (33, 263)  # the person's right, left outer eye corner
MOUTH_CORNERS = (61, 291)
FACE_OVAL = (10, 338, 297, 332, 284, 251, 389, 356, 454, 323, 361, 288, 397, 365, 379, 378,
             400, 377, 152, 148, 176, 149, 150, 136, 172, 58, 132, 93, 234, 127, 162, 21,
             54, 103, 67, 109)


@dataclass
class FaceTrack:
    """Face landmarks of every sampled frame of a head video.

    landmarks: (N, 478, 3) float32: x, y in pixels of the sampled frames, z FaceMesh's
        relative depth (pixel-scaled, smaller is nearer); NaN where no face was found.
    boxes: (N, 4) float32 detection boxes x0, y0, x1, y1 in pixels (NaN where none).
    found: (N,) bool, frames with a face mesh.
    size: (width, height) of the frames in pixels.
    """

    landmarks: np.ndarray
    boxes: np.ndarray
    found: np.ndarray
    size: tuple[int, int]

    @property
    def detection_rate(self) -> float:
        return float(self.found.mean()) if len(self.found) else 0.0

    def face_height_px(self) -> np.ndarray:
        """(N,) float forehead-to-chin distance in pixels (NaN where lost)."""
        d = self.landmarks[:, FOREHEAD, :2] - self.landmarks[:, CHIN, :2]
        return np.linalg.norm(d, axis=1)

    def masks(self) -> np.ndarray:
        """(N, H, W) uint8, 1 inside the face oval's hull (0 where lost)."""
        w, h = self.size
        out = np.zeros((len(self.found), h, w), np.uint8)
        for i in np.flatnonzero(self.found):
            hull = cv2.convexHull(self.landmarks[i, :468, :2].astype(np.float32))
            cv2.fillConvexPoly(out[i], np.round(hull).astype(np.int32), 1)
        return out


def _square_crop(box: np.ndarray, scale: float) -> tuple[float, float, float]:
    """(x0, y0, side) of a square `scale` times the box's longer side, centred on it."""
    cx, cy = 0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3])
    side = scale * max(box[2] - box[0], box[3] - box[1])
    return cx - side / 2, cy - side / 2, side


def _crop(image: np.ndarray, x0: float, y0: float, side: float, out_side: int) -> np.ndarray:
    """The square [x0, x0 + side) x [y0, y0 + side) of `image` resized to out_side (grey
    outside the frame)."""
    s = out_side / side
    m = np.array([[s, 0, -x0 * s], [0, s, -y0 * s]], np.float64)
    return cv2.warpAffine(image, m, (out_side, out_side), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=(127, 127, 127))


def detect_faces(images: Sequence[np.ndarray],
                 progress: Callable[[float], None] | None = None) -> FaceTrack:
    """FaceDetection then FaceMesh on a 2x crop of every frame (images: (H, W, 3) uint8 RGB,
    one size). The most confident face is kept; a frame without a detection tries the
    previous frame's box before it counts as lost."""
    os.environ.setdefault("GLOG_minloglevel", "2")
    import mediapipe as mp

    n = len(images)
    h, w = images[0].shape[:2]
    lms = np.full((n, NUM_LANDMARKS, 3), np.nan, np.float32)
    boxes = np.full((n, 4), np.nan, np.float32)
    found = np.zeros(n, bool)
    prev: np.ndarray | None = None
    with mp.solutions.face_detection.FaceDetection(
            model_selection=1, min_detection_confidence=MIN_DETECTION) as fd, \
            mp.solutions.face_mesh.FaceMesh(static_image_mode=True, max_num_faces=1,
                                            refine_landmarks=True,
                                            min_detection_confidence=0.3) as fm:
        for i, im in enumerate(images):
            res = fd.process(np.ascontiguousarray(im))
            box = None
            if res.detections:
                best = max(res.detections, key=lambda d: d.score[0])
                r = best.location_data.relative_bounding_box
                box = np.array([r.xmin * w, r.ymin * h, (r.xmin + r.width) * w,
                                (r.ymin + r.height) * h], np.float32)
            for cand in ([box] if box is not None else []) + ([prev] if prev is not None
                                                               else []):
                x0, y0, side = _square_crop(cand, CROP_SCALE)
                crop = _crop(im, x0, y0, side, CROP_SIDE)
                mesh = fm.process(crop)
                if not mesh.multi_face_landmarks:
                    continue
                pts = np.array([(p.x, p.y, p.z) for p in mesh.multi_face_landmarks[0].landmark],
                               np.float32)
                k = side / CROP_SIDE
                lms[i, :, 0] = x0 + pts[:, 0] * CROP_SIDE * k
                lms[i, :, 1] = y0 + pts[:, 1] * CROP_SIDE * k
                lms[i, :, 2] = pts[:, 2] * CROP_SIDE * k
                found[i] = True
                lo, hi = lms[i, :, :2].min(0), lms[i, :, :2].max(0)
                boxes[i] = [lo[0], lo[1], hi[0], hi[1]]
                prev = boxes[i].copy()
                break
            if progress is not None:
                progress((i + 1) / n)
    return FaceTrack(lms, boxes, found, (w, h))
