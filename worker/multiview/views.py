"""The views of a multi-view upload: find the views and the calibration in the upload,
decode every view, undistort its frames and bring all views to one image size.

The upload is either several files (one video or zip of frames per camera plus one
calibration file) or one zip holding, per camera, a video or a folder of frames, and the
calibration file. A view is named by its file or folder stem and matched to a calibrated
camera by name (`worker.multiview.calibration.match_views`). Views are decoded with `doppel.media`
(the same sampling for all: they are taken as synchronised unless the synchronization
stage, opt-in, shifts them), undistorted with OpenCV into their
calibrated K, turned upright where the calibration says so (caliscope's rotation_count) and
padded (right and bottom, so K does not change) to the largest view size.
The sampled frames per view are fewer than ``max_frames`` when all views' frames would
not fit in ``Settings.multiview_frames_mib`` (a warning says so).
"""

from __future__ import annotations

import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from api_schemas.errors import DoppelError, ErrorCode
from doppel import archives, media
from worker.multiview import calibration, calibration_formats
from worker.render.camera import Camera

CALIBRATION_EXTS = (".json", ".toml", ".yml", ".yaml", ".xml", ".txt")

MAX_SIZE_MISMATCH = 0.02  # video vs calibration image size, relative

# H.264 / H.265 code frames in 16-px macroblocks and crop the shown frame at the right and
# bottom (1080 of 1088): a video this much smaller than calibrated is the calibrated frame
# so cropped, and padding at the right and bottom restores it exactly (measured on the
# Pose2Sim capture: its 1080-wide cam02 matches the 1088-wide recording of the same camera
# pixel for pixel from the left, x offset 0.6 px over 1241 SIFT matches)
CODEC_BLOCK = 16


def codec_crop(source: tuple[int, int], calibrated: tuple[int, int]) -> bool:
    """Whether a (w, h) video is the calibrated (w, h) frame cut at the right / bottom by
    the codec (each side smaller by less than one macroblock, not larger)."""
    return all(0 <= c - s < CODEC_BLOCK for s, c in zip(source, calibrated, strict=True))

BYTES_PER_PIXEL = 8  # a sampled frame's cost over the job: RGB frame, RGB copy, two masks


def _zip_folder(folder: Path, images: list[Path], out: Path) -> Path:
    """A stored (uncompressed) zip of a folder's frames, for `doppel.media.read_frames`."""
    with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as z:
        for p in images:
            z.write(p, p.relative_to(folder).as_posix())
    return out


def gather(inputs: list[Path], workdir: Path, calibration_name: str | None
           ) -> tuple[list[tuple[str, Path]], list[Path]]:
    """The upload's views ((stem, path of a video or zip of frames), in upload order) and
    its calibration: one file, or EasyMocap's intri.yml + extri.yml. Raises `DoppelError`
    when there is no view or no calibration."""
    files: list[Path] = []
    for p in inputs:
        kind = media.sniff(p)
        if kind in media.ARCHIVE_TYPES and not media.zip_images(p):
            files.extend(_extract(p, workdir / "upload"))  # a zip of view files
        elif kind in media.ARCHIVE_TYPES and _has_folders(p):
            files.extend(_extract(p, workdir / "upload"))  # a zip of frame folders
        else:
            files.append(p)
    views: list[tuple[str, Path]] = []
    texts: list[Path] = []
    for f in files:
        if f.is_dir():
            imgs = sorted(q for q in f.rglob("*") if q.suffix.lower() in media.IMAGE_EXTS)
            if imgs:
                views.append((f.name, _zip_folder(f, imgs, workdir / f"view_{f.name}.zip")))
            continue
        kind = media.sniff(f)
        if kind in media.TEXT_TYPES:
            texts.append(f)
        elif kind in media.VIDEO_OR_FRAMES:
            views.append((_stem(f), f))
    if calibration_name:
        named = [t for t in texts if t.name == calibration_name or _stem(t) == calibration_name]
        if not named:
            raise DoppelError(ErrorCode.calibration_mismatch,
                              f"no calibration file {calibration_name!r} in the upload",
                              "upload it with the views, or leave options.calibration out")
        texts = named
    if calibration_formats.is_intri_extri_pair(texts):
        texts = sorted(texts)
    elif len(texts) != 1:
        raise DoppelError(
            ErrorCode.calibration_mismatch,
            "the upload has no calibration file" if not texts else
            f"the upload has {len(texts)} text files ({', '.join(t.name for t in texts)}); "
            "which is the calibration?",
            "add one calibration file (JSON, TOML, YAML or .qca.txt), or name it in "
            "options.calibration")
    if len(views) < 2:
        raise DoppelError(ErrorCode.calibration_mismatch,
                          f"a multi-view job needs at least 2 views, the upload has {len(views)}",
                          "upload one video or frame folder per camera")
    return views, texts


def _stem(p: Path) -> str:
    name = p.name
    for ext in (".qca.txt", *CALIBRATION_EXTS, ".mp4", ".mov", ".webm", ".avi", ".gif",
                ".zip"):
        if name.lower().endswith(ext):
            return name[: -len(ext)]
    return p.stem


def _has_folders(p: Path) -> bool:
    with zipfile.ZipFile(p) as z:
        names = z.namelist()
    return any(n.lower().endswith(CALIBRATION_EXTS) for n in names) or \
        len({Path(n).parent.as_posix() for n in media.zip_images(p)}) > 1


def _extract(p: Path, dest: Path) -> list[Path]:
    """Unpack a zip safely (`doppel.archives.extract`). Returns, sorted, every folder that holds
    frames itself (a view of frames) and every other file (videos, calibration)."""
    archives.extract(p, dest)  # within the zip limits, nothing outside dest
    files = sorted(q for q in dest.rglob("*") if q.is_file())
    folders = sorted({q.parent for q in files if q.suffix.lower() in media.IMAGE_EXTS})
    rest = [q for q in files if q.parent not in folders and not q.name.startswith(".")]
    return folders + rest


def frames_within_budget(frames: media.Frames, views: int, budget_mib: int) -> int:
    """How many sampled frames per view (at least 1, at most as many as decoded) keep
    `views` views of frames this size under `budget_mib` MiB."""
    w, h = frames.size
    per_frame = views * w * h * BYTES_PER_PIXEL
    return int(max(1, min(len(frames.images), budget_mib * 2**20 // per_frame)))


def common_size(cams: list[Camera]) -> tuple[int, int]:
    return max(c.width for c in cams), max(c.height for c in cams)


def pad(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """image (h, w, ...) padded with zeros (or cropped) at the right and bottom to (height,
    width, ...)."""
    out = np.zeros((height, width, *image.shape[2:]), image.dtype)
    h, w = min(height, image.shape[0]), min(width, image.shape[1])
    out[:h, :w] = image[:h, :w]
    return out


def prepare(frames: media.Frames, view: calibration.CalibratedView, width: int, height: int
            ) -> media.Frames:
    """A view's decoded frames undistorted into its calibrated K, turned by its `turns`
    (caliscope's rotation_count) and padded to one size."""
    return replace(frames, images=[pad(calibration.turn_image(
        calibration.undistort_image(view, im, frames.scale), view.turns), width, height)
        for im in frames.images])


def decode_at(source: tuple[Path, str], view: calibration.CalibratedView, camera: Camera,
              indices: list[int], max_side: int) -> media.Frames:
    """A view's source frames `indices`, decoded and prepared as the ingest did: source:
    (path, media type); camera: the view's prepared camera (its size is the padded one);
    max_side: the longest frame side the ingest decoded at (px)."""
    path, mtype = source
    f = media.read_frames(path, mtype, len(indices), max_side, indices=indices)
    return prepare(f, view, camera.width, camera.height)
