"""Multi-view ingest stage: the views and the calibration of the upload, decoded,
undistorted and brought to one image size (`worker.multiview.views`); refuses views that
do not match their cameras and a held-out view that leaves fewer than two to fit.

Returns the state with ``views`` (`Views`). Adds ``metrics["input"]``: the calibration's
format and unit (and what was converted), and ``codec_padding_px``, the views a codec cut
at the right / bottom (1080 of 1088), padded back exactly.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from api_schemas.errors import DoppelError, ErrorCode
from doppel import media
from worker.context import JobContext
from worker.multiview import calibration, calibration_formats
from worker.multiview.views import (
    MAX_SIZE_MISMATCH,
    codec_crop,
    common_size,
    frames_within_budget,
    gather,
    prepare,
)
from worker.render.camera import Camera
from worker.stages.multiview.state import MultiviewState, Views


def run(ctx: JobContext, state: MultiviewState) -> MultiviewState:
    opts = state.options
    views, cal_paths = gather(ctx.inputs, ctx.workdir, opts.calibration)
    calib = calibration_formats.load(cal_paths)
    order = calibration.match_views([s for s, _ in views], calib.views, calib.subset_ok)
    cal = [calib.views[i] for i in order]
    if len(cal) < len(calib.views):
        ctx.warn(f"the calibration lists {len(calib.views)} cameras; the {len(cal)} with a "
                 "view are used")
    ctx.progress(0.05)
    max_frames = opts.max_frames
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
    padded: dict[str, list[int]] = {}
    for k, ((stem, _), f, cv) in enumerate(zip(views, decoded, cal, strict=True)):
        sw, sh = f.source_size
        if not cv.sized:  # the file gave no image size: the video's own
            cv = cal[k] = replace(cv, camera=Camera(cv.camera.K, cv.camera.R, cv.camera.t, sw,
                                                    sh), sized=True)
        cw, ch = cv.camera.width, cv.camera.height
        if abs(sw - cw) > MAX_SIZE_MISMATCH * cw or abs(sh - ch) > MAX_SIZE_MISMATCH * ch:
            raise DoppelError(
                ErrorCode.inconsistent_calibration,
                f"view {stem} is {sw}x{sh} px but its camera was calibrated at {cw}x{ch}",
                "upload the views at the resolution they were calibrated at")
        if (sw, sh) != (cw, ch) and codec_crop((sw, sh), (cw, ch)):
            padded[stem] = [cw - sw, ch - sh]
        elif (sw, sh) != (cw, ch):
            ctx.warn(f"view {stem} is {sw}x{sh} px, calibrated at {cw}x{ch}: padded/cropped "
                     "at the right and bottom")
        cam = cv.camera.scaled(f.scale) if f.scale != 1.0 else cv.camera
        cams.append(calibration.turn_camera(cam, cv.turns))
    W, H = common_size(cams)
    cams = [Camera(c.K, c.R, c.t, W, H) for c in cams]
    frames = [prepare(f, cv, W, H) for f, cv in zip(decoded, cal, strict=True)]
    fit = np.ones(len(views), bool)
    held = opts.held_out_view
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
    records = [
        c.to_dict(s) | {"view": s, "fit": bool(f), "dist_source": [float(d) for d in cv.dist],
                        "doc": "the undistorted, padded sampled frames' pinhole camera; "
                               "dist_source: the source video's OpenCV distortion"}
        for (s, _), c, cv, f in zip(views, cams, cal, fit, strict=True)]
    ctx.metrics["input"] = {
        "views": [s for s, _ in views],
        "cameras": [c.name for c in cal],
        "calibration_file": " + ".join(p.name for p in cal_paths),
        "calibration": calib.record(),
        "frames_total": totals[0],
        "frames_sampled": len(frames[0].images),
        "source_fps": frames[0].source_fps,
        "sampled_fps": frames[0].fps,
        "source_sizes": [list(f.source_size) for f in decoded],
        "frame_size": [W, H],
        "codec_padding_px": padded,
        "held_out_view": held,
    }
    return replace(state, views=Views(names=[s for s, _ in views], frames=frames,
                                      sources=sources, calibration=cal, cameras=cams, fit=fit,
                                      records=records))
