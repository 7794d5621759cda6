"""Re-aiming cameras from detections: known principal-point errors on a synthetic rig are
recovered, an exact rig is left alone, and on the real Pose2Sim capture (Qualisys file,
MediaPipe on a few frames) the per-camera disagreement falls under what was measured."""

from __future__ import annotations

import numpy as np
import pytest

from doppel import media
from tests.helpers.rigs import ring
from tests.servers import REAL
from worker.body import keypoints
from worker.multiview import calibration as C
from worker.multiview import calibration_formats as F
from worker.multiview import refinement as R
from worker.perception.pose import detect

CAPTURE = REAL / "multiview_pose2sim" / "Demo_SinglePerson"


def _scene(seed=0, T=12, J=23):
    rng = np.random.default_rng(seed)
    cams = list(ring(4).values())
    X = rng.normal([0, 0, 1.0], [0.25, 0.25, 0.5], (T, J, 3))
    xy = np.stack([c.project(X)[0] for c in cams]) + rng.normal(0, 1.0, (4, T, J, 2))
    conf = np.ones((4, T, J))
    return cams, xy, conf


def test_known_principal_point_errors_are_recovered():
    cams, xy, conf = _scene()
    truth = np.array([[0, 0], [9.0, -4.0], [-6.0, 7.0], [3.0, 5.0]])
    wrong = [R.shifted(c, -s) for c, s in zip(cams, truth, strict=True)]  # as "calibrated"
    d = R.estimate_shifts(wrong, xy, conf, 10.0)
    assert np.abs(d - truth).max() < 2.0, d  # up to what the triangulation can tell apart
    # the bundle adjustment may explain a shift by a small turn instead: judged by the
    # views' agreement
    p, info = R.refine(wrong, xy, conf, 10.0)
    assert info["applied"], info
    assert info["disagreement_px_after"] < 0.5 * info["disagreement_px_before"]
    assert (p[0, :6] == 0).all()  # the first view's pose holds the world


def test_a_turned_and_moved_camera_is_put_back():
    cams, xy, conf = _scene(2)
    wrong = list(cams)
    wrong[2] = R.adjusted(cams[2], np.array([0.01, -0.008, 0.005, 0.02, -0.01, 0.015,
                                            0, 0, 0.01]))
    before = R.loo_disagreement(wrong, xy, conf, 10.0)
    p, info = R.refine(wrong, xy, conf, 10.0)
    after = R.loo_disagreement(R.moved(wrong, p), xy, conf, 10.0)
    assert info["applied"] and after.max() < 0.3 * before.max(), (before, after)


def test_an_exact_rig_is_left_alone():
    cams, xy, conf = _scene(1)
    d, info = R.refine(cams, xy, conf, 10.0)
    assert not info["applied"] and (d == 0).all(), info
    d, info = R.refine(cams[:2], xy[:2], conf[:2], 10.0)
    assert not info["applied"] and "3 or more" in info["reason"]


# measured here (10 frames a view at 720x1280, the file as read): leave-one-camera-out
# medians 16.9 / 20.1 / 21.5 / 19.0 px, mean 19.4; re-aimed on all 10 frames 12.4 / 17.8 /
# 12.0 / 15.4, mean 14.4 (shifts cam02 (-4.7, -4.2), cam03 (12.1, 7.8), cam04 (3.6, -3.5));
# bundle-adjusted on all 10 (session 9) 11.1 / 17.1 / 12.0 / 14.1, mean 13.6: in sample,
# and still far from the few px of a calibration that explained the detections
LOO_MEAN_AS_CALIBRATED_PX = 19.4
LOO_MEAN_REAIMED_CEILING_PX = 16.0
LOO_MEAN_ADJUSTED_CEILING_PX = 15.0


@pytest.mark.real
def test_real_qualisys_capture_reprojects_and_re_aims():
    cal = F.load(CAPTURE / "calibration" / "Calib.qca.txt")
    xy, conf, cams = [], [], []
    for v in cal.views:
        f = media.read_frames(CAPTURE / "videos" / f"{v.name}.mp4", "video/mp4", 10, 1280)
        p = detect(f, 0.5)
        x, c = keypoints.targets(p.landmarks)
        cam = v.camera.scaled(f.scale)
        view = C.CalibratedView(v.name, cam, v.dist)
        xy.append(C.undistort_points(view, x))
        conf.append(np.where(p.found[:, None], c, 0.0))
        cams.append(cam)
    xy, conf = np.stack(xy), np.stack(conf)
    tau = 0.02 * 1280
    loo = R.loo_disagreement(cams, xy, conf, tau)
    assert np.isfinite(loo).all() and loo.mean() < LOO_MEAN_AS_CALIBRATED_PX + 3.0, loo
    d = R.estimate_shifts(cams, xy, conf, tau)
    after = R.loo_disagreement([R.shifted(c, s) for c, s in zip(cams, d, strict=True)], xy,
                               conf, tau)
    assert after.mean() < LOO_MEAN_REAIMED_CEILING_PX, after
    assert np.abs(d).max() < R.MAX_SHIFT * 1280
    p, _ = R.bundle_adjust(cams, xy, conf, tau)
    adjusted = R.loo_disagreement(R.moved(cams, p), xy, conf, tau)
    assert adjusted.mean() < LOO_MEAN_ADJUSTED_CEILING_PX, adjusted
