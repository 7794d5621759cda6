"""Ingest: probe the upload, decode and sample its frames, refuse what cannot work. The
same stage for every kind of one video (monocular, multi_person): any state with
``options.max_frames`` and ``frames``.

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
    if len(ctx.inputs) != 1:
        raise DoppelError(
            ErrorCode.invalid_request,
            f"a {state.options.kind} job takes one video, got {len(ctx.inputs)} files",
            "upload a single video (or one zip of frames)",
        )
    frames, ctx.metrics["input"] = read_video(ctx, ctx.inputs[0], state.options.max_frames)
    return replace(state, frames=frames)


def read_video(ctx: JobContext, path: Path, max_frames: int) -> tuple[media.Frames, dict]:
    """Probe, decode and sample one video (`max_frames` frames) and refuse what cannot work
    (not a video, undecodable, too short, too blurred); returns (the frames, the
    ``metrics["input"]`` section). Also the parts job's reader of each of its videos."""
    media_type = media.probe(path)
    if media_type not in media.VIDEO_OR_FRAMES:
        raise DoppelError(ErrorCode.unsupported_media, f"{path.name} is {media_type}, not a video",
                          "upload MP4, MOV, WebM, AVI, animated GIF or a zip of frames")
    ctx.progress(0.1)
    frames = media.read_frames(path, media_type, max_frames,
                               ctx.settings.max_frame_side)
    if not frames.images:
        raise DoppelError(ErrorCode.undecodable_media, f"{path.name} has no decodable frame")
    duration = frames.total / frames.source_fps
    if duration < ctx.settings.min_video_s:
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
    return frames, {
        "media_type": media_type,
        "frames_total": frames.total,
        "frames_sampled": len(frames.images),
        "source_fps": frames.source_fps,
        "sampled_fps": frames.fps,
        "duration_s": duration,
        "source_size": list(frames.source_size),
        "frame_size": list(frames.size),
        "median_sharpness": float(np.median(sharp)),
        "blurred_frames": blurred,
    }
