"""A known UV texture, textured renders of an avatar's frames (also as the monocular
stages' frames and perception), and the synthetic avatar's texture baked back from them."""

from __future__ import annotations

import functools

import numpy as np

from doppel.media import Frames
from tests.helpers.avatars import synthetic_avatar
from worker.body.avatar import Avatar
from worker.perception.pose import Perception
from worker.render.raster import rasterize, shade_texture

SIZE = 256  # texture side used by the tests (texels)


def known_texture(size: int) -> np.ndarray:
    """(size, size, 3) uint8 RGB: smooth colour ramps under an 8 x 8 checker, v up (row 0 is
    v = 1), with the top half (v > 0.5) tinted so a v flip shows."""
    c = (np.arange(size) + 0.5) / size
    u, v = np.meshgrid(c, 1.0 - c)  # u across columns, v up the rows
    chk = ((np.floor(u * 8) + np.floor(v * 8)) % 2)[..., None]
    base = np.stack([60 + 150 * u, 60 + 150 * v, 200 - 120 * u * v], -1)
    tex = base * (0.65 + 0.35 * chk)
    tex[..., 2] += 40 * (v > 0.5)
    return np.clip(np.rint(tex), 0, 255).astype(np.uint8)


def render_frames(avatar: Avatar, texture: np.ndarray,
                  background=(30, 160, 60)) -> tuple[list[np.ndarray], np.ndarray]:
    """Unlit textured renders of every frame over a flat background: (images (H, W, 3)
    uint8 list, masks (T, H, W) uint8)."""
    corner_uv = avatar.uv[avatar.face_uv]
    images, masks = [], []
    for t in range(avatar.num_frames):
        fr = rasterize(avatar.posed(t), avatar.faces, avatar.camera)
        col = shade_texture(fr, corner_uv, texture)
        img = np.where(fr.mask[..., None], col, np.asarray(background, np.float32))
        images.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
        masks.append(fr.mask.astype(np.uint8))
    return images, np.stack(masks)


def stage_inputs(avatar: Avatar, texture_size: int = 256
                 ) -> tuple[list[np.ndarray], np.ndarray, Frames, Perception]:
    """`render_frames` of the avatar with `known_texture` as the texture and monocular
    stages' inputs: (images, masks, Frames (every other frame of a 24 fps clip), Perception
    (no landmarks, the renders' masks, everyone found))."""
    images, masks = render_frames(avatar, known_texture(texture_size))
    n = len(images)
    h, w = images[0].shape[:2]
    frames = Frames(images, np.arange(n) * 2, 12.0, 24.0, (w, h), 1.0, 2 * n)
    per = Perception(np.zeros((n, 33, 4), np.float32), np.zeros((n, 33, 3), np.float32),
                     masks, np.ones(n, bool))
    return images, masks, frames, per


@functools.lru_cache(maxsize=1)
def baked():
    """(synthetic avatar, known texture, its renders, their masks, the bake of them)."""
    from worker.texture.bake import bake_texture

    av = synthetic_avatar()
    tex = known_texture(SIZE)
    images, masks = render_frames(av, tex)
    return av, tex, images, masks, bake_texture(av, images, masks, size=SIZE)
