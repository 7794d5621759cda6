"""Zips are read within their limits: declared sizes and member counts are checked before a
byte is inflated, reads stop at the declared size, and an empty frame is a refusal."""

from __future__ import annotations

import struct
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from api_schemas.errors import DoppelError
from doppel import archives, media
from doppel.archives import ZipLimits

SMALL = ZipLimits(max_total_bytes=10_000, max_members=3, max_image_bytes=5_000)


def png(side: int = 8) -> bytes:
    return cv2.imencode(".png", np.full((side, side, 3), 128, np.uint8))[1].tobytes()


def make_zip(path: Path, members: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return path


def code_of(fn, *args) -> str:
    with pytest.raises(DoppelError) as e:
        fn(*args)
    return e.value.code


def test_too_many_members_or_bytes_are_refused_before_reading(tmp_path):
    many = make_zip(tmp_path / "many.zip", {f"f{i}.png": png() for i in range(4)})
    assert code_of(media.probe_zip, many, "many.zip", SMALL) == "payload_too_large"
    big = make_zip(tmp_path / "big.zip", {"f0.png": png(), "pad.bin": b"\0" * 20_000})
    assert code_of(media.probe_zip, big, "big.zip", SMALL) == "payload_too_large"
    assert code_of(archives.extract, big, tmp_path / "out", "big.zip", SMALL) == \
        "payload_too_large"
    assert not (tmp_path / "out" / "pad.bin").exists()
    ok = make_zip(tmp_path / "ok.zip", {f"f{i}.png": png() for i in range(3)})
    assert media.probe_zip(ok, "ok.zip", SMALL) == 3


def test_an_image_member_over_its_cap_is_refused(tmp_path):
    z = make_zip(tmp_path / "frame.zip", {"f0.png": b"\0" * 6_000})
    assert code_of(media.probe_zip, z, "frame.zip",
                   ZipLimits(10**6, 10, max_image_bytes=5_000)) == "payload_too_large"


def test_a_member_inflating_past_its_declared_size_is_cut_there(tmp_path):
    """A zip whose headers declare 100 bytes for a member that inflates to 1 MB: the read
    stops at 100 bytes (and fails the CRC) instead of inflating the rest."""
    p = make_zip(tmp_path / "liar.zip", {"f0.png": b"\0" * 2**20})
    raw = bytearray(p.read_bytes())
    local = raw.find(b"PK\x03\x04")
    central = raw.find(b"PK\x01\x02")
    struct.pack_into("<I", raw, local + 22, 100)  # local header: uncompressed size
    struct.pack_into("<I", raw, central + 24, 100)  # central directory: the same
    p.write_bytes(bytes(raw))
    with zipfile.ZipFile(p) as z:
        assert z.getinfo("f0.png").file_size == 100
        assert code_of(archives.read_image, z, "f0.png", "liar.zip", SMALL) == \
            "undecodable_media"


def test_an_empty_or_broken_frame_is_a_refusal_not_a_crash(tmp_path):
    empty = make_zip(tmp_path / "empty.zip", {"f0.png": b"", "f1.png": png()})
    assert code_of(media.probe_zip, empty, "empty.zip") == "empty_file"
    junk = make_zip(tmp_path / "junk.zip", {"f0.png": b"\x89PNG not really"})
    assert code_of(media.probe_zip, junk, "junk.zip") == "undecodable_media"
    assert code_of(media.read_frames, empty, "application/zip", 4, 64) == "empty_file"


def test_extract_stays_inside_its_folder(tmp_path):
    z = make_zip(tmp_path / "t.zip", {"../evil.txt": b"x", "cam01/f0.png": png()})
    out = archives.extract(z, tmp_path / "dest", "t.zip")
    assert out == [(tmp_path / "dest" / "cam01" / "f0.png").resolve()]
    assert not (tmp_path / "evil.txt").exists()
