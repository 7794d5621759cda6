"""The head fit on landmarks whose answer is known: anny's own face (a known phenotype,
head pose and expression) projected through the landmark map of each frame's turn recovers
the pose and the expression, and the held-out frames reproject as well as the key frames;
the per-turn maps' weights and the head's turn are checked on their own."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from worker.body.expressions import action_deltas
from worker.body.model import ANNY_TO_CAMERA
from worker.fitting.head import (
    fit_head,
    head_yaw,
    landmark_points,
    landmark_points_by_yaw,
    rest_body,
    spread,
    yaw_maps,
    yaw_weights,
)
from worker.perception.face import FaceTrack
from worker.render.camera import Camera, intrinsics


def _track(rest, faces, weights, rotations, cam, centre, distance=0.6) -> FaceTrack:
    names, deltas = action_deltas()
    T = len(weights)
    lms = np.zeros((T, 478, 3), np.float32)
    for t in range(T):
        v = rest + np.einsum("k,kvc->vc", weights[t], deltas)
        R = Rotation.from_euler("xyz", rotations[t], degrees=True).as_matrix()
        # FaceMesh's points of this turn (rotations' third angle: about anny's up, Z)
        p = np.einsum("y,ykd->kd", yaw_weights(np.array([rotations[t][2]]))[0],
                      landmark_points_by_yaw(v, faces))
        # the face centre `distance` in front of the camera (anny's -Y faces it)
        world = (p - centre) @ R.T + np.array([0.0, distance, 0.0])
        xy, _ = cam.project(world)
        lms[t, :, :2] = xy
    return FaceTrack(lms, np.zeros((T, 4), np.float32), np.ones(T, bool),
                     (cam.width, cam.height))


def test_pose_and_expression_are_recovered():
    cam = Camera(intrinsics(640, 480, fov_y_deg=40.0), ANNY_TO_CAMERA, np.zeros(3), 640, 480)
    body = rest_body(cam)
    names, _ = action_deltas()
    jaw, smile = names.index("jawOpen"), names.index("mouthSmileLeft")
    T = 6
    w = np.zeros((T, len(names)), np.float32)
    w[:, jaw] = np.linspace(0.0, 0.8, T)
    w[3:, smile] = 0.6
    # nodding (about X) and turning (about Z, anny's up) at once
    rot = np.stack([np.linspace(-8, 8, T), np.zeros(T), np.linspace(-35, 35, T)], 1)
    centre = landmark_points(body.rest_vertices, body.faces)[:468].mean(0)
    track = _track(body.rest_vertices, body.faces, w, rot, cam, centre)
    fit = fit_head(track, cam, body.rest_vertices, body.faces)
    # over the landmarks facing the camera (the fit leaves out the far side of a turned face)
    key = fit.error_px[fit.key][fit.visible[fit.key]].mean()
    # measured 0.73 / 1.09 px
    assert key < 1.0 and fit.held_out_error_px() < 1.4
    assert np.abs(fit.weights[:, jaw] - w[:, jaw]).max() < 0.2
    assert fit.weights[5, jaw] > fit.weights[0, jaw] + 0.4  # the mouth opens
    assert fit.weights[4:, smile].mean() > fit.weights[:3, smile].mean() + 0.2
    # the same face: hardly any shape offset (< 4 mm anywhere)
    assert np.linalg.norm(fit.offsets, axis=1).max() < 0.004


def test_spread_fades_to_zero_off_the_face():
    centres = np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0]])
    disp = np.array([[0.0, 0.0, 0.01], [0.0, 0.0, 0.01]])
    pts = np.array([[0.01, 0.0, 0.0], [0.0, 0.3, 0.0]])
    off, cov = spread(pts, centres, disp)
    assert cov[0] > 0.9 and cov[1] == 0.0
    assert np.allclose(off[0], [0, 0, 0.01 * cov[0]], atol=1e-6) and np.allclose(off[1], 0)


def test_yaw_weights_interpolate_between_the_nearest_turns():
    yaws = yaw_maps()[0]
    assert yaws[0] <= -60 and yaws[-1] >= 60 and (np.diff(yaws) > 0).all()
    w = yaw_weights(np.array([yaws[2], 0.5 * (yaws[3] + yaws[4]), -200.0, 200.0]))
    assert np.allclose(w.sum(1), 1.0)
    assert w[0, 2] == 1.0 and np.allclose(w[1, 3:5], 0.5)
    assert w[2, 0] == 1.0 and w[3, -1] == 1.0  # beyond the ends: the end turn's map


def test_head_yaw_is_the_turn_from_the_camera():
    cam = Camera(intrinsics(640, 480, fov_y_deg=40.0), ANNY_TO_CAMERA, np.zeros(3), 640, 480)
    centre = np.array([[0.0, 0.6, 0.0]] * 3)  # in front of the camera (anny's +Y)
    # anny's front is -Y: unturned, the face looks at the camera at the origin
    R = Rotation.from_euler("z", [[30.0], [0.0], [-45.0]], degrees=True)
    assert np.allclose(head_yaw(R.as_matrix(), centre, cam), [30.0, 0.0, -45.0], atol=1e-6)
