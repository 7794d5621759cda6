"""Calibration parsers (our JSON, Pose2Sim TOML, OpenCV YAML, the real Qualisys file),
undistortion and the checks that refuse nonsense."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from api_schemas.errors import DoppelError, ErrorCode
from tests.helpers.rigs import ring
from tests.servers import REAL
from worker.bench.generate import cameras_json
from worker.multiview import calibration as C
from worker.multiview import calibration_formats as F


def views_of(p):
    return F.load(p).views


QCA = REAL / "multiview_pose2sim" / "Demo_SinglePerson" / "calibration" / "Calib.qca.txt"


def test_our_json_round_trip(tmp_path):
    cams = ring()
    doc = cameras_json(cams)
    doc["cameras"][1]["dist"] = [-0.1, 0.01, 0.0, 0.0, 0.0]
    p = tmp_path / "calibration.json"
    p.write_text(json.dumps(doc))
    views = views_of(p)
    assert [v.name for v in views] == list(cams)
    for v, c in zip(views, cams.values(), strict=True):
        np.testing.assert_allclose(v.camera.K, c.K)
        np.testing.assert_allclose(v.camera.R, c.R)
        np.testing.assert_allclose(v.camera.t, c.t)
    assert views[1].dist[0] == -0.1 and views[1].to_dict()["dist"][0] == -0.1


def test_toml_and_opencv_yaml_give_the_same_cameras(tmp_path):
    cams = ring(3)
    lines = []
    for n, c in cams.items():
        rv = cv2.Rodrigues(c.R)[0].ravel().tolist()
        lines += [f"[{n}]", f'name = "{n}"', f"size = [{c.width}.0, {c.height}.0]",
                  f"matrix = {c.K.tolist()}", "distortions = [0.01, 0.0, 0.0, 0.0]",
                  f"rotation = {rv}", f"translation = {c.t.tolist()}", "fisheye = false", ""]
    lines += ["[metadata]", "adjusted = false", "error = 0.0"]
    (tmp_path / "c.toml").write_text("\n".join(lines))
    fs = cv2.FileStorage(str(tmp_path / "c.yml"), cv2.FILE_STORAGE_WRITE)
    fs.write("names", list(cams))
    for n, c in cams.items():
        fs.write(f"K_{n}", c.K)
        fs.write(f"dist_{n}", np.array([[0.01, 0, 0, 0, 0]]))
        fs.write(f"R_{n}", cv2.Rodrigues(c.R)[0])
        fs.write(f"T_{n}", c.t.reshape(3, 1))
        fs.write(f"width_{n}", c.width)
        fs.write(f"height_{n}", c.height)
    fs.release()
    for f in ("c.toml", "c.yml"):
        views = views_of(tmp_path / f)
        assert [v.name for v in views] == list(cams)
        for v, c in zip(views, cams.values(), strict=True):
            np.testing.assert_allclose(v.camera.R, c.R, atol=1e-9)
            np.testing.assert_allclose(v.camera.t, c.t, atol=1e-9)
            np.testing.assert_allclose(v.camera.K, c.K)
            assert (v.camera.width, v.camera.height) == (640, 480)
            assert v.dist[0] == pytest.approx(0.01)


@pytest.mark.real
def test_real_qualisys_file():
    views = views_of(QCA)
    assert [v.name for v in views] == ["cam01", "cam02", "cam03", "cam04"]
    v = views[0]
    # 1/64 sub-pixel units; principal point relative to the video field of view
    assert v.camera.K[0, 0] == pytest.approx(107599.671875 / 64)
    assert v.camera.K[0, 2] == pytest.approx(34110.316406 / 64)
    assert (v.camera.width, v.camera.height) == (1088, 1920)
    # position in millimetres -> camera centre in metres
    np.testing.assert_allclose(v.camera.center, [1.4602324, -1.9091590, 1.8965059], atol=1e-6)
    # all four look at the capture volume, about 3.3-3.8 m away
    p = C.common_point([w.camera for w in views])
    for w in views:
        pix, z = w.camera.project(p)
        assert 3.0 < z < 4.0 and 0 < pix[0] < 1088 and 0 < pix[1] < 1920


def test_undistortion_inverts_opencv_projection():
    cam = ring(2)["cam00"]
    view = C.CalibratedView("a", cam, np.array([-0.2, 0.05, 0.001, -0.001, 0.0]))
    X = np.random.default_rng(0).normal([0, 0, 1.0], 0.3, (50, 3))
    rv = cv2.Rodrigues(cam.R)[0]
    distorted = cv2.projectPoints(X, rv, cam.t, cam.K, view.dist)[0].reshape(-1, 2)
    pinhole, _ = cam.project(X)
    np.testing.assert_allclose(C.undistort_points(view, distorted), pinhole, atol=1e-3)
    img = np.zeros((480, 640, 3), np.uint8)
    assert C.undistort_image(view, img).shape == img.shape


def _code(fn) -> ErrorCode:
    with pytest.raises(DoppelError) as e:
        fn()
    return e.value.code


def test_bad_calibrations_are_refused(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text("{not json")
    assert _code(lambda: F.load(p)) == ErrorCode.invalid_calibration
    p.write_text(json.dumps({"cameras": [{"name": "a"}]}))
    assert _code(lambda: F.load(p)) == ErrorCode.invalid_calibration
    cams = ring()
    doc = cameras_json(cams)
    doc["cameras"][0]["K"][0][0] = -100.0
    p.write_text(json.dumps(doc))
    assert _code(lambda: F.load(p)) == ErrorCode.inconsistent_calibration
    doc = cameras_json(cams)
    doc["cameras"][2]["R"][0] = [2.0, 0.0, 0.0]
    p.write_text(json.dumps(doc))
    assert _code(lambda: F.load(p)) == ErrorCode.inconsistent_calibration
    # every camera turned away from the others: no common volume
    doc = cameras_json(cams)
    for c in doc["cameras"]:
        R = np.array(c["R"])
        R2 = np.diag([-1.0, 1.0, -1.0]) @ R
        c["R"] = R2.tolist()
        c["t"] = (-R2 @ (-R.T @ np.array(c["t"]))).tolist()
    p.write_text(json.dumps(doc))
    assert _code(lambda: F.load(p)) == ErrorCode.inconsistent_calibration


def test_views_match_cameras_by_name():
    views = [C.CalibratedView(n, c) for n, c in ring().items()]
    assert C.match_views(["sequence_cam02", "cam00", "CAM01", "x-cam03"], views) == [2, 0, 1, 3]
    assert _code(lambda: C.match_views(["cam00", "cam01", "cam02"], views)) == \
        ErrorCode.calibration_mismatch
    assert _code(lambda: C.match_views(["cam00", "cam01", "cam02", "side"], views)) == \
        ErrorCode.calibration_mismatch
