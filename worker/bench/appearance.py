"""Procedural appearance: garment patterns, skin tones, backgrounds, lighting, shading.

Patterns are solid textures evaluated at each surface point's rest-pose position (metres),
so prints stay glued to the garment when the body moves. Colours are RGB 0-255 floats.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from worker.bench.subjects import EYES, SKIN, ClothedTemplate
from worker.render.camera import Camera
from worker.render.raster import Fragments, interpolate_vertex, lambert, vertex_normals

SKIN_TONES = ((245, 215, 190), (225, 180, 150), (200, 150, 110), (150, 100, 70),
              (95, 60, 45), (70, 45, 35))


@dataclass(frozen=True)
class Lighting:
    """A distant light plus ambient. direction: (3,) world, from surface towards light."""

    direction: tuple[float, float, float] = (0.4, -1.0, 1.2)
    ambient: float = 0.35


def pattern_color(pattern: str, colors: tuple[tuple[int, int, int], ...],
                  points: np.ndarray) -> np.ndarray:
    """Colour (N, 3) float RGB 0-255 of `pattern` at rest positions points (N, 3) metres.

    pattern: 'solid', 'stripes' (horizontal, 4 cm period), 'checker' (3 cm), 'dots'
    (polka dots on a 5 cm grid), 'print' (a large chest disc over fine stripes).
    """
    c = np.asarray(colors, dtype=np.float64).reshape(-1, 3)
    a = c[0]
    b = c[1] if len(c) > 1 else 0.6 * c[0]
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    if pattern == "solid":
        sel = np.zeros(len(points), bool)
    elif pattern == "stripes":
        sel = np.mod(z, 0.04) < 0.02
    elif pattern == "checker":
        sel = (np.floor(x / 0.03) + np.floor(y / 0.03) + np.floor(z / 0.03)) % 2 == 1
    elif pattern == "dots":
        gx = np.mod(x + 0.025, 0.05) - 0.025
        gz = np.mod(z + 0.025, 0.05) - 0.025
        gy = np.mod(y + 0.025, 0.05) - 0.025
        sel = np.minimum(np.hypot(gx, gz), np.hypot(gy, gz)) < 0.012
    elif pattern == "print":
        disc = np.hypot(x, z - 0.33) < 0.09
        sel = disc & (y < 0) | (~disc & (np.mod(z, 0.015) < 0.004))
    else:
        raise ValueError(f"unknown pattern {pattern!r}")
    return np.where(sel[:, None], b, a)


def shade(frags: Fragments, tpl: ClothedTemplate, vertices: np.ndarray, faces: np.ndarray,
          camera: Camera, light: Lighting, rest_points: np.ndarray | None = None,
          face_material: np.ndarray | None = None, subject_of_face: np.ndarray | None = None,
          templates: list[ClothedTemplate] | None = None) -> np.ndarray:
    """Shaded colour image (H, W, 3) float RGB 0-255 of one or several clothed subjects.

    vertices: (N, 3) posed clothed vertices, metres; faces: (M, 3). rest_points: (N, 3)
    rest positions (pattern coordinates), default `tpl.rest_clothed`. For several people pass
    their concatenation plus face_material (M,), subject_of_face (M,) and templates.
    """
    templates = templates or [tpl]
    rest_points = tpl.rest_clothed if rest_points is None else rest_points
    face_material = tpl.face_material if face_material is None else face_material
    if subject_of_face is None:
        subject_of_face = np.zeros(len(faces), dtype=np.int64)
    m = frags.mask
    H, W = frags.face_id.shape
    out = np.zeros((H, W, 3))
    if not m.any():
        return out
    fid = frags.face_id[m]
    rp = interpolate_vertex(frags, faces, rest_points)[m].astype(np.float64)
    mat = face_material[fid]
    who = subject_of_face[fid]
    col = np.zeros((len(fid), 3))
    for si, t in enumerate(templates):
        mine = who == si
        col[mine & (mat == SKIN)] = t.subject.skin
        col[mine & (mat == EYES)] = (40, 30, 25)
        for gi, g in enumerate(t.subject.garments):
            sel = mine & (mat == 2 + gi)
            if sel.any():
                col[sel] = pattern_color(g.pattern, g.colors, rp[sel])
    n = interpolate_vertex(frags, faces, vertex_normals(vertices, faces))
    lit = lambert(frags, n, camera, light.direction, light.ambient)[m]
    out[m] = col * lit[:, None]
    return out


def background(kind: str, width: int, height: int, seed: int = 0) -> np.ndarray:
    """Background image (H, W, 3) float RGB 0-255.

    kind: 'wall' (plain wall with a soft vertical gradient over a darker floor band) or
    'image' (a cluttered room-like image of blurred rectangles).
    """
    rng = np.random.default_rng(seed)
    rows = np.linspace(0.0, 1.0, height)[:, None, None]
    if kind == "wall":
        wall = rng.uniform(150, 215, 3)
        floor = wall * rng.uniform(0.45, 0.65)
        img = wall * (1.05 - 0.15 * rows)
        img = np.broadcast_to(img, (height, width, 3)).copy()
        horizon = int(height * rng.uniform(0.78, 0.86))
        img[horizon:] = floor
        return np.clip(img, 0, 255)
    if kind == "image":
        img = np.broadcast_to(rng.uniform(90, 180, 3) * (1.1 - 0.3 * rows),
                              (height, width, 3)).copy()
        for _ in range(24):
            x0, y0 = rng.integers(0, width), rng.integers(0, height)
            w, h = rng.integers(width // 12, width // 3), rng.integers(height // 12, height // 3)
            img[y0:y0 + h, x0:x0 + w] = rng.uniform(30, 230, 3)
        k = max(3, (min(width, height) // 60) | 1)
        return np.clip(cv2.GaussianBlur(img, (k, k), 0), 0, 255)
    raise ValueError(f"unknown background {kind!r}")


def finish(image: np.ndarray, seed: int, noise: float = 2.0) -> np.ndarray:
    """Add sensor noise (std in 0-255 units) and quantise: (H, W, 3) float -> uint8 RGB."""
    rng = np.random.default_rng(seed)
    noisy = image + rng.normal(0.0, noise, image.shape)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
