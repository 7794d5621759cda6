"""The texture of a parts job's avatar: the body video's bake, with the face taken from the
head video's bake (seed 004 Sec. 3.3, appearance composition).

Both bakes use the same UV layout (anny's), so they are blended texel by texel. The head
bake's share of a texel is the face coverage there (the geometry's blend weight,
`worker.fitting.head.HeadFit.coverage`, interpolated over the texel's triangle) times how
well the head video saw it (its summed view weight over `FULL_WEIGHT`, at most 1); so the
seam follows the geometry's. Before blending the head's colours are matched to the body's
(the seed optimises an appearance code against the body for the same reason: two videos,
two lightings): one gain per channel, the ratio of the two bakes' mean colours over the
face texels both saw, clipped to `GAIN_RANGE`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from worker.texture.bake import texel_map

FULL_WEIGHT = 0.5  # summed view weight (cos^2 per view) at which the head bake takes over
GAIN_RANGE = (0.5, 2.0)


class Baked(Protocol):
    """A bake in anny's UV layout: texture (S, S, 3) uint8 and weight (S, S) float32, the
    summed view weights (a `worker.texture.bake.Bake`, a hand's texture patch, or the
    body's texture so far with the body bake's weights)."""

    texture: np.ndarray
    weight: np.ndarray


@dataclass(frozen=True)
class Layer:
    """A texture and the weights it was seen with (`Baked`)."""

    texture: np.ndarray
    weight: np.ndarray


@dataclass(frozen=True)
class TextureBlend:
    """texture: (S, S, 3) uint8 RGB; share: (S, S) float32, the head bake's share per
    texel; gain: (3,) the colour gain applied to the head bake; face_texels: texels whose
    coverage is over 0.5."""

    texture: np.ndarray
    share: np.ndarray
    gain: np.ndarray
    face_texels: int


def texel_coverage(coverage: np.ndarray, faces: np.ndarray, uv: np.ndarray,
                   face_uv: np.ndarray, size: int) -> np.ndarray:
    """(S, S) float32: a per-vertex weight ((V,) 0..1) interpolated at every texel's
    surface point (0 outside the UV islands)."""
    tm = texel_map(uv, face_uv, size)
    out = np.zeros(size * size, np.float32)
    corners = np.asarray(coverage, np.float32)[np.asarray(faces)[tm.face]]  # (N, 3)
    out[tm.index] = (corners * tm.bary).sum(1)
    return out.reshape(size, size)


def blend(body: Baked, head: Baked, coverage_tex: np.ndarray) -> TextureBlend:
    """The body bake with a part's bake (the head's, a hand's) blended in by the part's
    coverage and its view weight (see the module docstring); one size and UV layout."""
    share = (coverage_tex * np.clip(head.weight / FULL_WEIGHT, 0.0, 1.0)).astype(np.float32)
    b = body.texture.astype(np.float32)
    h = head.texture.astype(np.float32)
    both = (coverage_tex > 0.5) & (head.weight > 0) & (body.weight > 0)
    if both.sum() >= 16:
        gain = b[both].mean(0) / np.maximum(h[both].mean(0), 1.0)
    else:
        gain = np.ones(3, np.float32)
    gain = np.clip(gain, *GAIN_RANGE).astype(np.float32)
    out = b * (1.0 - share[..., None]) + np.clip(h * gain, 0, 255) * share[..., None]
    return TextureBlend(np.clip(out + 0.5, 0, 255).astype(np.uint8), share, gain,
                        int((coverage_tex > 0.5).sum()))
