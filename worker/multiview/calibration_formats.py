"""Reading the calibration files people bring, each recognised by its content (never by
its file name), into `Calibration` (cameras in the OpenCV convention, world in metres).

Formats (each parser's docstring gives the fields and units it reads):

- our JSON (`worker.render.camera.Camera.to_dict` records under ``"cameras"``, as
  `worker.bench.generate.cameras_json` writes them): metres;
- CMU Panoptic's ``calibration_<sequence>.json``: a ``"cameras"`` list with ``name``,
  ``resolution``, ``K``, ``distCoef``, ``R``, ``t`` in centimetres; the dome lists every
  camera, so views need only match some of them;
- anipose / FreeMoCap / Pose2Sim ``calibration.toml``: one table per camera (``[cam_0]``)
  with ``name``, ``size``, ``matrix``, ``distortions``, ``rotation`` (Rodrigues vector),
  ``translation``, ``fisheye``; in the board's unit, which anipose and FreeMoCap measure
  in millimetres and Pose2Sim writes in metres: told apart by the cameras' distances;
- caliscope ``camera_array.toml``: tables ``[cameras.<port>]`` with ``size``, ``matrix``,
  ``distortions``, ``rotation`` (3x3 matrix, or a Rodrigues vector in the older
  ``config.toml`` ``[cam_<port>]`` tables), ``translation`` (metres) and
  ``rotation_count``, the 90-degree clockwise turns caliscope applies to the frames;
- OpenCV YAML/XML written by cv2.FileStorage: per camera ``K`` or ``camera_matrix``,
  ``dist``, ``R`` (3x3) or ``rvec``, ``t`` (metres), ``width``/``height``, at the top level
  (one camera) or under ``names`` + ``K_<name>``...; EasyMocap's two files, ``intri.yml``
  (``K_<name>``, ``dist_<name>``) and ``extri.yml`` (``R_<name>`` Rodrigues and/or
  ``Rot_<name>`` 3x3, ``T_<name>`` metres), together make one calibration;
- Qualisys ``.qca.txt`` XML, converted line for line as Pose2Sim's ``read_qca`` /
  ``calib_qca_fun`` do: millimetres and 1/64 sub-pixel units.
"""

from __future__ import annotations

import json
import re
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np

from worker.multiview.calibration import (
    CalibratedView,
    Calibration,
    bad_calibration,
    check,
    common_point,
    dist5,
)
from worker.render.camera import Camera

UNIT_METRES = {"m": 1.0, "cm": 0.01, "mm": 0.001}

# a board-unit calibration whose cameras stand farther than this from the point they look
# at (median, in its own unit) is in millimetres: people are filmed from 0.5-15 m, so in
# metres this is never reached and in millimetres always
MAX_METRES_DISTANCE = 30.0


def _rotation(value) -> np.ndarray:
    """A 3x3 rotation matrix from a 3x3 matrix or a Rodrigues vector."""
    a = np.asarray(value, np.float64)
    if a.size == 9:
        return a.reshape(3, 3)
    return cv2.Rodrigues(a.reshape(3, 1))[0]


def _scaled(views: list[CalibratedView], metres_per_unit: float) -> list[CalibratedView]:
    """The same cameras with their translations converted to metres."""
    if metres_per_unit == 1.0:
        return views
    out = []
    for v in views:
        c = v.camera
        out.append(CalibratedView(v.name, Camera(c.K, c.R, c.t * metres_per_unit, c.width,
                                                 c.height), v.dist, v.fisheye, v.turns))
    return out


def _guess_unit(views: list[CalibratedView]) -> tuple[str, float]:
    """("m" or "mm", the median camera distance to the common point in the file's unit)."""
    p = common_point([v.camera for v in views])
    d = float(np.median([np.linalg.norm(v.camera.center - p) for v in views]))
    return ("mm" if d > MAX_METRES_DISTANCE else "m"), d


# -- JSON ------------------------------------------------------------------------------------


def parse_json(text: str) -> Calibration:
    """Our JSON ({"cameras": [{name, K, R, t, width, height, dist?}, ...]}, or a bare
    list), or CMU Panoptic's (cameras with ``distCoef`` / ``resolution``, t in cm)."""
    doc = json.loads(text)
    recs = doc.get("cameras") if isinstance(doc, dict) else doc
    if not isinstance(recs, list) or not recs:
        raise bad_calibration('the calibration JSON has no "cameras" list')
    if any(isinstance(r, dict) and ("distCoef" in r or "resolution" in r) for r in recs):
        return _panoptic(recs)
    out = []
    for i, r in enumerate(recs):
        try:
            cam = Camera.from_dict(r)
        except (KeyError, TypeError, ValueError) as e:
            raise bad_calibration(f"camera {i} of the calibration JSON lacks or garbles {e}"
                                  ) from e
        out.append(CalibratedView(str(r.get("name", f"cam{i:02d}")), cam, dist5(r.get("dist"))))
    return Calibration(out, "doppel-json", "m")


def _panoptic(recs: list) -> Calibration:
    """CMU Panoptic Studio: K (px), distCoef [k1, k2, p1, p2, k3], R (world->camera), t
    (3x1, cm), resolution [w, h], name "<panel>_<node>"."""
    out = []
    for i, r in enumerate(recs):
        try:
            w, h = r["resolution"]
            cam = Camera(np.asarray(r["K"], np.float64), np.asarray(r["R"], np.float64),
                         np.asarray(r["t"], np.float64).reshape(3) * UNIT_METRES["cm"], w, h)
        except (KeyError, TypeError, ValueError) as e:
            raise bad_calibration(f"camera {i} of the Panoptic calibration lacks or garbles "
                                  f"{e}") from e
        out.append(CalibratedView(str(r.get("name", f"{i:02d}")), cam, dist5(r.get("distCoef"))))
    return Calibration(out, "panoptic-json", "cm", [
        "CMU Panoptic calibration: translations converted from centimetres to metres"],
        subset_ok=True)


# -- TOML ------------------------------------------------------------------------------------


def parse_toml(text: str) -> Calibration:
    """anipose / FreeMoCap / Pose2Sim ``[cam_N]`` tables or caliscope's
    ``[cameras.<port>]`` tables (see the module docstring)."""
    doc = tomllib.loads(text)
    caliscope = isinstance(doc.get("cameras"), dict)
    tables = doc["cameras"] if caliscope else doc
    out = []
    for key, c in tables.items():
        if not isinstance(c, dict) or "matrix" not in c:
            continue  # e.g. [metadata], [charuco]
        caliscope = caliscope or "rotation_count" in c
        try:
            w, h = c["size"]
            cam = Camera(np.asarray(c["matrix"], np.float64), _rotation(c["rotation"]),
                         np.asarray(c["translation"], np.float64).reshape(3), round(w), round(h))
            turns = int(c.get("rotation_count", 0)) % 4
        except (KeyError, TypeError, ValueError, cv2.error) as e:
            raise bad_calibration(f"camera {key!r} of the TOML calibration lacks or garbles {e}"
                                  ) from e
        name = str(c.get("name", key))
        out.append(CalibratedView(name, cam, dist5(c.get("distortions")),
                                  bool(c.get("fisheye", False)), turns))
    if not out:
        raise bad_calibration("the TOML calibration has no camera tables (with a 'matrix'), "
                              "neither [cam_0]... (anipose, Pose2Sim) nor [cameras.0]... "
                              "(caliscope)")
    fmt = "caliscope-toml" if caliscope else "anipose-toml"
    notes = []
    if caliscope and any(v.turns for v in out):
        notes.append("caliscope rotation_count: frames turned by " + ", ".join(
            f"{v.name} {90 * v.turns} deg" for v in out if v.turns) + " (clockwise)")
    unit, d = _guess_unit(out)
    if unit != "m":
        notes.append(f"translations converted from millimetres to metres (the cameras stand "
                     f"{d:.0f} units from the volume they look at: the board was measured "
                     "in mm, as anipose and FreeMoCap do)")
        out = _scaled(out, UNIT_METRES[unit])
    return Calibration(out, fmt, unit, notes)


# -- Qualisys ------------------------------------------------------------------------------


def parse_qca(text: str) -> Calibration:
    """Qualisys .qca.txt, as Pose2Sim's ``read_qca`` and ``calib_qca_fun`` convert it:

    - size: fov_video (right - left + 1) x (bottom - top + 1);
    - focal lengths and principal point: the 1/64 sub-pixel values over 64; the principal
      point minus the video field of view's left / top;
    - distortion k1, k2, p1, p2 over 64, as Pose2Sim does (doubtful: Pose2Sim's own
      checkerboard calibration of the demo's cameras, ``Calib_scene.toml``, finds k1
      -0.03..-0.05, k2 0.01..0.15, near the file's undivided values; but undivided, the
      real capture's silhouette IoU fell by 0.01-0.02 in every view, 6 frames, and the
      keypoints' agreement did not change, so Pose2Sim's reading stays);
    - the transform's r11..r33 read by rows are the camera's axes in the world, its
      x, y, z the camera's position in mm: world -> Qualisys camera is (M, -M pos), and the
      Qualisys camera looks down its -z, so the OpenCV camera is that turned by pi about x.
    """
    try:
        root = ET.fromstring(text.encode())
    except ET.ParseError as e:
        raise bad_calibration(f"the Qualisys calibration is not well-formed XML: {e}") from e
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
            pos = np.array([float(tr[a]) for a in "xyz"]) * UNIT_METRES["mm"]
        except (AttributeError, KeyError, ValueError) as e:
            raise bad_calibration(f"camera {i} of the Qualisys calibration lacks or garbles {e}"
                                  ) from e
        R = flip @ M
        K = np.array([[fu, 0.0, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]])
        out.append(CalibratedView(cam.get("serial") or f"cam{i:02d}",
                                  Camera(K, R, -R @ pos, w, h), dist5(dist)))
    if not out:
        raise bad_calibration("the Qualisys calibration lists no cameras")
    return Calibration(out, "qualisys-qca", "mm", [
        "Qualisys calibration: positions converted from millimetres to metres, focal "
        "lengths and principal points from 1/64 sub-pixels to pixels (as Pose2Sim does)"])


# -- OpenCV FileStorage (and EasyMocap's intri.yml + extri.yml) --------------------------------


def _open_fs(path: Path) -> cv2.FileStorage:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        raise bad_calibration(f"{Path(path).name} is not an OpenCV YAML/XML file")
    return fs


def _names(fs: cv2.FileStorage) -> list[str]:
    node = fs.getNode("names")
    out = []
    for i in range(node.size()):
        s = node.at(i).string()
        out.append(s if s else str(int(node.at(i).real())))  # EasyMocap: numeric names
    return out


def parse_opencv(paths: list[Path]) -> Calibration:
    """OpenCV FileStorage YAML/XML: one camera at the top level, or several under
    ``names``; two files (EasyMocap's intri.yml and extri.yml) are read as one."""
    stores = [_open_fs(p) for p in paths]
    try:
        names = next((_names(fs) for fs in stores if not fs.getNode("names").empty()), None)
        if names is None:
            views = [_opencv_camera(stores, "cam00", "")]
        else:
            views = [_opencv_camera(stores, n, f"_{n}") for n in names]
    finally:
        for fs in stores:
            fs.release()
    fmt = "easymocap-yaml" if len(paths) == 2 else "opencv-yaml"
    return Calibration(views, fmt, "m")


def _opencv_camera(stores: list[cv2.FileStorage], name: str, suffix: str) -> CalibratedView:
    def node(*keys: str):
        for fs in stores:
            for k in keys:
                n = fs.getNode(k + suffix)
                if not n.empty():
                    return n
        return None

    def mat(*keys: str) -> np.ndarray | None:
        n = node(*keys)
        if n is None:
            return None
        m = n.mat()
        if m is not None:
            return np.asarray(m, np.float64)
        if n.isSeq():
            return np.array([n.at(i).real() for i in range(n.size())])
        return None

    def num(*keys: str) -> float | None:
        n = node(*keys)
        return None if n is None else n.real()

    K = mat("K", "camera_matrix", "cameraMatrix")
    R = mat("Rot", "R")  # EasyMocap writes both: Rot_ (3x3) and R_ (Rodrigues)
    if R is None or R.size == 3:
        rv = R if R is not None else mat("rvec", "rvecs")
        R = None if rv is None else cv2.Rodrigues(rv.reshape(3, 1))[0]
    t = mat("t", "T", "tvec", "tvecs")
    if K is None or R is None or t is None:
        raise bad_calibration(f"camera {name!r} of the OpenCV calibration needs K, R (or rvec) "
                              "and t")
    w = num("width", "image_width", "W")
    h = num("height", "image_height", "H")
    sized = bool(w and h)
    if not sized:  # EasyMocap stores no size: twice the principal point until the video's
        w, h = 2 * K.reshape(3, 3)[0, 2], 2 * K.reshape(3, 3)[1, 2]
    dist = mat("dist", "D", "distortion_coefficients", "distCoeffs")
    return CalibratedView(name, Camera(K, R, t, round(w), round(h)), dist5(dist), sized=sized)


def is_opencv(path: Path) -> bool:
    """Whether a text file is OpenCV FileStorage YAML/XML (by its first bytes)."""
    try:
        head = Path(path).read_text(encoding="utf-8", errors="replace")[:2000].lstrip()
    except OSError:
        return False
    return head.startswith(("%YAML", "<?xml")) and "<calibration" not in head \
        or "opencv-matrix" in head


def is_intri_extri_pair(paths: list[Path]) -> bool:
    """Whether two files are EasyMocap's intri.yml (K_<name>) and extri.yml (T_<name>)."""
    if len(paths) != 2 or not all(is_opencv(p) for p in paths):
        return False
    texts = [Path(p).read_text(encoding="utf-8", errors="replace") for p in paths]
    has_k = [bool(re.search(r"^K_\S+:", t, re.M)) for t in texts]
    has_t = [bool(re.search(r"^T_\S+:", t, re.M)) for t in texts]
    return sorted(has_k) == [False, True] and sorted(has_t) == [False, True] and \
        has_k != has_t


# -- any of them -----------------------------------------------------------------------------


def load(paths: Path | list[Path]) -> Calibration:
    """Parse a calibration (one file, or EasyMocap's intri.yml + extri.yml) of any supported
    format, by its content; then `check` it. Raises `DoppelError` (invalid_calibration)
    when it cannot be read, (inconsistent_calibration) when it cannot be right."""
    paths = [Path(p) for p in (paths if isinstance(paths, list) else [paths])]
    if len(paths) == 2:
        if not is_intri_extri_pair(paths):
            raise bad_calibration(f"{paths[0].name} and {paths[1].name} are not an intri.yml "
                                  "+ extri.yml pair (EasyMocap)")
        try:
            cal = parse_opencv(paths)
        except cv2.error as e:
            raise bad_calibration(f"the intri/extri pair could not be parsed: {str(e)[:200]}"
                                  ) from e
        check(cal.views)
        return cal
    path = paths[0]
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except (UnicodeDecodeError, OSError) as e:
        raise bad_calibration(f"{path.name} is not a text calibration file") from e
    head = text.lstrip()[:200]
    try:
        if head.startswith(("{", "[")) and not re.match(r"\[[A-Za-z_]", head):
            cal = parse_json(text)
        elif head.startswith("<") and "<calibration" in text[:2000]:
            cal = parse_qca(text)
        elif is_opencv(path):
            cal = parse_opencv([path])
        else:
            try:
                cal = parse_toml(text)
            except tomllib.TOMLDecodeError:
                cal = parse_opencv([path])
    except (json.JSONDecodeError, tomllib.TOMLDecodeError, cv2.error) as e:
        raise bad_calibration(f"{path.name} could not be parsed: {str(e)[:200]}") from e
    check(cal.views)
    return cal
