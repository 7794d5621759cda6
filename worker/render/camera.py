"""Pinhole camera in the OpenCV convention.

Camera axes: x right, y down, z forward (the optical axis). A world point `X` (metres)
maps to camera coordinates `Xc = R @ X + t` and to pixels `u = K @ Xc / z`. Pixel
coordinates are continuous with the centre of pixel (col, row) at (col, row), as in
OpenCV: the image spans [-0.5, width - 0.5] x [-0.5, height - 0.5].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Camera:
    """A calibrated pinhole camera without lens distortion.

    K: (3, 3) float64 intrinsics, pixels.
    R: (3, 3) float64 world->camera rotation.
    t: (3,) float64 world->camera translation, metres.
    width, height: image size, pixels.
    """

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", np.asarray(self.K, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "R", np.asarray(self.R, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "t", np.asarray(self.t, dtype=np.float64).reshape(3))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates: (3,) metres."""
        return -self.R.T @ self.t

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.width, self.height

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) metres -> camera coordinates (..., 3) metres."""
        points = np.asarray(points, dtype=np.float64)
        return points @ self.R.T + self.t

    def to_world(self, points_cam: np.ndarray) -> np.ndarray:
        """Camera coordinates (..., 3) metres -> world points (..., 3) metres."""
        points_cam = np.asarray(points_cam, dtype=np.float64)
        return (points_cam - self.t) @ self.R

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points.

        points: (..., 3) metres, world. Returns `(pixels, depth)`: pixels (..., 2) float64
        (col, row); depth (...,) float64 metres along the optical axis (z in camera
        coordinates; points behind the camera have depth <= 0 and meaningless pixels).
        """
        pc = self.to_camera(points)
        z = pc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uvw = pc @ self.K.T
            pix = uvw[..., :2] / z[..., None]
        return pix, z

    def project_torch(self, points, min_depth: float = 1e-3):
        """`project` for torch tensors, differentiable in `points` (..., 3) metres, world;
        depth is clamped to `min_depth` so points behind the camera stay finite. Returns
        (pixels (..., 2), depth (...,)) in the points' dtype."""
        import torch

        if not np.array_equal(self.K[2], [0.0, 0.0, 1.0]):
            R = torch.as_tensor(self.R, dtype=points.dtype)
            t = torch.as_tensor(self.t, dtype=points.dtype)
            K = torch.as_tensor(self.K, dtype=points.dtype)
            pc = points @ R.T + t
            z = pc[..., 2].clamp(min=min_depth)
            return (pc @ K.T)[..., :2] / z[..., None], z
        # one product with P = K [R | t], whose third coordinate is then the depth: two
        # thin (N, 3) x (3, 3) products were a tenth of a body fit step
        P = torch.as_tensor(np.concatenate([self.K @ self.R, (self.K @ self.t)[:, None]], 1),
                            dtype=points.dtype)
        uvw = points @ P[:, :3].T + P[:, 3]
        z = uvw[..., 2].clamp(min=min_depth)
        return uvw[..., :2] / z[..., None], z

    def unproject(self, pixels: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) (col, row) with z-depth (...,) metres -> world points (..., 3)."""
        pixels = np.asarray(pixels, dtype=np.float64)
        depth = np.asarray(depth, dtype=np.float64)
        homo = np.concatenate([pixels, np.ones_like(pixels[..., :1])], axis=-1)
        rays = homo @ np.linalg.inv(self.K).T
        return self.to_world(rays * depth[..., None])

    def scaled(self, factor: float) -> Camera:
        """The same camera with the image resampled by `factor` (e.g. 2 for supersampling).

        Keeps the pixel-centre convention: u' = factor * (u + 0.5) - 0.5.
        """
        S = np.diag([factor, factor, 1.0])
        S[0, 2] = S[1, 2] = 0.5 * factor - 0.5
        return Camera(S @ self.K, self.R, self.t,
                      round(self.width * factor), round(self.height * factor))

    def to_dict(self, name: str = "cam") -> dict[str, Any]:
        """JSON-ready calibration record (our own format; units in the keys' docs)."""
        return {
            "name": name,
            "K": self.K.tolist(),
            "dist": [0.0, 0.0, 0.0, 0.0, 0.0],
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "width": self.width,
            "height": self.height,
        }

    @classmethod
    def from_dict(cls, record: dict[str, Any]) -> Camera:
        """Inverse of `to_dict` (a non-zero "dist" is ignored: we render without distortion)."""
        return cls(np.array(record["K"]), np.array(record["R"]), np.array(record["t"]),
                   int(record["width"]), int(record["height"]))


def intrinsics(width: int, height: int, fov_y_deg: float | None = None,
               focal: float | None = None) -> np.ndarray:
    """Pinhole K (3, 3) pixels, principal point at the image centre ((W-1)/2, (H-1)/2).

    Give either the vertical field of view in degrees or the focal length in pixels.
    """
    if (fov_y_deg is None) == (focal is None):
        raise ValueError("give exactly one of fov_y_deg and focal")
    if focal is None:
        focal = 0.5 * height / np.tan(np.radians(fov_y_deg) / 2.0)
    return np.array([[focal, 0.0, (width - 1) / 2.0],
                     [0.0, focal, (height - 1) / 2.0],
                     [0.0, 0.0, 1.0]])


def look_at(eye: np.ndarray, target: np.ndarray,
            up: np.ndarray = (0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """World->camera (R (3, 3), t (3,) metres) for a camera at `eye` looking at `target`.

    eye, target: (3,) metres, world. up: (3,) world direction that appears upwards in the
    image (default +Z, the body model's up). The camera's z axis points at the target, its
    y axis (image down) is as close to -up as possible.
    """
    eye = np.asarray(eye, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("view direction is parallel to up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye


def look_at_camera(eye: np.ndarray, target: np.ndarray, width: int, height: int,
                   fov_y_deg: float = 40.0, up: np.ndarray = (0.0, 0.0, 1.0)) -> Camera:
    """Convenience: a centred pinhole `Camera` at `eye` looking at `target` (metres)."""
    R, t = look_at(eye, target, up)
    return Camera(intrinsics(width, height, fov_y_deg=fov_y_deg), R, t, width, height)
