"""Texture stage: the body video's bake (as the monocular job's texture stage), the head
video's bake of the face (`worker.texture.bake` on the avatar moved through the head video,
the face-oval masks as its silhouettes) and the two blended (`worker.fusion.texture`); a
head alone keeps its own bake. Each hand's texture patch (`worker.texture.hand`) is blended
in the same way over its wrist seam.

Returns the state with the avatar's ``texture``; publishes ``texture.png`` (and
``face_texture.png``, the head video's bake before blending); adds ``metrics["texture"]``
with the face's pixels in each video and its texels in the atlas: the texture gives the
face more texels than the body video saw pixels of it.
"""

from __future__ import annotations

import time
from dataclasses import replace

import cv2
import numpy as np

from worker.body.avatar import Avatar
from worker.context import JobContext
from worker.export.preview import write_png
from worker.fusion.texture import Layer, blend, texel_coverage
from worker.render.raster import rasterize
from worker.stages.monocular.texture import MAX_VIEWS
from worker.stages.parts.state import PartsState
from worker.stages.state import need
from worker.texture.bake import bake_texture
from worker.texture.hand import bake_hand_texture

MASK_GROW_PX = 0.04  # the face-oval masks grown by this share of the face's height


def face_pixels(avatar: Avatar, face_faces: np.ndarray, frames: int = 3) -> float:
    """Median over a few spread frames of the pixels the face's triangles cover (visible,
    depth-tested) in the avatar's own camera. face_faces: (F,) bool."""
    ts = np.unique(np.linspace(0, avatar.num_frames - 1, frames).round().astype(int))
    counts = []
    for t in ts:
        frags = rasterize(avatar.posed(int(t)), avatar.faces, avatar.camera)
        fid = frags.face_id[frags.mask]
        counts.append(int(face_faces[fid].sum()))
    return float(np.median(counts))


def _face_masks(state: PartsState) -> np.ndarray:
    face = need(state.face, "face landmarks")
    masks = face.masks()
    grow = max(1, int(MASK_GROW_PX * np.nanmedian(face.face_height_px())))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1, 2 * grow + 1))
    return np.stack([cv2.dilate(m, kernel) for m in masks])


def run(ctx: JobContext, state: PartsState) -> PartsState:
    avatar = need(state.avatar, "fused avatar")
    size = state.options.texture_size
    t0 = time.perf_counter()
    info: dict = {"size": size}
    body_bake = head_bake = None
    has_head = state.head is not None
    if state.body is not None:
        frames = need(state.body.frames, "body frames")
        per = need(state.body.perception, "body perception")
        body_bake = bake_texture(avatar, frames.images, per.masks, size=size,
                                 max_views=MAX_VIEWS, found=per.found,
                                 progress=lambda f: ctx.progress((0.6 if has_head else 0.95)
                                                                 * f))
        info["body_texels_seen_share"] = round(body_bake.seen_share, 4)
        info["body_views_used"] = int(len(body_bake.views))
    if has_head:
        moved = need(state.head_avatar, "head avatar")
        hframes = need(state.head_frames, "head frames")
        lo = 0.6 if body_bake is not None else 0.0
        head_bake = bake_texture(moved, hframes.images, _face_masks(state), size=size,
                                 max_views=MAX_VIEWS, found=state.face.found,
                                 progress=lambda f: ctx.progress(lo + (0.9 - lo) * f))
        path = write_png(ctx.workdir / "face_texture.png", head_bake.texture)
        ctx.publish("face_texture.png", path, "image/png")
        info["head_views_used"] = int(len(head_bake.views))
        fit = state.head
        if body_bake is not None:
            cov = texel_coverage(fit.coverage, avatar.faces, avatar.uv, avatar.face_uv, size)
            mixed = blend(body_bake, head_bake, cov)
            texture = mixed.texture
            info["head_colour_gain"] = [round(float(g), 4) for g in mixed.gain]
            info["head_share_of_face_texels"] = round(float(
                mixed.share[cov > 0.5].mean()), 4) if mixed.face_texels else 0.0
            face_tris = fit.coverage[avatar.faces].mean(1) > 0.5
            info["face_texels"] = mixed.face_texels
            info["face_pixels_body_video"] = face_pixels(avatar, face_tris)
        else:
            texture = head_bake.texture
            kept_cov = fit.coverage[need(state.kept, "kept vertices")]
            cov = texel_coverage(kept_cov, avatar.faces, avatar.uv, avatar.face_uv, size)
            face_tris = kept_cov[avatar.faces].mean(1) > 0.5
            info["face_texels"] = int((cov > 0.5).sum())
        info["face_pixels_head_video"] = face_pixels(moved, face_tris)
    else:
        texture = need(body_bake, "body bake").texture
    for side, hand in sorted(state.hands.items()):  # each hand's patch over the wrist seam
        base = need(body_bake, "body bake")
        patch = bake_hand_texture(hand["fit"], hand["frames"].images, size=size)
        cov = texel_coverage(hand["seam"], avatar.faces, avatar.uv, avatar.face_uv, size)
        mixed = blend(Layer(texture, base.weight), patch, cov)
        texture = mixed.texture
        info.setdefault("hands", {})[side] = {
            "colour_gain": [round(float(g), 4) for g in mixed.gain],
            "hand_texels": mixed.face_texels,
            "patch_texels_seen_share": round(float(patch.seen_share), 4),
            "share_of_hand_texels": round(float(mixed.share[cov > 0.5].mean()), 4)
            if mixed.face_texels else 0.0}
    avatar = replace(avatar, texture=texture)
    path = write_png(ctx.workdir / "texture.png", texture)
    ctx.publish("texture.png", path, "image/png")
    info["png_bytes"] = path.stat().st_size
    info["wall_s"] = round(time.perf_counter() - t0, 3)
    ctx.metrics["texture"] = info
    ctx.progress(1.0)
    return replace(state, avatar=avatar)

