"""Texture stage: bake the avatar's UV texture from the photo (the front) and from a
mirrored, shaded copy of it seen from behind (the back: a guess, `worker.texture.mirror`;
the face is not mirrored, so the back of the head takes its neighbours' colours).

Returns the state with the avatar's ``texture`` ((S, S, 3) uint8 RGB, S =
``options.texture_size``); publishes ``texture.png`` and adds ``metrics["texture"]``.
"""

from __future__ import annotations

import time
from dataclasses import replace

from worker.context import JobContext
from worker.export.preview import write_png
from worker.stages.image.state import ImageState
from worker.stages.state import need
from worker.texture.bake import Shot, bake_shots, texels_seen_share, texture_coverage
from worker.texture.mirror import BACK_SHADE, back_shot, face_disc


def run(ctx: JobContext, state: ImageState) -> ImageState:
    avatar = need(state.avatar, "fitted body")
    frames = need(state.frames, "frames")
    per = need(state.perception, "perception")
    size = state.options.texture_size
    t0 = time.perf_counter()
    img, mask, cam = frames.images[0], per.masks[0], avatar.camera
    erode = max(2, round(min(cam.width, cam.height) / 200))
    face = face_disc(per.landmarks[0], frames.size)  # not mirrored onto the back of the head
    shots = [Shot(0, img, mask, cam), back_shot(0, img, mask, cam, avatar.posed(0), hide=face)]
    bake = bake_shots(avatar, shots, size, erode, progress=lambda f: ctx.progress(0.9 * f))
    avatar = replace(avatar, texture=bake.texture)
    path = write_png(ctx.workdir / "texture.png", bake.texture)
    ctx.publish("texture.png", path, "image/png")
    front = texels_seen_share(*texture_coverage(avatar, per.masks, size=256, erode_px=erode))
    ctx.metrics["texture"] = {
        "size": size,
        "texels_seen_share": round(front, 4),
        "texels_with_colour_share": round(bake.seen_share, 4),
        "front": "the photo",
        "back": f"a guess: the photo mirrored left to right, colours x{BACK_SHADE}"
                + (", the face left out" if face is not None else ""),
        "png_bytes": path.stat().st_size,
        "wall_s": round(time.perf_counter() - t0, 3),
    }
    ctx.progress(1.0)
    return replace(state, avatar=avatar)
