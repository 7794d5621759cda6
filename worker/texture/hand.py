"""The hand's texture patch: a hand video's pixels baked into anny's UV layout for the hand
region, with `worker.texture.bake`'s baker (visibility, view weights, mask trims, fill).

The patch is an atlas of the full body's layout in which only the hand region's islands
carry the hand's colours; `weight` says where the frames saw it, so the parts fusion can
blend it over the body's texture (texels outside `island` are fill, not the hand).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from worker.body import model as body
from worker.body.avatar import Avatar
from worker.fitting.hands import HandFit, hand_face_rows, hand_region
from worker.texture.bake import Shot, bake_shots, pick_views

MAX_VIEWS = 24  # frames baked from, spread over the fit's (as the monocular texture stage)


@dataclass
class HandTexture:
    """texture: (S, S, 3) uint8 RGB in anny's UV layout (`worker.texture.bake`'s
    convention); weight: (S, S) float32 summed view weights (0 where no frame saw it);
    island: (S, S) bool, the hand region's texels; seen_share: share of those seen."""

    texture: np.ndarray
    weight: np.ndarray
    island: np.ndarray
    seen_share: float


def hand_avatar(fit: HandFit) -> Avatar:
    """The fitted hand alone as an `Avatar` whose frames are the fit's: the hand region's
    vertices (S of them, faces re-indexed) placed as the fit saw them (each frame's place
    as a per-frame offset on one identity bone), with anny's UVs of those faces."""
    m = body.model()
    ids, faces = hand_region(fit.side)
    T, S = fit.vertices.shape[:2]
    v0 = fit.vertices[0].astype(np.float32)
    eye = np.tile(np.eye(4), (T, 1, 1, 1))
    return Avatar(
        rest_vertices=v0, offsets=np.zeros_like(v0), faces=np.searchsorted(ids, faces),
        uv=m.texture_coordinates.numpy().astype(np.float32),
        face_uv=m.face_texture_coordinate_indices.numpy().astype(np.int64)[
            hand_face_rows(fit.side)],
        skin_indices=np.zeros((S, 1), np.int64), skin_weights=np.ones((S, 1), np.float32),
        bone_labels=["hand"], bone_parents=np.array([-1]), rest_bone_poses=eye[0],
        bone_poses=eye, camera=fit.camera, frame_indices=fit.frames,
        sample_indices=fit.frames, fps=1.0, phenotype=fit.phenotype,
        frame_offsets=(fit.vertices - v0).astype(np.float32))


def bake_hand_texture(fit: HandFit, frames: Sequence[np.ndarray], size: int = 1024,
                      max_views: int = MAX_VIEWS, erode_px: int = 2) -> HandTexture:
    """Bake the hand's pixels from the fitted frames into anny's UV layout.

    frames: the images given to `fit_hand` ((H, W, 3) uint8 RGB, indexed by `fit.frames`);
    size: atlas side S in texels (the body texture's); at most max_views frames, spread
    over the fit's; erode_px: pixels trimmed off the hand mask and depth edges."""
    av = hand_avatar(fit)
    views = pick_views(len(fit.frames), max_views)
    shots = [Shot(int(t), frames[int(fit.frames[t])], fit.masks[t], fit.camera) for t in views]
    bake = bake_shots(av, shots, size, erode_px)
    return HandTexture(bake.texture, bake.weight, bake.island, bake.seen_share)
