"""Media probing goes by the bytes, never the name."""

from __future__ import annotations

import zipfile

import cv2
import pytest

from api_schemas.errors import DoppelError
from doppel import media
from tests.helpers.clips import SELF_ROTATION, WALK

pytestmark = pytest.mark.real


def test_real_footage_is_recognised_and_counted():
    assert media.sniff(SELF_ROTATION) == "image/gif"
    info = media.probe_video(SELF_ROTATION)
    assert (info.frames, info.width, info.height) == (53, 512, 512)
    assert 1.5 < info.duration_s < 1.7
    assert media.sniff(WALK) == "video/mp4"
    assert media.probe_video(WALK).frames == 230


@pytest.mark.parametrize("clip, code", [("empty", "empty_file"),
                                        ("truncated", "undecodable_media"),
                                        ("png_as_mp4", None)])
def test_probe_refuses_bad_files(clips, clip, code):
    if code is None:  # a PNG named .mp4 is a PNG
        assert media.probe(clips[clip]) == "image/png"
        assert "image/png" not in media.ACCEPTED_MEDIA["monocular"]
        return
    with pytest.raises(DoppelError) as e:
        media.probe(clips[clip])
    assert e.value.code == code


def test_read_frames_samples_evenly_and_scales():
    f = media.read_frames(WALK, "video/mp4", max_frames=20, max_side=640)
    assert len(f.images) == 20 and f.size == (640, 360)
    assert f.indices[1] - f.indices[0] == 12 and f.fps == pytest.approx(2.5)
    assert f.scale == pytest.approx(640 / 1768)


def test_read_frames_at_given_indices_matches_sequential_decoding():
    full = media.read_frames(WALK, "video/mp4", max_frames=30, max_side=320)  # every 23rd
    picked = [int(i) for i in full.indices[[3, 4, 9]]]
    f = media.read_frames(WALK, "video/mp4", max_frames=99, max_side=320,
                          indices=[*picked, 10**6])  # one past the end: left out
    assert f.indices.tolist() == picked
    for got, k in zip(f.images, (3, 4, 9), strict=True):
        assert (got == full.images[k]).all()
    assert f.fps == pytest.approx(full.source_fps / ((picked[2] - picked[0]) / 2))


def test_zip_of_frames(tmp_path):
    cap = cv2.VideoCapture(str(SELF_ROTATION))
    z = tmp_path / "frames.zip"
    with zipfile.ZipFile(z, "w") as zf:
        for i in range(12):
            ok, img = cap.read()
            zf.writestr(f"seq/frame_{i + 1}.png", cv2.imencode(".png", img)[1].tobytes())
    assert media.probe(z) == "application/zip"
    f = media.read_frames(z, "application/zip", max_frames=6, max_side=256)
    assert len(f.images) == 6 and list(f.indices) == [0, 2, 4, 6, 8, 10]
    assert f.images[0].shape == (256, 256, 3)
    g = media.read_frames(z, "application/zip", max_frames=6, max_side=256, indices=[1, 5, 40])
    assert list(g.indices) == [1, 5] and len(g.images) == 2


@pytest.mark.parametrize("ext, fourcc, media_type", [
    (".mp4", "mp4v", "video/mp4"), (".mov", "mp4v", "video/quicktime"),
    (".webm", "VP80", "video/webm"), (".avi", "MJPG", "video/x-msvideo"),
])
def test_every_accepted_container_decodes(tmp_path, ext, fourcc, media_type):
    cap = cv2.VideoCapture(str(SELF_ROTATION))
    path = tmp_path / f"clip{ext}"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 30, (512, 512))
    for _ in range(40):
        ok, img = cap.read()
        vw.write(img)
    vw.release()
    assert media.probe(path) == media_type
    assert media_type in media.ACCEPTED_MEDIA["monocular"]
    assert media.probe_video(path).frames == 40


def test_a_photo_is_one_frame_in_png_jpeg_or_webp(tmp_path):
    import numpy as np

    img = np.zeros((300, 500, 3), np.uint8)
    img[:, :250] = (0, 0, 255)  # BGR red on the left half
    for ext, kind in ((".png", "image/png"), (".jpg", "image/jpeg"), (".webp", "image/webp")):
        path = tmp_path / f"photo{ext}"
        assert cv2.imwrite(str(path), img)
        assert media.probe(path) == kind and kind in media.ACCEPTED_MEDIA["image"]
        f = media.read_photo(path, max_side=250)
        assert len(f.images) == 1 and f.total == 1
        assert f.source_size == (500, 300) and f.size == (250, 150) and f.scale == 0.5
        assert f.images[0][75, 10, 0] > 200 and f.images[0][75, 10, 2] < 50  # RGB order
    assert "image/webp" not in media.ACCEPTED_MEDIA["monocular"]
