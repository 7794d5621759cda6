"""The back guess of a photo: a camera turned about the body's vertical sees the back
where the photo sees the front, and the mirrored photo lines up with it."""

from __future__ import annotations

import numpy as np

from worker.render.camera import Camera
from worker.texture.mirror import back_shot, behind, face_disc


def _camera() -> Camera:
    K = np.array([[500.0, 0, 200], [0, 500.0, 150], [0, 0, 1]])
    return Camera(K, np.eye(3), np.zeros(3), 400, 300)


def test_the_camera_behind_sees_the_back_from_the_same_distance():
    cam = _camera()
    pivot = np.array([0.1, 0.0, 3.0])  # camera axes: 3 m ahead, a little right
    back = behind(cam, pivot, up=np.array([0.0, -1.0, 0.0]))
    # the pivot stays where it was, at the same depth
    (p0, d0), (p1, d1) = cam.project(pivot[None]), back.project(pivot[None])
    assert np.allclose(p0, p1) and np.allclose(d0, d1)
    # a point on the front (towards the camera) is far from the camera behind
    front = pivot + [0.0, 0.0, -0.2]
    assert cam.project(front[None])[1][0] < back.project(front[None])[1][0]
    # a point on the person's right (image right) is on the image left from behind
    right = pivot + [0.3, 0.0, 0.0]
    col0, col1 = cam.project(right[None])[0][0, 0], back.project(right[None])[0][0, 0]
    pc = cam.project(pivot[None])[0][0, 0]
    assert col0 > pc > col1 and abs((col0 - pc) - (pc - col1)) < 1.0
    # the vertical is kept
    top = pivot + [0.0, -0.5, 0.0]
    assert np.allclose(cam.project(top[None])[0], back.project(top[None])[0])


def test_the_back_shot_mirrors_and_shades_the_photo_about_the_body():
    cam = _camera()
    verts = np.array([[0.1, -0.5, 3.0], [0.1, 0.5, 3.0]])  # centre projects to column 216.7
    img = np.full((300, 400, 3), 100, np.uint8)
    img[:, 230:240] = 250  # a bright stripe 13-23 px right of the centre
    mask = np.zeros((300, 400), np.uint8)
    mask[:, 230:240] = 1
    shot = back_shot(0, img, mask, cam, verts, shade=0.5)
    cols = np.flatnonzero(shot.mask[150])
    assert 193 <= cols.min() and cols.max() <= 204  # mirrored to 13-23 px left of it
    assert shot.image[150, cols[len(cols) // 2], 0] == 125 and shot.image[150, 300, 0] == 50
    assert shot.frame == 0 and shot.camera.width == 400


def test_the_face_is_not_mirrored_onto_the_back_of_the_head():
    cam = _camera()
    lm = np.zeros((33, 4), np.float32)
    lm[:11, :2] = [100, 50]
    lm[:11, 3] = 0.9
    lm[7, :2], lm[8, :2] = [90, 50], [110, 50]  # ears 20 px apart
    disc = face_disc(lm, (400, 300))
    assert disc[50, 100] and disc[50, 119] and not disc[50, 121] and disc.sum() < 1400
    mask = np.zeros((300, 400), np.uint8)
    mask[30:200, 80:120] = 1
    verts = np.array([[0.0, 0.0, 3.0]])  # the centre column is 200: mirrored to 280..320
    shot = back_shot(0, np.zeros((300, 400, 3), np.uint8), mask, cam, verts, hide=disc)
    assert shot.mask[150, 300] and not shot.mask[50, 300]  # body kept, face left out
    lm[:11, 3] = 0.1
    assert face_disc(lm, (400, 300)) is None  # a face not seen
