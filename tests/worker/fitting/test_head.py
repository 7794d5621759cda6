"""The head fit on landmarks whose answer is known: anny's own face (a known phenotype,
head pose and expression) projected through the landmark map recovers the pose and the
expression, and the held-out frames reproject as well as the key frames."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from worker.body.expressions import action_deltas
from worker.body.model import ANNY_TO_CAMERA
from worker.fitting.head import (
    HeadFit,
    fit_head,
    landmark_points,
    rest_body,
    shape_mismatch_mm,
    similarity_free,
    spread,
)
from worker.perception.face import FaceTrack
from worker.render.camera import Camera, intrinsics


def _track(rest, faces, weights, rotations, cam, centre, distance=0.6) -> FaceTrack:
    names, deltas = action_deltas()
    T = len(weights)
    lms = np.zeros((T, 478, 3), np.float32)
    for t in range(T):
        v = rest + np.einsum("k,kvc->vc", weights[t], deltas)
        p = landmark_points(v, faces)
        R = Rotation.from_euler("xyz", rotations[t], degrees=True).as_matrix()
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
    rot = np.stack([np.zeros(T), np.linspace(-20, 20, T), np.zeros(T)], 1)
    centre = landmark_points(body.rest_vertices, body.faces)[:468].mean(0)
    track = _track(body.rest_vertices, body.faces, w, rot, cam, centre)
    fit = fit_head(track, cam, body.rest_vertices, body.faces)
    assert fit.error_px[fit.key].mean() < 0.6 and fit.held_out_error_px() < 0.8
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


def test_shape_mismatch_is_the_rms_offset_difference_over_the_shared_face():
    cam = Camera(intrinsics(64, 64, fov_y_deg=40.0), ANNY_TO_CAMERA, np.zeros(3), 64, 64)
    off = np.zeros((4, 3), np.float32)
    a = HeadFit(np.zeros(1, np.int64), np.ones(1, bool), np.eye(4)[None], np.zeros((1, 52)),
                (), off, np.array([1.0, 1.0, 1.0, 0.0], np.float32), np.zeros((1, 468)), cam)
    moved = off.copy()
    moved[:2, 2] = 0.003  # 3 mm on two of the three shared face vertices, 9 mm off the face
    moved[3, 0] = 0.009
    b = HeadFit(a.used, a.key, a.world, a.weights, (), moved, a.coverage, a.error_px, cam)
    assert shape_mismatch_mm(a, a) == 0.0
    assert abs(shape_mismatch_mm(a, b) - np.sqrt(2 / 3) * 3.0) < 1e-4


def test_the_shape_keeps_no_motion_of_the_whole_face():
    rng = np.random.default_rng(0)
    pts = rng.normal(0.0, 0.05, (30, 3))
    Q = similarity_free(pts)
    c = pts - pts.mean(0)
    turn = Rotation.from_rotvec([0.01, -0.02, 0.015]).as_matrix()
    moved = 1.003 * c @ turn.T + [0.002, -0.001, 0.004] - c  # a small similarity motion
    assert np.abs(Q @ moved.ravel()).max() < 1e-4 < np.abs(moved).max() / 20  # removed, up to
    # second order in the turn (0.02 mm here)
    bump = np.zeros_like(pts)
    bump[:5, 1] = 0.004  # a few points pushed out: a change of shape
    kept = Q @ bump.ravel()
    assert np.allclose(Q @ kept, kept, atol=1e-9)  # a projector
    assert np.linalg.norm(kept) > 0.5 * np.linalg.norm(bump)


def test_a_fast_turn_seen_in_two_runs_keeps_each_frames_pose():
    """The bench's head clip: a whole turn in 12 sampled frames (30 degrees each), the face
    found in frames 0-2 and 10-11 only. Each frame's pose comes from its own landmarks; a
    smoothness between consecutive fitted frames had pulled frames 2 and 10 (120 degrees
    apart) together, leaving them 20-50 degrees off."""
    cam = Camera(intrinsics(480, 480, fov_y_deg=40.0), ANNY_TO_CAMERA, np.zeros(3), 480, 480)
    body = rest_body(cam)
    names, _ = action_deltas()
    yaw = np.array([0.0, 30.0, 60.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -60.0, -30.0])
    rot = np.stack([np.zeros(12), np.zeros(12), yaw], 1)
    centre = landmark_points(body.rest_vertices, body.faces)[:468].mean(0)
    track = _track(body.rest_vertices, body.faces, np.zeros((12, len(names)), np.float32),
                   rot, cam, centre)
    track = FaceTrack(track.landmarks, track.boxes,
                      np.isin(np.arange(12), [0, 1, 2, 10, 11]), track.size)
    fit = fit_head(track, cam, body.rest_vertices, body.faces, iters=(150, 100))
    for t, i in enumerate(fit.used):
        true = Rotation.from_euler("xyz", rot[i], degrees=True)
        off = (Rotation.from_matrix(fit.world[t, :3, :3]) * true.inv()).magnitude()
        assert np.degrees(off) < 3.0, (i, np.degrees(off))
