"""Multi-view jobs through the service: the real Pose2Sim capture (4 calibrated cameras)
gives a valid avatar with per-view scores; each bad upload fails with its stable code."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from tests.helpers.clips import write_video
from tests.helpers.rigs import ring
from tests.servers import REAL, wait_state
from worker.bench.generate import cameras_json
from worker.export import validate

CAPTURE = REAL / "multiview_pose2sim" / "Demo_SinglePerson"
# Bounds around what this machine kind measured on the real capture with these options (6
# frames, cam04 held out, no deformation; issue 18, session 9: held-out naked-body IoU
# 0.759 against MediaPipe's mask (session 7: 0.746; 0.589 before the views' left/right
# labels were made to agree and the silhouettes weighed more), fit-view triangulation
# reprojection 9.4 px mean at 725x1280 (session 7: 11.8, before that 26.8), with
# MediaPipe's temporal filters off; session 10, 300 full-stage steps: 0.767 in the fit
# alone on the same frames): a floor and a ceiling with some room.
HELD_OUT_IOU_FLOOR = 0.74
REPROJECTION_PX_CEILING = 12.0


def post(client, paths, options: dict):
    handles = [open(p, "rb") for p in paths]
    try:
        return client.post("/v1/jobs", files=[("files", (p.name, h)) for p, h in
                                              zip(paths, handles, strict=True)],
                           data={"options": json.dumps({"kind": "multiview"} | options)})
    finally:
        for h in handles:
            h.close()


@pytest.mark.real
def test_real_capture_through_the_service(client, tmp_path):
    up = tmp_path / "capture.zip"
    with zipfile.ZipFile(up, "w") as z:
        for v in sorted((CAPTURE / "videos").glob("cam*.mp4")):
            z.write(v, f"videos/{v.name}")
        z.write(CAPTURE / "calibration" / "Calib.qca.txt", "calibration/Calib.qca.txt")
    # the deformation stage (its own tests) costs ~2 min here: left out to keep this fast
    r = post(client, [up], {"max_frames": 6, "texture_size": 256, "held_out_view": 3,
                            "deformation": False})
    assert r.status_code == 202, r.text
    job = wait_state(client, r.json()["id"], {"succeeded"}, 600)
    arts = {a["name"]: a for a in client.get(f"/v1/jobs/{job['id']}/artifacts").json()["items"]}
    assert {"avatar.glb", "frames.glb", "body.json", "metrics.json", "turntable.png",
            "texture.png", "keypoints.json"} <= set(arts)
    files = {}
    for name in ("avatar.glb", "frames.glb", "metrics.json", "body.json"):
        files[name] = tmp_path / name
        files[name].write_bytes(client.get(arts[name]["url"]).content)
    for name in ("avatar.glb", "frames.glb"):
        assert validate.summary(validate.validate(files[name]))["errors"] == 0, name
    body = json.loads(files["body.json"].read_text())
    assert [c["name"] for c in body["cameras"]] == ["cam01", "cam02", "cam03", "cam04"]
    assert [c["fit"] for c in body["cameras"]] == [True, True, True, False]
    m = json.loads(files["metrics.json"].read_text())
    tri, bf = m["triangulation"], m["body_fit"]
    # the Qualisys file's units, said so; cam01 and cam02 are 1080 of the calibrated 1088
    # px wide (the codec's crop), padded back without a warning
    assert m["input"]["calibration"]["format"] == "qualisys-qca"
    assert m["input"]["calibration"]["unit"] == "mm"
    assert m["input"]["codec_padding_px"] == {"cam01": [8, 0], "cam02": [8, 0]}
    assert not any("padded" in w for w in job["warnings"])
    # the job page's per-view table
    pv = job["metrics"]["per_view"]
    assert [v["held_out"] for v in pv.values()] == [False, False, False, True]
    assert pv["cam04"]["mask_iou"] == bf["mask_iou_per_view"]["cam04"]
    assert tri["joints_triangulated_share"] > 0.8
    # MediaPipe swaps cam02's sides in 3 of these 6 frames (both groups): put back
    assert tri["left_right_swapped"]["cam02"] >= 4, tri["left_right_swapped"]
    assert tri["reprojection_px_fit_views"] < REPROJECTION_PX_CEILING
    assert bf["views_held_out"] == ["cam04"]
    assert bf["mask_iou_held_out"] > HELD_OUT_IOU_FLOOR
    assert bf["mask_iou_fit_views"] > bf["mask_iou_held_out"] - 0.2
    assert m["texture"]["texels_seen_share"] > 0.5


def test_synthetic_case_through_the_service(client, tmp_path):
    """The benchmark generator's multi-view case (4 calibrated views of a clothed subject,
    our calibration JSON), deformation on: a valid avatar, and the deformed surface fits
    the held-out view's silhouette better than the fitted body."""
    from worker.bench import generate as G
    from worker.bench import subjects as S

    case = tmp_path / "multiview"
    info = G.case_multiview(case, G.PRESETS["small"], 0, S.default_subjects(0),
                            np.random.default_rng([0, 2]))
    inputs = [case / i for i in info["clips"][0]["inputs"] if not i.startswith("input/moment/")]
    r = post(client, inputs, {"max_frames": 4, "texture_size": 256, "held_out_view": 3})
    assert r.status_code == 202, r.text
    job = wait_state(client, r.json()["id"], {"succeeded"}, 600)
    arts = {a["name"]: a for a in client.get(f"/v1/jobs/{job['id']}/artifacts").json()["items"]}
    glb = tmp_path / "avatar.glb"
    glb.write_bytes(client.get(arts["avatar.glb"]["url"]).content)
    assert validate.summary(validate.validate(glb))["errors"] == 0
    m = client.get(arts["metrics.json"]["url"]).json()
    held = m["deformation"]["held_out_views"]
    assert held["views"] == [3]
    assert held["iou_deformed"] > held["iou_fitted"], held
    assert held["boundary_px_deformed"] < held["boundary_px_fitted"], held


def _videos(tmp_path, names, lengths, size=(96, 128)):
    rng = np.random.default_rng(0)
    out = []
    for n, k in zip(names, lengths, strict=True):
        frames = [rng.integers(0, 255, (*size, 3), np.uint8) for _ in range(k)]
        out.append(write_video(tmp_path / f"{n}.mp4", frames))
    return out


def _calibration(tmp_path, n: int, edit=None):
    doc = cameras_json({k: c for k, c in list(ring(n).items())})
    for c in doc["cameras"]:
        c["width"], c["height"] = 128, 96
        c["K"] = [[100.0, 0, 63.5], [0, 100.0, 47.5], [0, 0, 1]]
    if edit:
        edit(doc)
    p = tmp_path / "calibration.json"
    p.write_text(json.dumps(doc))
    return p


def _fails_with(client, paths, code: str) -> dict:
    r = post(client, paths, {"max_frames": 4})
    assert r.status_code == 202, r.text
    job = wait_state(client, r.json()["id"], {"failed"}, 120)
    assert job["error"]["code"] == code, job["error"]
    assert job["error"]["hint"]
    return job


def test_bad_multiview_uploads_fail_with_stable_codes(client, tmp_path):
    vids = _videos(tmp_path, ["cam00", "cam01"], [40, 40])
    bad = tmp_path / "calib.json"
    bad.write_text('{"cameras": [{"name": "cam00", "K": "oops"}]}')
    _fails_with(client, [*vids, bad], "invalid_calibration")
    # a calibrated camera without a view
    _fails_with(client, [*vids, _calibration(tmp_path, 3)], "calibration_mismatch")
    # no calibration at all
    _fails_with(client, vids, "calibration_mismatch")

    def negative_focal(doc):
        doc["cameras"][1]["K"][0][0] = -100.0

    _fails_with(client, [*vids, _calibration(tmp_path, 2, negative_focal)],
                "inconsistent_calibration")
    short = _videos(tmp_path, ["cam00", "cam01"], [40, 34])
    _fails_with(client, [*short, _calibration(tmp_path, 2)], "frame_count_mismatch")


@pytest.mark.real
def test_a_calibration_of_other_cameras_fails_in_triangulation(client, tmp_path):
    """cam01's and cam03's calibrations swapped: every check of the file passes, but the
    views' detections do not meet in 3D."""
    qca = (CAPTURE / "calibration" / "Calib.qca.txt").read_text()
    qca = qca.replace('serial="cam01"', 'serial="tmp"').replace('serial="cam03"',
                                                               'serial="cam01"')
    cal = tmp_path / "swapped.qca.txt"
    cal.write_text(qca.replace('serial="tmp"', 'serial="cam03"'))
    videos = sorted((CAPTURE / "videos").glob("cam*.mp4"))
    r = post(client, [*videos, cal], {"max_frames": 2, "until": "triangulation"})
    assert r.status_code == 202, r.text
    job = wait_state(client, r.json()["id"], {"failed"}, 300)
    assert job["error"]["code"] == "inconsistent_calibration", job["error"]
    assert job["stage"] == "triangulation"


def test_messages_name_the_views_as_uploaded(client, tmp_path):
    """A view is named by the user's file (`front`), never by how it is stored."""
    vids = _videos(tmp_path, ["front", "cam01"], [40, 40])
    job = _fails_with(client, [*vids, _calibration(tmp_path, 2)], "calibration_mismatch")
    assert "view 'front'" in job["error"]["message"], job["error"]
    assert "00_" not in job["error"]["message"]
