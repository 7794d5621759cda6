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
              vertices: np.ndarray, shade: float = BACK_SHADE) -> Shot:
    """The back guess as a `Shot` for `worker.texture.bake.bake_shots`: the photo
    (H, W, 3) uint8 RGB and mask (H, W) mirrored about the image column of the body's
    centre (the mean of `vertices` (V, 3), the posed body of `frame`, metres), shaded by
    `shade`, seen by the camera `behind` the body (turned about the image's vertical)."""
    pivot = vertices.mean(0)
    col = float(camera.project(pivot[None])[0][0, 0])
    h, w = image.shape[:2]
    M = np.array([[-1.0, 0.0, 2.0 * col], [0.0, 1.0, 0.0]], np.float32)
    img = cv2.warpAffine(image, M, (w, h), flags=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
    img = np.clip(img.astype(np.float32) * shade, 0, 255).astype(np.uint8)
    m = cv2.warpAffine(mask.astype(np.uint8), M, (w, h), flags=cv2.INTER_NEAREST)
    up = -camera.R[1]  # the camera's "up" (its y axis points down), world
    return Shot(frame, img, m, behind(camera, pivot, up))
