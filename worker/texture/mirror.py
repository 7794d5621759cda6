"""A guess at the back of a person seen once from the front: the photo mirrored left to
right and shaded, as seen by a virtual camera behind the body. For a body seen from afar
its back's silhouette is the mirror of its front's, so the mirrored photo lines up with
the back; its colours are a guess (the back is never seen), darkened so it reads as one.
"""

from __future__ import annotations

import cv2
import numpy as np

from worker.render.camera import Camera
from worker.texture.bake import Shot

BACK_SHADE = 0.8  # the back guess's colours, times the front's


def behind(camera: Camera, pivot: np.ndarray, up: np.ndarray) -> Camera:
    """`camera` turned 180 degrees about the vertical axis `up` ((3,) unit, world) through
    `pivot` ((3,) metres, world): it sees the back where `camera` sees the front."""
    u = np.asarray(up, np.float64) / np.linalg.norm(up)
    turn = 2.0 * np.outer(u, u) - np.eye(3)  # rotation by pi about u
    p = np.asarray(pivot, np.float64)
    # X' = turn (X - p) + p, then the camera: R turn X + R (p - turn p) + t
    return Camera(camera.K, camera.R @ turn, camera.t + camera.R @ (p - turn @ p),
                  camera.width, camera.height)


def back_shot(frame: int, image: np.ndarray, mask: np.ndarray, camera: Camera,
              vertices: np.ndarray, shade: float = BACK_SHADE,
              hide: np.ndarray | None = None) -> Shot:
    """The back guess as a `Shot` for `worker.texture.bake.bake_shots`: the photo
    (H, W, 3) uint8 RGB and mask (H, W) mirrored about the image column of the body's
    centre (the mean of `vertices` (V, 3), the posed body of `frame`, metres), shaded by
    `shade`, seen by the camera `behind` the body (turned about the image's vertical).
    hide: (H, W) bool pixels of the photo not to mirror (the face: the back of the head
    gets its colour from the texture's fill instead)."""
    pivot = vertices.mean(0)
    col = float(camera.project(pivot[None])[0][0, 0])
    h, w = image.shape[:2]
    M = np.array([[-1.0, 0.0, 2.0 * col], [0.0, 1.0, 0.0]], np.float32)
    img = cv2.warpAffine(image, M, (w, h), flags=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
    img = np.clip(img.astype(np.float32) * shade, 0, 255).astype(np.uint8)
    keep = mask.astype(np.uint8) if hide is None else (mask.astype(bool) & ~hide).astype(np.uint8)
    m = cv2.warpAffine(keep, M, (w, h), flags=cv2.INTER_NEAREST)
    up = -camera.R[1]  # the camera's "up" (its y axis points down), world
    return Shot(frame, img, m, behind(camera, pivot, up))


def face_disc(landmarks: np.ndarray, size: tuple[int, int], visible: float = 0.5
              ) -> np.ndarray | None:
    """(H, W) bool disc over the face from MediaPipe's landmarks (33, 4) px: centred on the
    seen face points (0-10), radius the ears' distance (or twice the eyes'), or None
    when too little of the face is seen. size: (W, H)."""
    face = landmarks[:11]
    seen = face[face[:, 3] > visible, :2]
    if len(seen) < 3:
        return None
    ears = np.linalg.norm(landmarks[7, :2] - landmarks[8, :2])
    eyes = np.linalg.norm(landmarks[2, :2] - landmarks[5, :2])
    r = max(float(ears), 2.0 * float(eyes))
    w, h = size
    yy, xx = np.mgrid[:h, :w]
    c = seen.mean(0)
    return (xx - c[0]) ** 2 + (yy - c[1]) ** 2 <= r**2
