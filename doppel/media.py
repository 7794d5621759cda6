"""Telling what an uploaded file really is, by its bytes and by decoding it.

Used by the API at upload time (so bad media is refused before it is queued) and by the
worker's ingest stage (which decodes the frames).
"""

from __future__ import annotations

import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from api_schemas.errors import DoppelError, ErrorCode
from doppel import archives
from doppel.archives import ZipLimits

VIDEO_TYPES = {"video/mp4", "video/quicktime", "video/webm", "video/x-msvideo", "image/gif"}
IMAGE_TYPES = {"image/png", "image/jpeg"}
PHOTO_TYPES = IMAGE_TYPES | {"image/webp"}  # what an image job accepts
ARCHIVE_TYPES = {"application/zip"}
TEXT_TYPES = {"application/json", "text/plain", "application/yaml"}
IMAGE_EXTS = (".png", ".jpg", ".jpeg")
VIDEO_EXTS = (".mp4", ".mov", ".webm", ".avi", ".gif")


def sniff(path: Path) -> str:
    """The media type from the file's first bytes (never its name).

    Returns "application/octet-stream" when nothing matches.
    """
    with open(path, "rb") as f:
        head = f.read(64)
    if len(head) >= 12 and head[4:8] == b"ftyp":
        brand = head[8:12]
        return "video/quicktime" if brand == b"qt  " else "video/mp4"
    if head[4:8] in (b"moov", b"mdat", b"wide", b"free"):
        return "video/quicktime"
    if head.startswith(b"\x1a\x45\xdf\xa3"):
        return "video/webm"
    if head.startswith(b"RIFF") and head[8:12] == b"AVI ":
        return "video/x-msvideo"
    if head.startswith(b"RIFF") and head[8:12] == b"WEBP":
        return "image/webp"
    if head.startswith((b"GIF87a", b"GIF89a")):
        return "image/gif"
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        return "image/png"
    if head.startswith(b"\xff\xd8\xff"):
        return "image/jpeg"
    if head.startswith(b"PK\x03\x04"):
        return "application/zip"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return "application/octet-stream"
    stripped = text.lstrip()
    if stripped.startswith(("{", "[")):
        return "application/json"
    if stripped.startswith(("%YAML", "---")) or ":" in text:
        return "application/yaml"
    return "text/plain"


@dataclass(frozen=True)
class VideoInfo:
    """frames: decodable frames (counted, not the header's claim); fps: frames a second;
    width, height: pixels; duration_s: frames / fps."""

    frames: int
    fps: float
    width: int
    height: int

    @property
    def duration_s(self) -> float:
        return self.frames / self.fps if self.fps > 0 else 0.0


_PROBED: dict[tuple[str, int, int], VideoInfo] = {}  # a process's probes, by file state
_PROBED_KEEP = 64


def probe_video(path: Path, name: str = "") -> VideoInfo:
    """Open the video and decode every frame's packet; raise `DoppelError` when it is not
    a decodable video. Frame counts come from decoding, so a truncated file shows as short
    or undecodable rather than trusting its header.

    The answer is kept per file (path, size, modification time) for the process: every
    `read_frames` needs it, and decoding a whole video again to count its frames doubled
    the cost of each read (the ingest probes, then reads; synchronisation reads each view
    several times)."""
    label = name or Path(path).name
    st = Path(path).stat()
    if st.st_size == 0:
        raise DoppelError(ErrorCode.empty_file, f"{label} is empty", "upload the file again")
    key = (str(Path(path).resolve()), st.st_size, st.st_mtime_ns)
    if key not in _PROBED:
        if len(_PROBED) >= _PROBED_KEEP:
            _PROBED.pop(next(iter(_PROBED)))
        _PROBED[key] = _decode_count(path, label)
    return _PROBED[key]


def _decode_count(path: Path, label: str) -> VideoInfo:
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise DoppelError(
                ErrorCode.undecodable_media,
                f"{label} could not be opened as a video",
                "the file may be truncated or damaged; export it again (MP4/H.264 works best)",
            )
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        ok, frame = cap.read()
        if not ok or frame is None:
            raise DoppelError(
                ErrorCode.undecodable_media,
                f"{label} has no decodable frame",
                "the file may be truncated or damaged; export it again",
            )
        h, w = frame.shape[:2]
        n = 1
        while cap.grab():
            n += 1
    finally:
        cap.release()
    if not (0 < fps < 1000):
        fps = 30.0
    return VideoInfo(frames=n, fps=fps, width=w, height=h)


def probe_image(path: Path, name: str = "") -> tuple[int, int]:
    """(width, height) of a decodable PNG/JPEG/WebP, else `DoppelError`."""
    label = name or Path(path).name
    if Path(path).stat().st_size == 0:
        raise DoppelError(ErrorCode.empty_file, f"{label} is empty", "upload the file again")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DoppelError(ErrorCode.undecodable_media, f"{label} is not a decodable image",
                          "the file may be truncated; export it again as PNG or JPEG")
    return img.shape[1], img.shape[0]


def zip_images(path: Path, limits: ZipLimits | None = None) -> list[str]:
    """Names of the image members of a zip, in natural order. The zip is checked against
    `limits` (`doppel.archives`) first."""
    with archives.open_checked(path, limits=limits) as z:
        return _image_names(z)


def _image_names(z: zipfile.ZipFile) -> list[str]:
    import re

    def natural(s: str) -> list:
        return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]

    names = [n for n in z.namelist()
             if n.lower().endswith(IMAGE_EXTS) and not n.startswith("__MACOSX")]
    return sorted(names, key=natural)


def decode_image(data: bytes, label: str) -> np.ndarray:
    """(H, W, 3) uint8 BGR from PNG/JPEG bytes; `DoppelError` undecodable_media otherwise."""
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    except cv2.error:
        img = None
    if img is None:
        raise DoppelError(ErrorCode.undecodable_media, f"{label} is not an image",
                          "every frame must be a PNG or JPEG")
    return img


def probe_zip(path: Path, name: str = "", limits: ZipLimits | None = None) -> int:
    """How many frames a zip of images holds (or videos, for a multi-view capture);
    `DoppelError` when it holds none, is bad, or passes `limits`."""
    label = name or Path(path).name
    with archives.open_checked(path, label, limits) as z:
        names = _image_names(z)
        if not names:  # a multi-view capture: one video per camera
            videos = [n for n in z.namelist() if n.lower().endswith(VIDEO_EXTS)]
            if videos:
                return len(videos)
            raise DoppelError(ErrorCode.unsupported_media, f"{label} holds no PNG or JPEG frames",
                              "zip the frames as frame_0001.png, frame_0002.png, ...")
        decode_image(archives.read_image(z, names[0], label, limits), f"{label}: {names[0]}")
    return len(names)


def probe(path: Path, name: str = "") -> str:
    """Sniff and decode the upload; returns its media type or raises `DoppelError`
    (empty_file, unsupported_media, undecodable_media)."""
    label = name or Path(path).name
    if Path(path).stat().st_size == 0:
        raise DoppelError(ErrorCode.empty_file, f"{label} is empty", "upload the file again")
    media_type = sniff(path)
    if media_type in VIDEO_TYPES:
        probe_video(path, label)
    elif media_type in PHOTO_TYPES:
        probe_image(path, label)
    elif media_type in ARCHIVE_TYPES:
        probe_zip(path, label)
    elif media_type in TEXT_TYPES:
        pass  # calibration files: checked by the kind's own parser
    else:
        raise DoppelError(
            ErrorCode.unsupported_media,
            f"{label} is not a video, image, zip of frames or calibration file",
            "upload MP4, MOV, WebM, AVI, animated GIF, PNG/JPEG, or a zip of frames",
        )
    return media_type


# What each kind of job accepts, by sniffed media type.
VIDEO_OR_FRAMES = VIDEO_TYPES | ARCHIVE_TYPES
ACCEPTED_MEDIA: dict[str, frozenset[str]] = {
    "monocular": frozenset(VIDEO_OR_FRAMES),
    "multi_person": frozenset(VIDEO_OR_FRAMES),
    "parts": frozenset(VIDEO_OR_FRAMES | PHOTO_TYPES),  # hands may be photos
    "multiview": frozenset(VIDEO_OR_FRAMES | IMAGE_TYPES | TEXT_TYPES),
    "image": frozenset(PHOTO_TYPES),
}


# Kinds that also take a set of photos taken around the person (two or more image files,
# or a zip of images without an `fps` option) as its frames.
STILLS_KINDS = frozenset({"monocular"})


def accepted_media(kind: str, files: int) -> frozenset[str]:
    """The media types a `kind` job of `files` uploaded files takes: `ACCEPTED_MEDIA`, and
    photos too for a kind in `STILLS_KINDS` with several files (one photo alone is an
    image job)."""
    out = ACCEPTED_MEDIA[kind]
    return out | PHOTO_TYPES if kind in STILLS_KINDS and files > 1 else out


@dataclass
class Frames:
    """Frames sampled from a video or a zip of images.

    images: list of (H, W, 3) uint8 RGB, scaled so the longer side is <= the asked maximum.
    indices: (N,) int, each frame's index in the source.
    fps: the source's frames per second (of the sampled sequence: fps / step).
    source_size: (width, height) of the source in pixels; scale: image px per source px.
    total: frames in the source.
    stills: the frames are photos taken around the person, not a sequence in time: no
        frame rate (fps 1 by convention), no motion between them.
    """

    images: list[np.ndarray]
    indices: np.ndarray
    fps: float
    source_fps: float
    source_size: tuple[int, int]
    scale: float
    total: int
    stills: bool = False

    @property
    def size(self) -> tuple[int, int]:
        h, w = self.images[0].shape[:2]
        return w, h

    @property
    def times_s(self) -> np.ndarray:
        return self.indices / self.source_fps


def _fit(img: np.ndarray, max_side: int) -> tuple[np.ndarray, float]:
    h, w = img.shape[:2]
    s = min(1.0, max_side / max(h, w))
    if s < 1.0:
        img = cv2.resize(img, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA)
    return img, s


def read_frames(path: Path, media_type: str, max_frames: int, max_side: int,
                fps_hint: float = 30.0, indices: Sequence[int] | None = None) -> Frames:
    """Decode the frames of a video (or zip of images), keeping at most `max_frames`
    evenly spaced ones, or exactly the source frames `indices` (ascending; those past
    the end are left out) when given. Frames are decoded in order (no seeking), so any
    container OpenCV reads works, and a truncated tail just ends the sequence.
    ``Frames.fps`` is the sampled rate: the source rate over the mean sampling step."""
    if media_type in ARCHIVE_TYPES:
        names = zip_images(path)
        total = len(names)
        step = max(1, -(-total // max_frames))
        keep = list(range(0, total, step))[:max_frames] if indices is None else \
            [int(i) for i in indices if 0 <= i < total]
        imgs, scale, size = [], 1.0, (0, 0)
        with archives.open_checked(path) as z:
            for i in keep:
                bgr = decode_image(archives.read_image(z, names[i]), names[i])
                size = (bgr.shape[1], bgr.shape[0])
                img, scale = _fit(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), max_side)
                imgs.append(img)
        return Frames(imgs, np.array(keep), fps_hint / _step(keep, step), fps_hint, size,
                      scale, total)

    info = probe_video(path)
    step = max(1, -(-info.frames // max_frames))
    wanted = None if indices is None else {int(i) for i in indices}
    last = max(wanted, default=-1) if wanted is not None else -1
    cap = cv2.VideoCapture(str(path))
    imgs, idx, scale = [], [], 1.0
    i = 0
    try:
        while (len(imgs) < max_frames) if wanted is None else (i <= last):
            if (i % step == 0) if wanted is None else (i in wanted):
                ok, bgr = cap.read()
                if not ok:
                    break
                img, scale = _fit(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), max_side)
                imgs.append(img)
                idx.append(i)
            elif not cap.grab():
                break
            i += 1
    finally:
        cap.release()
    return Frames(imgs, np.array(idx), info.fps / _step(idx, step), info.fps,
                  (info.width, info.height), scale, info.frames)


def read_photo(path: Path, max_side: int) -> Frames:
    """One photo (PNG, JPEG or WebP) as a one-frame `Frames` (RGB, scaled so its longer
    side is at most `max_side`; the EXIF orientation is applied)."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DoppelError(ErrorCode.undecodable_media, f"{Path(path).name} is not an image",
                          "export it again as PNG, JPEG or WebP")
    img, scale = _fit(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), max_side)
    return Frames([img], np.array([0]), 1.0, 1.0, (bgr.shape[1], bgr.shape[0]), scale, 1)


def read_stills(paths: Sequence[Path], max_frames: int, max_side: int) -> Frames:
    """Photos (PNG, JPEG or WebP files, in the given order) as `Frames` with ``stills``
    set: at most `max_frames` evenly spaced ones, each scaled as `read_frames` does and all
    to the first one's size. Raises `DoppelError` for an undecodable photo or photos of
    different shapes (aspect ratios more than 2 % apart)."""
    total = len(paths)
    step = max(1, -(-total // max_frames))
    keep = list(range(0, total, step))[:max_frames]
    imgs, scale, size = [], 1.0, (0, 0)
    for i in keep:
        bgr = cv2.imread(str(paths[i]), cv2.IMREAD_COLOR)
        if bgr is None:
            raise DoppelError(ErrorCode.undecodable_media, f"{Path(paths[i]).name} is not "
                              "an image", "export it again as PNG, JPEG or WebP")
        img, s = _fit(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), max_side)
        if imgs:
            h, w = imgs[0].shape[:2]
            if abs(img.shape[1] / img.shape[0] - w / h) > 0.02 * w / h:
                raise DoppelError(ErrorCode.invalid_request,
                                  f"the photos differ in shape ({Path(paths[i]).name} is "
                                  f"{bgr.shape[1]}x{bgr.shape[0]} px, the first "
                                  f"{size[0]}x{size[1]})",
                                  "take every photo with the same camera, same orientation")
            img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA) \
                if img.shape[:2] != (h, w) else img
        else:
            scale, size = s, (bgr.shape[1], bgr.shape[0])
        imgs.append(img)
    return Frames(imgs, np.array(keep), 1.0, 1.0, size, scale, total, stills=True)


def _step(indices: Sequence[int], step: int) -> float:
    """The mean gap between sampled indices (`step` when fewer than two)."""
    return float(np.diff(indices).mean()) if len(indices) > 1 else float(step)


def sharpness(img: np.ndarray) -> float:
    """Variance of the Laplacian of the grey image at 512 px: low means blurred."""
    g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    g, _ = _fit(g, 512)
    return float(cv2.Laplacian(g, cv2.CV_64F).var())
