"""The square crop round the person the normal estimator sees, and back.

A crop is a 2x3 affine map `M` from frame pixels to crop pixels (OpenCV's warpAffine
convention): a square of side `MARGIN` times the mask's bounding box's longer side,
centred on the box, scaled to `SIZE` pixels.
"""

from __future__ import annotations

import cv2
import numpy as np

SIZE = 128  # crop side, pixels
MARGIN = 1.1  # the square's side over the mask box's longer side


def crop_matrix(mask: np.ndarray, size: int = SIZE) -> np.ndarray:
    """(2, 3) float64 frame pixels -> crop pixels for a person mask (H, W) (nonzero: person)."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        raise ValueError("empty person mask")
    x0, x1, y0, y1 = xs.min(), xs.max(), ys.min(), ys.max()
    side = MARGIN * max(x1 - x0 + 1, y1 - y0 + 1)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    s = size / side
    # pixel centres: frame (cx, cy) -> crop ((size - 1) / 2, (size - 1) / 2)
    return np.array([[s, 0, (size - 1) / 2 - s * cx], [0, s, (size - 1) / 2 - s * cy]])


def to_crop(image: np.ndarray, M: np.ndarray, size: int = SIZE,
            nearest: bool = False) -> np.ndarray:
    """Warp an image (H, W[, C]) into the crop (size, size[, C]), float32 (area averaging
    when shrinking, nearest neighbour when `nearest`)."""
    flags = cv2.INTER_NEAREST if nearest else (cv2.INTER_AREA if M[0, 0] < 1 else
                                                cv2.INTER_LINEAR)
    return cv2.warpAffine(np.ascontiguousarray(image, np.float32), M, (size, size),
                          flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def from_crop(image: np.ndarray, M: np.ndarray, width: int, height: int) -> np.ndarray:
    """Warp a crop image (S, S[, C]) back to the frame (height, width[, C]) float32
    (bilinear; 0 outside the crop)."""
    return cv2.warpAffine(np.ascontiguousarray(image, np.float32), M, (width, height),
                          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def unit(n: np.ndarray, axis: int = -1) -> np.ndarray:
    """Vectors scaled to unit length along `axis` (zero vectors stay zero)."""
    norm = np.linalg.norm(n, axis=axis, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n, dtype=np.float32), where=norm > 1e-6)
