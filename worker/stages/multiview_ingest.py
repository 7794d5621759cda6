"""Multi-view ingest: find the views and the calibration in the upload, decode every view,
undistort its frames and bring all views to one image size.

The upload is either several files (one video or zip of frames per camera plus one
calibration file) or one zip holding, per camera, a video or a folder of frames, and the
calibration file. A view is named by its file or folder stem and matched to a calibrated
camera by name (`worker.multiview.calibration.match_views`). Views are decoded with `doppel.media`
(the same sampling for all: they are taken as synchronised unless the synchronization
stage, opt-in, shifts them), undistorted with OpenCV into their
calibrated K and padded (right and bottom, so K does not change) to the largest view size.
The sampled frames per view are fewer than ``max_frames`` when all views' frames would
not fit in ``Settings.multiview_frames_mib`` (a warning says so).

Leaves ``ctx.data``: ``view_frames`` (list of C `doppel.media.Frames`, undistorted, padded),
``view_sources`` (C (path, media type), for `decode_at`),
``cameras`` (list of C `Camera` for those frames), ``view_names`` (C str),
``calibration`` (list of `CalibratedView` in view order), ``fit_views`` ((C,) bool) and
``frames`` (the first fit view's frames, for exporters that show one video).
"""

from __future__ import annotations

import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from api_schemas.errors import DoppelError, ErrorCode
from doppel import archives, media
from worker.context import JobContext
from worker.multiview import calibration
from worker.render.camera import Camera

CALIBRATION_EXTS = (".json", ".toml", ".yml", ".yaml", ".xml", ".txt")
MAX_SIZE_MISMATCH = 0.02  # video vs calibration image size, relative
BYTES_PER_PIXEL = 8  # a sampled frame's cost over the job: RGB frame, RGB copy, two masks


def _zip_folder(folder: Path, images: list[Path], out: Path) -> Path:
    """A stored (uncompressed) zip of a folder's frames, for `doppel.media.read_frames`."""
    with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as z:
        for p in images:
            z.write(p, p.relative_to(folder).as_posix())
    return out


def gather(inputs: list[Path], workdir: Path, calibration_name: str | None
           ) -> tuple[list[tuple[str, Path]], Path]:
    """The upload's views ((stem, path of a video or zip of frames), in upload order) and
    its calibration file. Raises `DoppelError` when there is no view or no calibration."""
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
    if len(texts) != 1:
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
    return views, texts[0]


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
    """A view's decoded frames undistorted into its calibrated K and padded to one size."""
    return replace(frames, images=[pad(calibration.undistort_image(view, im, frames.scale),
                                       width, height) for im in frames.images])


def decode_at(ctx: JobContext, view: int, indices: list[int]) -> media.Frames:
    """View `view`'s source frames `indices`, decoded and prepared as the ingest did."""
    path, mtype = ctx.data["view_sources"][view]
    cam = ctx.data["cameras"][view]
    f = media.read_frames(path, mtype, len(indices), ctx.settings.max_frame_side,
                          indices=indices)
    return prepare(f, ctx.data["calibration"][view], cam.width, cam.height)


def run(ctx: JobContext) -> None:
    opts = ctx.options
    views, cal_path = gather(ctx.inputs, ctx.workdir, getattr(opts, "calibration", None))
    cal = calibration.load(cal_path)
    order = calibration.match_views([s for s, _ in views], cal)
    cal = [cal[i] for i in order]
    ctx.progress(0.05)
    max_frames = int(getattr(opts, "max_frames", ctx.settings.max_frames))
    decoded: list[media.Frames] = []
    sources: list[tuple[Path, str]] = []
    for k, (stem, path) in enumerate(views):
        mtype = media.probe(path, path.name)
        if mtype not in media.VIDEO_OR_FRAMES:
            raise DoppelError(ErrorCode.unsupported_media, f"view {stem} is {mtype}",
                              "each view is a video or a folder / zip of frames")
        sources.append((path, mtype))
        f = media.read_frames(path, mtype, max_frames, ctx.settings.max_frame_side)
        if k == 0:
            fits = frames_within_budget(f, len(views), ctx.settings.multiview_frames_mib)
            if fits < len(f.images):
                ctx.warn(f"{len(views)} views of {len(f.images)} frames at {f.size[0]}x"
                         f"{f.size[1]} px would need more than "
                         f"{ctx.settings.multiview_frames_mib} MiB: {fits} frames are "
                         "sampled from each view instead")
                max_frames = fits
                f = media.read_frames(path, mtype, max_frames, ctx.settings.max_frame_side)
        decoded.append(f)
        ctx.progress(0.05 + 0.6 * (k + 1) / len(views))
    totals = [f.total for f in decoded]
    if len(set(totals)) != 1:
        raise DoppelError(
            ErrorCode.frame_count_mismatch,
            "the views have different frame counts: " + ", ".join(
                f"{s} {n}" for (s, _), n in zip(views, totals, strict=True)),
            "upload synchronised views cut to the same frames")
    if any(not f.images for f in decoded):
        raise DoppelError(ErrorCode.undecodable_media, "a view has no decodable frame")
    cams: list[Camera] = []
    for (stem, _), f, cv in zip(views, decoded, cal, strict=True):
        sw, sh = f.source_size
        cw, ch = cv.camera.width, cv.camera.height
        if abs(sw - cw) > MAX_SIZE_MISMATCH * cw or abs(sh - ch) > MAX_SIZE_MISMATCH * ch:
            raise DoppelError(
                ErrorCode.inconsistent_calibration,
                f"view {stem} is {sw}x{sh} px but its camera was calibrated at {cw}x{ch}",
                "upload the views at the resolution they were calibrated at")
        if (sw, sh) != (cw, ch):
            ctx.warn(f"view {stem} is {sw}x{sh} px, calibrated at {cw}x{ch}: padded/cropped "
                     "at the right and bottom")
        cams.append(cv.camera.scaled(f.scale) if f.scale != 1.0 else cv.camera)
    W, H = common_size(cams)
    cams = [Camera(c.K, c.R, c.t, W, H) for c in cams]
    frames = [prepare(f, cv, W, H) for f, cv in zip(decoded, cal, strict=True)]
    fit = np.ones(len(views), bool)
    held = getattr(opts, "held_out_view", None)
    if held is not None:
        if held >= len(views):
            raise DoppelError(ErrorCode.invalid_options,
                              f"held_out_view {held} but the upload has {len(views)} views",
                              f"use 0..{len(views) - 1}", field="options.held_out_view")
        fit[held] = False
    if fit.sum() < 2:
        raise DoppelError(ErrorCode.invalid_options, "the fit needs at least 2 views",
                          "hold out a view only when there are 3 or more",
                          field="options.held_out_view")
    ctx.data["camera_records"] = [
        c.to_dict(s) | {"view": s, "fit": bool(f), "dist_source": [float(d) for d in cv.dist],
                        "doc": "the undistorted, padded sampled frames' pinhole camera; "
                               "dist_source: the source video's OpenCV distortion"}
        for (s, _), c, cv, f in zip(views, cams, cal, fit, strict=True)]
    ctx.data.update(view_frames=frames, view_sources=sources, cameras=cams,
                    view_names=[s for s, _ in views],
                    calibration=cal, fit_views=fit, frames=frames[int(np.flatnonzero(fit)[0])])
    ctx.metrics["input"] = {
        "views": [s for s, _ in views],
        "cameras": [c.name for c in cal],
        "calibration_file": cal_path.name,
        "frames_total": totals[0],
        "frames_sampled": len(frames[0].images),
        "source_fps": frames[0].source_fps,
        "sampled_fps": frames[0].fps,
        "source_sizes": [list(f.source_size) for f in decoded],
        "frame_size": [W, H],
        "held_out_view": held,
    }
