"""Previews: the fit over the frames (MP4) and the textured turntable (PNG)."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from tests.helpers.avatars import synthetic_avatar
from tests.helpers.clips import read_frames
from tests.helpers.textures import render_frames
from worker.body.expressions import Expressions
from worker.export.preview import (
    face_camera,
    overlay_frames,
    overlay_video,
    turntable,
    turntable_cameras,
    write_png,
)
from worker.render.raster import rasterize


def _frames():
    av = synthetic_avatar()
    tex = np.full((64, 64, 3), 90, np.uint8)
    return av, render_frames(av, tex, background=(20, 20, 20))


def test_overlay_draws_the_fit_only_where_the_mesh_is(tmp_path):
    av, (images, _) = _frames()
    out = overlay_frames(av, images)
    assert len(out) == av.num_frames
    for t, (o, img) in enumerate(zip(out, images, strict=True)):
        assert o.shape == img.shape and o.dtype == np.uint8
        mask = rasterize(av.posed(t), av.faces, av.camera).mask
        np.testing.assert_array_equal(o[~mask], img[~mask])
        # the fit is bluish: blue rises inside the mesh
        assert o[mask][:, 2].astype(float).mean() > img[mask][:, 2].astype(float).mean() + 40
    path = tmp_path / "overlay.mp4"
    codec = overlay_video(av, images, path)
    assert codec in ("vp09", "mp4v")
    assert path.read_bytes()[4:8] == b"ftyp"
    cap = cv2.VideoCapture(str(path))
    assert cap.get(cv2.CAP_PROP_FPS) == av.fps
    got = read_frames(path)
    assert len(got) == av.num_frames
    mse = np.mean((got[3].astype(float) - out[3].astype(float)) ** 2)
    assert 10 * np.log10(255 ** 2 / mse) > 28  # lossy, but the same picture


def test_overlay_downscales_large_frames():
    av, (images, _) = _frames()
    out = overlay_frames(av, images, max_side=192)
    assert out[0].shape == (192, 128, 3)


def test_turntable_shows_the_textured_body_front_side_back(tmp_path):
    av = dataclasses.replace(synthetic_avatar(), texture=np.zeros((32, 32, 3), np.uint8))
    av.texture[:] = (200, 40, 40)
    img = turntable(av, height=384)
    assert img.shape == (384, 3 * 192, 3)
    bg = np.all(img == 236, axis=-1)
    body = ~bg
    assert bg[0, 0] and bg[-1, -1]
    assert np.all(img[body][:, 0] > 2 * img[body][:, 1])  # red texture, lit
    views = [body[:, i * 192:(i + 1) * 192] for i in range(3)]
    width = [np.ptp(np.flatnonzero(v.any(0))) for v in views]
    assert width[1] < 0.6 * width[0] and abs(width[2] - width[0]) < 0.1 * width[0]  # side narrower
    # front and back: nearly mirror images (perspective differs a little)
    assert (views[0] & views[2][:, ::-1]).sum() > 0.9 * views[0].sum()
    for v, cam in zip(views, turntable_cameras(av.clothed_rest, 384), strict=True):
        np.testing.assert_array_equal(v, rasterize(av.clothed_rest, av.faces, cam).mask)
    # the front camera looks at the body's front (-Y)
    assert turntable_cameras(av.clothed_rest, 384)[0].center[1] < -1.0
    # without a texture: grey
    grey = turntable(dataclasses.replace(av, texture=None), height=384)
    px = grey[~np.all(grey == 236, axis=-1)].astype(int)
    assert np.abs(px[:, 0] - px[:, 1]).max() <= 1
    path = write_png(tmp_path / "t.png", img)
    np.testing.assert_array_equal(cv2.imread(str(path))[..., ::-1], img)


def test_the_face_view_aims_at_the_face_not_at_the_float_noise_elsewhere():
    """A parts avatar's face panel: centred on the vertices its facial actions move, though
    anny's actions also move every other vertex by float noise (as a real job's do)."""
    av = synthetic_avatar()
    v = av.clothed_rest
    V = len(v)
    rng = np.random.default_rng(0)
    deltas = rng.normal(0, 1e-6, (2, V, 3)).astype(np.float32)  # noise on the whole body
    top = v[:, 2] > np.quantile(v[:, 2], 0.9)  # the "face": the top tenth
    deltas[:, top, 1] -= 0.004
    av = dataclasses.replace(av, expressions=Expressions(("jawOpen", "eyeBlinkLeft"), deltas,
                                                         np.zeros((1, 2), np.float32), 1.0))
    front = turntable_cameras(v, 384)[0]
    cam = face_camera(av, front)
    pix, _ = cam.project(v[top].mean(0))
    assert np.allclose(pix, [(cam.width - 1) / 2, (cam.height - 1) / 2], atol=2.0)
    # nearer than the front view by the zoom
    d_front = np.linalg.norm(front.center - v.mean(0))
    assert abs(np.linalg.norm(cam.center - v[top].mean(0)) - d_front / 2) < 1e-6
    assert face_camera(dataclasses.replace(av, expressions=None), front) is None


def test_vp9_comes_from_pyav_and_reads_back_with_every_frame(tmp_path):
    """PyAV's libvpx writes the overlay (OpenCV's VP9 writer is the slow fallback); an odd
    size and a fractional frame rate are fine, and OpenCV decodes every frame."""
    from worker.export import preview

    rng = np.random.default_rng(0)
    base = cv2.resize(rng.integers(0, 255, (12, 8, 3), np.uint8), (203, 361),
                      interpolation=cv2.INTER_LINEAR)
    frames = [np.roll(base, 3 * t, axis=1) for t in range(12)]
    path = tmp_path / "v.mp4"
    assert preview._write_vp9(path, frames, 29.97)
    assert preview.write_video(path, frames, 29.97) == "vp09"
    cap = cv2.VideoCapture(str(path))
    assert cap.get(cv2.CAP_PROP_FRAME_WIDTH) == 203 and cap.get(cv2.CAP_PROP_FRAME_HEIGHT) == 361
    got = read_frames(path)
    assert len(got) == len(frames)
    mse = np.mean((got[5].astype(float) - frames[5].astype(float)) ** 2)
    assert 10 * np.log10(255 ** 2 / mse) > 28
