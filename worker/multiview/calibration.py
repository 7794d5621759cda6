"""Camera calibrations of a multi-view capture: what a calibration holds, the checks that
refuse nonsense, undistortion, the 90-degree turns some rigs apply to their frames, and
matching the cameras to the uploaded views. The file formats are read by
`worker.multiview.calibration_formats`.

All cameras are in the OpenCV convention (`Camera`), world in metres. Images and points
are undistorted with OpenCV into the same K (the fisheye model for anipose's ``fisheye``
cameras), so after `undistort_image` the plain pinhole `Camera` is exact.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import cv2
import numpy as np

from api_schemas.errors import DoppelError, ErrorCode
from worker.render.camera import Camera

HINT_FORMATS = ("upload our calibration JSON, a CMU Panoptic calibration JSON, an anipose / "
                "FreeMoCap / Pose2Sim calibration.toml, a caliscope camera_array.toml, OpenCV "
                "YAML (K, dist, R or rvec, t), EasyMocap's intri.yml + extri.yml, or a "
                "Qualisys .qca.txt")
MAX_ORTHO_ERROR = 1e-3  # |R R^T - I| beyond this is not a rotation
MAX_REPROJECTION_PX = 40.0  # median skeleton reprojection error that makes no sense


@dataclass(frozen=True)
class CalibratedView:
    """One calibrated camera.

    name: its name in the calibration (matched against the upload's file names).
    camera: the pinhole camera at the calibration's image size (pixels), no distortion, of
        the frames as recorded (before any turn).
    dist: (5,) float64 OpenCV distortion [k1, k2, p1, p2, k3] (dimensionless), or for a
        fisheye camera [k1, k2, k3, k4, 0] (OpenCV's fisheye model).
    fisheye: whether `dist` is OpenCV's fisheye model.
    turns: 90-degree clockwise turns applied to the undistorted frames (caliscope's
        ``rotation_count``, 0..3); `turn_camera` gives the camera of the turned frames.
    sized: whether the file gave the image size (EasyMocap's does not: the size is then
        twice the principal point until the ingest takes the video's own).
    """

    name: str
    camera: Camera
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    fisheye: bool = False
    turns: int = 0
    sized: bool = True

    def to_dict(self) -> dict:
        """Our JSON record: `Camera.to_dict` with the real distortion."""
        return self.camera.to_dict(self.name) | {"dist": [float(d) for d in self.dist]}


@dataclass(frozen=True)
class Calibration:
    """A calibration as read.

    views: its cameras, in the file's order (translations in metres).
    format: which format it was read as (e.g. "qualisys-qca", "caliscope-toml").
    unit: the file's length unit before conversion ("m", "cm" or "mm").
    notes: what was converted, for ``metrics.json``.
    subset_ok: the file lists more cameras than a capture uses (CMU Panoptic's dome), so
        cameras without a view are left out rather than refused.
    """

    views: list[CalibratedView]
    format: str
    unit: str
    notes: list[str] = field(default_factory=list)
    subset_ok: bool = False

    def record(self) -> dict:
        """Its ``metrics.json`` record."""
        return {"format": self.format, "unit": self.unit, "converted": list(self.notes)}


def bad_calibration(message: str) -> DoppelError:
    """The invalid_calibration error (an unreadable file)."""
    return DoppelError(ErrorCode.invalid_calibration, message, HINT_FORMATS)


def dist5(values) -> np.ndarray:
    """Any distortion list (None, 4, 5 or more values) as (5,) float64, zero-padded."""
    d = np.zeros(5)
    v = np.asarray(values if values is not None else [], np.float64).ravel()[:5]
    d[: len(v)] = v
    return d


# -- checks --------------------------------------------------------------------------------


def _inconsistent(message: str) -> DoppelError:
    return DoppelError(ErrorCode.inconsistent_calibration, message,
                       "check that the calibration belongs to these cameras and that its "
                       "units are pixels and metres")


def check(views: list[CalibratedView]) -> None:
    """Refuse calibrations that cannot be right: non-finite numbers, non-positive focal
    lengths, R not a rotation, duplicate names, fewer than two cameras, or cameras that do
    not look at a common volume (the point nearest all optical axes must lie in front of
    every camera and inside its image)."""
    if len(views) < 2:
        raise _inconsistent(f"a multi-view capture needs at least 2 cameras, the calibration "
                            f"has {len(views)}")
    names = [v.name for v in views]
    if len(set(names)) != len(names):
        raise bad_calibration(f"camera names repeat in the calibration: {names}")
    for v in views:
        c = v.camera
        if not all(np.isfinite(a).all() for a in (c.K, c.R, c.t, v.dist)):
            raise _inconsistent(f"camera {v.name} has non-finite numbers")
        if c.K[0, 0] <= 0 or c.K[1, 1] <= 0:
            raise _inconsistent(f"camera {v.name} has a non-positive focal length "
                                f"({c.K[0, 0]:.1f}, {c.K[1, 1]:.1f} px)")
        if c.width <= 0 or c.height <= 0:
            raise _inconsistent(f"camera {v.name} has no image size")
        err = float(np.abs(c.R @ c.R.T - np.eye(3)).max())
        if err > MAX_ORTHO_ERROR or np.linalg.det(c.R) < 0:
            raise _inconsistent(f"camera {v.name}'s rotation is not a rotation (|R R^T - I| = "
                                f"{err:.2g}, det {np.linalg.det(c.R):.3f})")
    p = common_point([v.camera for v in views])
    for v in views:
        pix, z = v.camera.project(p)
        inside = 0 <= pix[0] < v.camera.width and 0 <= pix[1] < v.camera.height
        if z <= 0 or not inside:
            raise _inconsistent(
                f"the cameras do not look at a common volume: the point nearest all their "
                f"optical axes ({np.round(p, 2).tolist()} m) is "
                f"{'behind' if z <= 0 else 'outside the image of'} camera {v.name}")


def common_point(cams: list[Camera]) -> np.ndarray:
    """(3,) metres: the least-squares point nearest every camera's optical axis."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for c in cams:
        d = c.R[2]  # the optical axis in the world
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ c.center
    return np.linalg.lstsq(A, b, rcond=None)[0]


# -- undistortion and turns ------------------------------------------------------------------


def undistort_points(view: CalibratedView, pixels: np.ndarray) -> np.ndarray:
    """Distorted pixel coordinates (..., 2) of the frames as recorded -> where the pinhole
    `view.camera` sees them."""
    pts = np.asarray(pixels, np.float64)
    if not np.any(view.dist):
        return pts.copy()
    flat = pts.reshape(-1, 1, 2)
    K = view.camera.K
    if view.fisheye:
        out = cv2.fisheye.undistortPoints(flat, K, view.dist[:4], P=K)
    else:
        out = cv2.undistortPoints(flat, K, view.dist, P=K)
    return out.reshape(pts.shape)


def undistort_image(view: CalibratedView, image: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """The image (H, W, C) or (H, W) as recorded, as the pinhole camera would see it (same
    K, same size; not turned).

    scale: image pixels per calibration pixel (the frame was resized by this factor)."""
    if not np.any(view.dist):
        return image
    K = view.camera.scaled(scale).K if scale != 1.0 else view.camera.K
    if view.fisheye:
        return cv2.fisheye.undistortImage(image, K, view.dist[:4], Knew=K,
                                          new_size=image.shape[1::-1])
    return cv2.undistort(image, K, view.dist, None, K)


_ROTATE = {1: cv2.ROTATE_90_CLOCKWISE, 2: cv2.ROTATE_180, 3: cv2.ROTATE_90_COUNTERCLOCKWISE}


def turn_image(image: np.ndarray, turns: int) -> np.ndarray:
    """The image (H, W, ...) turned by `turns` x 90 degrees clockwise (as caliscope's
    ``rotation_count`` does)."""
    return image if turns % 4 == 0 else cv2.rotate(image, _ROTATE[turns % 4])


def turn_camera(cam: Camera, turns: int) -> Camera:
    """The pinhole camera of `cam`'s frames turned by `turns` x 90 degrees clockwise: one
    turn maps pixel (u, v) to (H - 1 - v, u), which is the camera rolled about its optical
    axis (R' = Rz R, t' = Rz t) with fx, fy swapped and the principal point moved."""
    for _ in range(turns % 4):
        fx, fy, cx, cy = cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]
        K = np.array([[fy, 0.0, cam.height - 1 - cy], [0.0, fx, cx], [0.0, 0.0, 1.0]])
        Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        cam = Camera(K, Rz @ cam.R, Rz @ cam.t, cam.height, cam.width)
    return cam


# -- matching cameras to the uploaded views ------------------------------------------------


def match_views(stems: list[str], views: list[CalibratedView], subset_ok: bool = False
                ) -> list[int]:
    """For each uploaded view (its file or folder stem), the index of its camera.

    A stem matches a camera whose name equals it or ends it after a separator
    (``sequence_cam01`` -> ``cam01``, ``port_0`` -> ``0``), case-insensitively. Raises
    `DoppelError` (calibration_mismatch) for a view without calibration, two views of one
    camera, or (unless `subset_ok`) a camera without a view."""
    names = [v.name.lower() for v in views]
    pick: list[int] = []
    for s in stems:
        s_low = s.lower()
        hits = [i for i, n in enumerate(names) if n == s_low]
        if not hits:
            hits = [i for i, n in enumerate(names)
                    if re.search(rf"(^|[^a-z0-9]){re.escape(n)}$", s_low)]
        if len(hits) != 1:
            raise DoppelError(
                ErrorCode.calibration_mismatch,
                f"view {s!r} has {'no' if not hits else 'an ambiguous'} camera in the "
                f"calibration (cameras: {', '.join(v.name for v in views)})",
                "name each video or frame folder after its camera, e.g. cam01.mp4")
        pick.append(hits[0])
    missing = [] if subset_ok else [views[i].name for i in range(len(views)) if i not in pick]
    if missing or len(set(pick)) != len(pick):
        raise DoppelError(
            ErrorCode.calibration_mismatch,
            f"calibrated cameras without a view: {', '.join(missing)}" if missing else
            "two views match the same camera",
            "upload one video or frame folder per calibrated camera")
    return pick
