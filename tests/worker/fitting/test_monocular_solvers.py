"""The monocular fit under both solvers on synthetic evidence of a held-out CMU pose seen by
the fit's own camera: the learned one (learned prior, 85 steps, the phenotype's step larger) and the
classical one both land on the keypoints."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
import torch

from doppel.media import Frames
from worker.body import keypoints
from worker.body import model as body
from worker.body.motion_prior.train import DATA, HELD_OUT
from worker.fitting import monocular
from worker.fitting.learned_start.synth import pose_keypoints
from worker.fitting.learned_start.train import load_poses
from worker.perception.pose import Perception

W, H, T = 384, 512, 3


def _evidence() -> tuple[Frames, Perception]:
    rv = load_poses(DATA, 40, HELD_OUT[:1])[HELD_OUT[0]][0][:T]
    frames = Frames([np.zeros((H, W, 3), np.uint8)] * T, np.arange(T), 3.0, 3.0, (W, H),
                    1.0, T)
    cam = monocular.camera_for(frames, None)
    kp = pose_keypoints(rv, np.zeros((T, 3)), np.full(6, 0.5)) + np.array([0.0, 4.0, 0.0])
    lm = np.zeros((T, 33, 4), np.float32)
    world = np.zeros((T, 33, 3), np.float32)
    masks = np.zeros((T, H, W), np.uint8)
    ok = keypoints.MP_INDEX >= 0
    for t in range(T):
        uv, _ = cam.project(kp[t])
        lm[t, keypoints.MP_INDEX[ok], :2] = uv[ok]
        lm[t, keypoints.MP_INDEX[ok], 3] = 1.0
        kc = kp[t] @ body.ANNY_TO_CAMERA.T
        world[t, keypoints.MP_INDEX[ok]] = kc[ok] - kc[[11, 12]].mean(0)
        hull = cv2.convexHull(uv.astype(np.int32))
        cv2.fillConvexPoly(masks[t], hull, 1)
    return frames, Perception(lm, world, masks, np.ones(T, bool))


@pytest.mark.parametrize("solver", ["learned", "classical"])
def test_both_solvers_fit_the_keypoints(solver):
    frames, per = _evidence()
    cam = monocular.camera_for(frames, None)
    cfg = monocular.config_for(solver)
    model, info = monocular.fit(frames, per, np.arange(T), cam, cfg)
    assert sum(cfg.iters) == (85 if solver == "learned" else 220)
    with torch.no_grad():
        uv, _ = cam.project_torch(body.keypoint_regressor()(model()))
    xy, conf = info["targets"]
    err = np.linalg.norm(uv.numpy() - xy, axis=-1)[conf > 0.5]
    # median px on a 512 px image; measured 4.9 (learned, from the rest pose) and 4.9
    # (classical)
    assert np.median(err) < CEILING_PX[solver], np.median(err)


CEILING_PX = {"learned": 7.0, "classical": 7.0}


def test_the_lowest_seen_foot_point_stands_on_the_floor():
    floor = torch.tensor([0.0, 0.0, 0.1])  # level, 10 cm up
    feet = torch.zeros(2, 8, 3)
    feet[..., 2] = torch.linspace(0.1, 0.3, 8)  # frame 0: its lowest point on the floor
    feet[1, :, 2] += 0.05  # frame 1: floating 5 cm
    seen = torch.ones(2, 8, dtype=torch.bool)
    # (0 + 1) / 2 frames in (5 cm)^2
    assert float(monocular.ground_energy(feet, seen, floor)) == pytest.approx(0.5, abs=1e-5)
    seen[1, :] = False  # frame 1's feet unseen: only frame 0 counts
    assert float(monocular.ground_energy(feet, seen, floor)) == pytest.approx(0.0, abs=1e-6)
    feet[0, 3, 2] = 0.0  # a seen point 10 cm under the floor: lowest and below both count
    assert float(monocular.ground_energy(feet, seen, floor)) == pytest.approx(8.0, abs=1e-4)


def test_a_warm_start_fits_keyframes_first_and_lands_on_the_keypoints():
    frames, per = _evidence()
    # nine frames (the three poses three times), keyframes about every 3rd: 0, 3, 5, 8
    frames = Frames(frames.images * 3, np.arange(9), 3.0, 3.0, (W, H), 1.0, 9)
    per = Perception(*(np.concatenate([a] * 3)[:9] for a in (per.landmarks, per.world,
                                                               per.masks, per.found)))
    cam = monocular.camera_for(frames, None)
    cfg = dataclasses.replace(monocular.LEARNED, warm_stride=3, warm_iters=(20, 20),
                              weights=dataclasses.replace(monocular.LEARNED.weights,
                                                          ground=0.3))
    model, info = monocular.fit(frames, per, np.arange(9), cam, cfg)
    assert info["warm_keyframes"] == 4 and len(info["energy"]) == 3
    assert "ground" in info["energy"][1]
    with torch.no_grad():
        uv, _ = cam.project_torch(body.keypoint_regressor()(model()))
    xy, conf = info["targets"]
    err = np.linalg.norm(uv.numpy() - xy, axis=-1)[conf > 0.5]
    assert np.median(err) < CEILING_PX["learned"], np.median(err)
