"""Ingest: probe the upload, decode and sample its frames, refuse what cannot work. The
same stage for every kind of one video (monocular, multi_person): any state with
``options.max_frames`` and ``frames``.

A monocular job also takes photos around the person: several image files, or a zip of
images without the ``fps`` option (with it, the zip is a video at that rate). Those are
judged by their count (``min_stills``), not a duration, and marked ``Frames.stills``.

Returns the state with ``frames`` (`doppel.media.Frames`).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np

from api_schemas.errors import DoppelError, ErrorCode
from doppel import media
from worker.context import JobContext


class OneVideo(Protocol):
    """A state this stage can fill: its options sample ``max_frames``."""

    options: Any
    frames: media.Frames | None


S = TypeVar("S", bound=OneVideo)


def run(ctx: JobContext, state: S) -> S:
    types = [media.probe(p) for p in ctx.inputs]
    takes_stills = state.options.kind in media.STILLS_KINDS
    fps = getattr(state.options, "fps", None)
    if takes_stills and len(ctx.inputs) > 1 and all(t in media.PHOTO_TYPES for t in types):
        ctx.progress(0.1)
        frames = media.read_stills(ctx.inputs, state.options.max_frames,
                                   ctx.settings.max_frame_side)
        info = check_frames(ctx, frames, "photos", f"{len(ctx.inputs)} photos")
    else:
        if len(ctx.inputs) != 1:
            raise DoppelError(
                ErrorCode.invalid_request,
                f"a {state.options.kind} job takes one video, got {len(ctx.inputs)} files",
                "upload a single video (or one zip of frames)"
                + (", or 6 or more photos around the person" if takes_stills else ""),
            )
        frames, info = read_video(ctx, ctx.inputs[0], state.options.max_frames, fps=fps,
                                  zip_is_stills=takes_stills)
    ctx.metrics["input"] = info
    return replace(state, frames=frames)


def read_video(ctx: JobContext, path: Path, max_frames: int, fps: float | None = None,
               zip_is_stills: bool = False) -> tuple[media.Frames, dict]:
    """Probe, decode and sample one video (`max_frames` frames) and refuse what cannot work
    (not a video, undecodable, too short, too blurred); returns (the frames, the
    ``metrics["input"]`` section). fps: the frame rate of a zip of frames (else 30); a zip
    without it is photos around the person when `zip_is_stills`. Also the parts job's
    reader of each of its videos."""
    media_type = media.probe(path)
    if media_type not in media.VIDEO_OR_FRAMES:
        raise DoppelError(ErrorCode.unsupported_media, f"{path.name} is {media_type}, not a video",
                          "upload MP4, MOV, WebM, AVI, animated GIF or a zip of frames")
    ctx.progress(0.1)
    frames = media.read_frames(path, media_type, max_frames, ctx.settings.max_frame_side,
                               fps_hint=fps or 30.0)
    if media_type in media.ARCHIVE_TYPES and fps is None and zip_is_stills:
        frames = replace(frames, stills=True, fps=1.0, source_fps=1.0)
    return frames, check_frames(ctx, frames, media_type, path.name)


def check_frames(ctx: JobContext, frames: media.Frames, media_type: str, label: str) -> dict:
    """Refuse frames that cannot work (none decoded, too few photos, too short, too
    blurred), warn of blurred ones; returns the ``metrics["input"]`` section. label: what
    the upload is called in the messages (a file name, "8 photos")."""
    if not frames.images:
        raise DoppelError(ErrorCode.undecodable_media, f"{label} has no decodable frame")
    duration = frames.total / frames.source_fps
    if frames.stills:
        if len(frames.images) < ctx.settings.min_stills:
            raise DoppelError(
                ErrorCode.too_few_stills,
                f"{label} holds {len(frames.images)} photos; photos around a person need at "
                f"least {ctx.settings.min_stills}",
                "take a photo every 45 degrees or so around the person (8 in all), or give "
                'the frame rate ("fps") if the frames are a video')
    elif duration < ctx.settings.min_video_s:
        raise DoppelError(
            ErrorCode.video_too_short,
            f"the video lasts {duration:.2f} s ({frames.total} frames at "
            f"{frames.source_fps:.1f} fps); at least {ctx.settings.min_video_s:.1f} s is needed",
            "record a few seconds of the person turning or moving",
        )
    ctx.progress(0.8)
    sharp = np.array([media.sharpness(im) for im in frames.images])
    if float(np.median(sharp)) < ctx.settings.blur_threshold:
        raise DoppelError(
            ErrorCode.too_blurry,
            f"the frames are too blurred to fit a body (sharpness {np.median(sharp):.1f}, "
            f"need {ctx.settings.blur_threshold:.0f})",
            "hold the camera still, use more light or a faster shutter",
        )
    blurred = int((sharp < ctx.settings.blur_threshold).sum())
    if blurred:
        ctx.warn(f"{blurred} of {len(sharp)} frames are blurred")
    return {
        "media_type": media_type,
        "frames_total": frames.total,
        "frames_sampled": len(frames.images),
        "source_fps": frames.source_fps,
        "sampled_fps": frames.fps,
        "duration_s": None if frames.stills else duration,
        "stills": frames.stills,
        "source_size": list(frames.source_size),
        "frame_size": list(frames.size),
        "median_sharpness": float(np.median(sharp)),
        "blurred_frames": blurred,
    }
