"""Camera calibrations of a multi-view capture: reading them, undistorting, checking them.

Formats read (by content, never by name):

- our own JSON (`worker.render.camera.Camera.to_dict` records under ``"cameras"``, as
  `worker.bench.generate.cameras_json` writes them): K (3x3, pixels), R (3x3 world->camera),
  t (3, metres), width/height (pixels) and ``dist`` = OpenCV [k1, k2, p1, p2, k3]
  (dimensionless, on normalised image coordinates; absent or zeros: no distortion);
- Pose2Sim's TOML (one table per camera: name, size [w, h], matrix, distortions
  [k1, k2, p1, p2], rotation (Rodrigues vector, world->camera), translation (metres));
- OpenCV YAML/XML written by cv2.FileStorage: per camera ``K`` or ``camera_matrix``,
  ``dist`` / ``distortion_coefficients``, ``R`` (3x3) or ``rvec``, ``t`` / ``tvec`` (metres)
  and ``width``/``height`` (or ``image_width``/``image_height``), either at the top level
  (one camera) or under ``names`` + ``K_<name>``... (EasyMocap's intri/extri layout);
- Qualisys ``.qca.txt`` XML, converted as Pose2Sim does: rotation r11..r33 and position
  x, y, z (millimetres) give the camera's pose in the world; the camera looks down its -z
  axis, so the OpenCV frame is that pose turned by pi about x; focal lengths, principal
  point and distortion are stored in 1/64 sub-pixel units; the principal point is relative
  to the sensor and shifted by the video field of view's left/top.

All cameras come out in the OpenCV convention (`Camera`), world in metres. Images and
points are undistorted with OpenCV into the same K, so after `undistort_image` the plain
pinhole `Camera` is exact.
"""

from __future__ import annotations

import json
import re
import tomllib
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from api_schemas.errors import DoppelError, ErrorCode
from worker.render.camera import Camera

HINT_FORMATS = ("upload our calibration JSON, Pose2Sim TOML, OpenCV YAML (K, dist, R or "
                "rvec, t) or a Qualisys .qca.txt")
MAX_ORTHO_ERROR = 1e-3  # |R R^T - I| beyond this is not a rotation
MAX_REPROJECTION_PX = 40.0  # median skeleton reprojection error that makes no sense


@dataclass(frozen=True)
class CalibratedView:
    """One calibrated camera.

    name: its name in the calibration (matched against the upload's file names).
    camera: the pinhole camera at the calibration's image size (pixels), no distortion.
    dist: (5,) float64 OpenCV distortion [k1, k2, p1, p2, k3] (dimensionless).
    """

    name: str
    camera: Camera
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))

    def to_dict(self) -> dict:
        """Our JSON record: `Camera.to_dict` with the real distortion."""
        return self.camera.to_dict(self.name) | {"dist": [float(d) for d in self.dist]}


def _bad(message: str) -> DoppelError:
    return DoppelError(ErrorCode.invalid_calibration, message, HINT_FORMATS)


def _dist5(values) -> np.ndarray:
    d = np.zeros(5)
    v = np.asarray(values if values is not None else [], np.float64).ravel()[:5]
    d[: len(v)] = v
    return d


# -- parsers -----------------------------------------------------------------------------


def parse_json(text: str) -> list[CalibratedView]:
    """Our JSON: {"cameras": [{name, K, R, t, width, height, dist?}, ...]} (or a bare list)."""
    doc = json.loads(text)
    recs = doc.get("cameras") if isinstance(doc, dict) else doc
    if not isinstance(recs, list) or not recs:
        raise _bad('the calibration JSON has no "cameras" list')
    out = []
    for i, r in enumerate(recs):
        try:
            cam = Camera.from_dict(r)
        except (KeyError, TypeError, ValueError) as e:
            raise _bad(f"camera {i} of the calibration JSON lacks or garbles {e}") from e
        out.append(CalibratedView(str(r.get("name", f"cam{i:02d}")), cam, _dist5(r.get("dist"))))
    return out


def parse_toml(text: str) -> list[CalibratedView]:
    """Pose2Sim's calibration TOML (rotation as a Rodrigues vector, translation in metres)."""
    doc = tomllib.loads(text)
    out = []
    for key, c in doc.items():
        if not isinstance(c, dict) or "matrix" not in c:
            continue  # e.g. [metadata]
        try:
            R = cv2.Rodrigues(np.asarray(c["rotation"], np.float64).reshape(3, 1))[0]
            w, h = c["size"]
            cam = Camera(np.asarray(c["matrix"], np.float64), R,
                         np.asarray(c["translation"], np.float64), round(w), round(h))
        except (KeyError, TypeError, ValueError, cv2.error) as e:
            raise _bad(f"camera {key!r} of the TOML calibration lacks or garbles {e}") from e
        out.append(CalibratedView(str(c.get("name", key)), cam, _dist5(c.get("distortions"))))
    if not out:
        raise _bad("the TOML calibration has no camera tables (with a 'matrix')")
    return out


def parse_qca(text: str) -> list[CalibratedView]:
    """Qualisys .qca.txt: see the module docstring for the units and the axis flip."""
    try:
        root = ET.fromstring(text.encode())
    except ET.ParseError as e:
        raise _bad(f"the Qualisys calibration is not well-formed XML: {e}") from e
    out = []
    flip = np.diag([1.0, -1.0, -1.0])  # pi about x: Qualisys camera -> OpenCV camera
    for i, cam in enumerate(root.findall("cameras/camera")):
        try:
            fov = cam.find("fov_video").attrib
            left, top = float(fov["left"]), float(fov["top"])
            w = round(float(fov["right"]) - left + 1)
            h = round(float(fov["bottom"]) - top + 1)
            k = cam.find("intrinsic").attrib
            fu, fv = float(k["focalLengthU"]) / 64, float(k["focalLengthV"]) / 64
            cu = float(k["centerPointU"]) / 64 - left
            cv = float(k["centerPointV"]) / 64 - top
            dist = [float(k[n]) / 64 for n in ("radialDistortion1", "radialDistortion2",
                                               "tangentalDistortion1", "tangentalDistortion2")]
            tr = cam.find("transform").attrib
            M = np.array([[float(tr[f"r{a}{b}"]) for b in "123"] for a in "123"])
            pos = np.array([float(tr[a]) for a in "xyz"]) / 1000.0  # mm -> m
        except (AttributeError, KeyError, ValueError) as e:
            raise _bad(f"camera {i} of the Qualisys calibration lacks or garbles {e}") from e
        # M's rows are the Qualisys camera's axes in the world (Pose2Sim reads the matrix
        # by columns and transposes back): world -> camera is M, then the flip
        R = flip @ M
        K = np.array([[fu, 0.0, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]])
        out.append(CalibratedView(cam.get("serial") or f"cam{i:02d}",
                                  Camera(K, R, -R @ pos, w, h), _dist5(dist)))
    if not out:
        raise _bad("the Qualisys calibration lists no cameras")
    return out


def parse_opencv(path: Path) -> list[CalibratedView]:
    """OpenCV FileStorage YAML/XML: one camera at the top level, or several under `names`."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        raise _bad(f"{Path(path).name} is not an OpenCV YAML/XML file")
    try:
        names_node = fs.getNode("names")
        if not names_node.empty():
            names = [names_node.at(i).string() for i in range(names_node.size())]
            return [_opencv_camera(fs, n, f"_{n}") for n in names]
        return [_opencv_camera(fs, "cam00", "")]
    finally:
        fs.release()


def _opencv_camera(fs: cv2.FileStorage, name: str, suffix: str) -> CalibratedView:
    def mat(*keys: str) -> np.ndarray | None:
        for k in keys:
            n = fs.getNode(k + suffix)
            if not n.empty():
                m = n.mat()
                if m is not None:
                    return np.asarray(m, np.float64)
                if n.isSeq():
                    return np.array([n.at(i).real() for i in range(n.size())])
        return None

    def num(*keys: str) -> float | None:
        for k in keys:
            n = fs.getNode(k + suffix)
            if not n.empty():
                return n.real()
        return None

    K = mat("K", "camera_matrix", "cameraMatrix")
    R = mat("R", "Rot")
    if R is None or R.size == 3:
        rv = R if R is not None else mat("rvec", "rvecs")
        R = None if rv is None else cv2.Rodrigues(rv.reshape(3, 1))[0]
    t = mat("t", "T", "tvec", "tvecs")
    if K is None or R is None or t is None:
        raise _bad(f"camera {name!r} of the OpenCV calibration needs K, R (or rvec) and t")
    w = num("width", "image_width")
    h = num("height", "image_height")
    if not w or not h:  # EasyMocap stores no size: twice the principal point
        w, h = 2 * K.reshape(3, 3)[0, 2], 2 * K.reshape(3, 3)[1, 2]
    dist = mat("dist", "D", "distortion_coefficients", "distCoeffs")
    return CalibratedView(name, Camera(K, R, t, round(w), round(h)), _dist5(dist))


def load(path: Path) -> list[CalibratedView]:
    """Parse a calibration file of any supported format, by its content; then `check`.
    Raises `DoppelError` (invalid_calibration) when it cannot be read."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except (UnicodeDecodeError, OSError) as e:
        raise _bad(f"{path.name} is not a text calibration file") from e
    head = text.lstrip()[:200]
    try:
        if head.startswith(("{", "[")) and not re.match(r"\[[A-Za-z_]", head):
            views = parse_json(text)
        elif head.startswith("<") and "<calibration" in text[:2000]:
            views = parse_qca(text)
        elif head.startswith(("%YAML", "<?xml")) or "opencv-matrix" in text:
            views = parse_opencv(path)
        else:
            try:
                views = parse_toml(text)
            except tomllib.TOMLDecodeError:
                views = parse_opencv(path)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError, cv2.error) as e:
        raise _bad(f"{path.name} could not be parsed: {str(e)[:200]}") from e
    check(views)
    return views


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
        raise _bad(f"camera names repeat in the calibration: {names}")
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


# -- undistortion --------------------------------------------------------------------------


def undistort_points(view: CalibratedView, pixels: np.ndarray) -> np.ndarray:
    """Distorted pixel coordinates (..., 2) -> where the pinhole `view.camera` sees them."""
    pts = np.asarray(pixels, np.float64)
    if not np.any(view.dist):
        return pts.copy()
    flat = pts.reshape(-1, 1, 2)
    out = cv2.undistortPoints(flat, view.camera.K, view.dist, P=view.camera.K)
    return out.reshape(pts.shape)


def undistort_image(view: CalibratedView, image: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """The image (H, W, C) or (H, W) as the pinhole camera would see it (same K, same size).

    scale: image pixels per calibration pixel (the frame was resized by this factor)."""
    if not np.any(view.dist):
        return image
    K = view.camera.scaled(scale).K if scale != 1.0 else view.camera.K
    return cv2.undistort(image, K, view.dist, None, K)


# -- matching cameras to the uploaded views ------------------------------------------------


def match_views(stems: list[str], views: list[CalibratedView]) -> list[int]:
    """For each uploaded view (its file or folder stem), the index of its camera.

    A stem matches a camera whose name equals it or ends it after a separator
    (``sequence_cam01`` -> ``cam01``), case-insensitively. Raises `DoppelError`
    (calibration_mismatch) for a view without calibration or a camera without a view."""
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
    missing = [views[i].name for i in range(len(views)) if i not in pick]
    if missing or len(set(pick)) != len(pick):
        raise DoppelError(
            ErrorCode.calibration_mismatch,
            f"calibrated cameras without a view: {', '.join(missing)}" if missing else
            "two views match the same camera",
            "upload one video or frame folder per calibrated camera")
    return pick
