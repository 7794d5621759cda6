"""Ingest: probe the photo, decode it, refuse one too small to fit a body to.

Returns the state with ``frames`` (the photo as a one-frame `doppel.media.Frames`).
"""

from __future__ import annotations

from dataclasses import replace

from api_schemas.errors import DoppelError, ErrorCode
from doppel import media
from worker.context import JobContext
from worker.stages.image.state import ImageState


def run(ctx: JobContext, state: ImageState) -> ImageState:
    if len(ctx.inputs) != 1:
        raise DoppelError(ErrorCode.invalid_request,
                          f"an image job takes one photo, got {len(ctx.inputs)} files",
                          "upload a single PNG, JPEG or WebP photo")
    path = ctx.inputs[0]
    media_type = media.probe(path)
    if media_type not in media.PHOTO_TYPES:
        raise DoppelError(ErrorCode.unsupported_media, f"{path.name} is {media_type}, not a photo",
                          "upload a PNG, JPEG or WebP photo")
    frames = media.read_photo(path, ctx.settings.max_frame_side)
    w, h = frames.source_size
    if min(w, h) < ctx.settings.min_image_side:
        raise DoppelError(
            ErrorCode.image_too_small,
            f"the photo is {w}x{h} px; its shorter side must be at least "
            f"{ctx.settings.min_image_side} px",
            "upload the photo at a higher resolution",
        )
    sharp = media.sharpness(frames.images[0])
    if sharp < ctx.settings.blur_threshold:
        ctx.warn(f"the photo is blurred (sharpness {sharp:.1f}, want "
                 f"{ctx.settings.blur_threshold:.0f}); the fit may be loose")
    ctx.metrics["input"] = {"media_type": media_type, "source_size": [w, h],
                            "frame_size": list(frames.size), "sharpness": sharp}
    ctx.progress(1.0)
    return replace(state, frames=frames)
