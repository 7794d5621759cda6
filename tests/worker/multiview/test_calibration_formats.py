"""The calibrations people bring, each written here from its project's documented layout
(caliscope camera_array.toml, anipose / FreeMoCap calibration.toml, EasyMocap intri.yml +
extri.yml, CMU Panoptic calibration_*.json) for a known rig, read back by content (the
file names say nothing) into the same cameras, converted to metres and said so."""

from __future__ import annotations

import json
from dataclasses import replace

import cv2
import numpy as np
import pytest

from api_schemas.errors import DoppelError, ErrorCode
from tests.helpers.clips import write_video
from tests.helpers.rigs import ring
from worker.multiview import calibration as C
from worker.multiview import calibration_formats as F
from worker.multiview import views as V
from worker.render.camera import Camera

DIST = [-0.12, 0.03, 0.001, -0.002, 0.004]


def _same(views, cams):
    for v, c in zip(views, cams.values(), strict=True):
        np.testing.assert_allclose(v.camera.K, c.K, atol=1e-9)
        np.testing.assert_allclose(v.camera.R, c.R, atol=1e-9)
        np.testing.assert_allclose(v.camera.t, c.t, atol=1e-9)
        assert (v.camera.width, v.camera.height) == (c.width, c.height)


def _toml_list(a) -> str:
    return json.dumps(np.asarray(a).tolist())


def test_caliscope_camera_array(tmp_path):
    cams = ring(3)
    lines = []
    for port, c in enumerate(cams.values()):
        lines += [f"[cameras.{port}]", f"cam_id = {port}", f"rotation_count = {[0, 1, -1][port]}",
                  "error = 0.3", "exposure = -6", "grid_count = 20", "ignore = false",
                  f"size = [{c.width}, {c.height}]", f"matrix = {_toml_list(c.K)}",
                  f"distortions = {_toml_list(DIST)}", f"translation = {_toml_list(c.t)}",
                  f"rotation = {_toml_list(c.R)}",
                  "verified_resolutions = [[640, 480], [1280, 720]]", ""]
    p = tmp_path / "x.cfg"  # the name says nothing
    p.write_text("\n".join(lines))
    cal = F.load(p)
    assert cal.format == "caliscope-toml" and cal.unit == "m"
    assert [v.name for v in cal.views] == ["0", "1", "2"]
    _same(cal.views, cams)
    assert [v.turns for v in cal.views] == [0, 1, 3]
    np.testing.assert_allclose(cal.views[1].dist, DIST)
    assert "rotation_count" in cal.record()["converted"][0]
    # caliscope's recordings are port_<n>.mp4
    assert C.match_views(["port_2", "port_0", "port_1"], cal.views) == [2, 0, 1]


@pytest.mark.parametrize("turns", [1, 2, 3])
def test_turned_frames_have_the_turned_camera(turns):
    cam = ring(2)["cam00"]
    X = np.random.default_rng(1).normal([0, 0, 1.0], 0.2, (30, 3))
    img = np.zeros((cam.height, cam.width), np.uint8)
    pix, _ = cam.project(X)
    u, v = np.round(pix).astype(int).T
    keep = (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    img[v[keep], u[keep]] = 255
    turned = C.turn_image(img, turns)
    tc = C.turn_camera(cam, turns)
    assert turned.shape == (tc.height, tc.width)
    tp, z = tc.project(X[keep])
    assert (z > 0).all()
    tu, tv = np.round(tp).astype(int).T
    assert (turned[tv, tu] == 255).all()


def test_anipose_calibration_in_millimetres(tmp_path):
    cams = ring(3)
    lines = []
    for i, (n, c) in enumerate(cams.items()):
        rv = cv2.Rodrigues(c.R)[0].ravel()
        lines += [f"[cam_{i}]", f'name = "{n}"', f"size = [{c.width}, {c.height}]",
                  f"matrix = {_toml_list(c.K)}", f"distortions = {_toml_list(DIST[:4])}",
                  f"rotation = {_toml_list(rv)}", f"translation = {_toml_list(c.t * 1000)}",
                  "fisheye = false", ""]
    lines += ["[metadata]", "adjusted = false", "error = 0.26"]
    p = tmp_path / "calibration.toml"
    p.write_text("\n".join(lines))
    cal = F.load(p)
    assert cal.format == "anipose-toml" and cal.unit == "mm"
    assert "millimetres" in cal.record()["converted"][0]
    _same(cal.views, cams)
    assert not cal.views[0].fisheye and cal.views[0].dist[4] == 0.0


def test_anipose_fisheye_cameras_undistort_with_the_fisheye_model(tmp_path):
    cam = ring(2)["cam00"]
    view = C.CalibratedView("a", cam, np.array([0.05, -0.01, 0.002, 0.0, 0.0]), fisheye=True)
    X = np.random.default_rng(0).normal([0, 0, 1.0], 0.3, (40, 3))
    rv = cv2.Rodrigues(cam.R)[0]
    distorted = cv2.fisheye.projectPoints(X.reshape(-1, 1, 3), rv, cam.t, cam.K,
                                          view.dist[:4])[0].reshape(-1, 2)
    np.testing.assert_allclose(C.undistort_points(view, distorted), cam.project(X)[0],
                               atol=1e-3)
    img = np.zeros((cam.height, cam.width, 3), np.uint8)
    assert C.undistort_image(view, img).shape == img.shape


def _easymocap(tmp_path, cams):
    intri = cv2.FileStorage(str(tmp_path / "intri.yml"), cv2.FILE_STORAGE_WRITE)
    extri = cv2.FileStorage(str(tmp_path / "extri.yml"), cv2.FILE_STORAGE_WRITE)
    names = [n.replace("cam", "") for n in cams]  # EasyMocap names cameras "01", "02"...
    intri.write("names", names)
    extri.write("names", names)
    for n, c in zip(names, cams.values(), strict=True):
        intri.write(f"K_{n}", c.K)
        intri.write(f"dist_{n}", np.array([DIST]))
        extri.write(f"R_{n}", cv2.Rodrigues(c.R)[0])
        extri.write(f"Rot_{n}", c.R)
        extri.write(f"T_{n}", c.t.reshape(3, 1))
    intri.release()
    extri.release()
    return [tmp_path / "extri.yml", tmp_path / "intri.yml"]


def test_easymocap_intri_and_extri_make_one_calibration(tmp_path):
    cams = ring(3)
    paths = _easymocap(tmp_path, cams)
    assert F.is_intri_extri_pair(paths) and not F.is_intri_extri_pair(paths[:1])
    cal = F.load(paths)
    assert cal.format == "easymocap-yaml" and cal.unit == "m"
    assert [v.name for v in cal.views] == ["00", "01", "02"]
    # EasyMocap keeps no size: twice the principal point until the ingest takes the video's
    assert not any(v.sized for v in cal.views)
    assert all(abs(v.camera.width - 640) <= 1 and abs(v.camera.height - 480) <= 1
               for v in cal.views)
    _same([replace(v, camera=Camera(v.camera.K, v.camera.R, v.camera.t, 640, 480))
           for v in cal.views], cams)
    np.testing.assert_allclose(cal.views[2].dist, DIST)
    # in an upload, the two files together are the calibration
    vids = [write_video(tmp_path / f"{n}.mp4", [np.zeros((48, 64, 3), np.uint8)] * 3)
            for n in ("01", "00")]
    views, found = V.gather(vids + paths, tmp_path, None)
    assert [s for s, _ in views] == ["01", "00"] and sorted(found) == sorted(paths)
    with pytest.raises(DoppelError) as e:
        F.load([paths[0], paths[0]])
    assert e.value.code == ErrorCode.invalid_calibration


def test_panoptic_calibration_in_centimetres(tmp_path):
    cams = ring(4)
    recs = [{"name": f"00_{i:02d}", "type": "hd", "resolution": [c.width, c.height],
             "panel": 0, "node": i, "K": c.K.tolist(), "distCoef": DIST,
             "R": c.R.tolist(), "t": (c.t * 100).reshape(3, 1).tolist()}
            for i, c in enumerate(cams.values())]
    p = tmp_path / "calibration_171204_pose1.json"
    p.write_text(json.dumps({"calibDataSource": "171204_calib_norm", "cameras": recs}))
    cal = F.load(p)
    assert cal.format == "panoptic-json" and cal.unit == "cm" and cal.subset_ok
    assert "centimetres" in cal.record()["converted"][0]
    _same(cal.views, cams)
    np.testing.assert_allclose(cal.views[0].dist, DIST)
    # the dome lists every camera: a capture uses some of them
    assert C.match_views(["hd_00_03", "hd_00_01"], cal.views, cal.subset_ok) == [3, 1]
    with pytest.raises(DoppelError) as e:
        C.match_views(["hd_00_03", "hd_00_01"], cal.views)
    assert e.value.code == ErrorCode.calibration_mismatch


def test_our_json_is_said_to_be_metres(tmp_path):
    cams = ring(2)
    doc = {"cameras": [c.to_dict(n) for n, c in cams.items()]}
    p = tmp_path / "c"
    p.write_text(json.dumps(doc))
    assert F.load(p).record() == {"format": "doppel-json", "unit": "m", "converted": []}
