"""Training renders for the normal estimator: random clothed anny subjects of the bench's
kind (`worker.implicit.data.random_subject`: phenotypes, skin tones, garments with the
bench's patterns, sometimes long hair) in static poses with random joint turns, rendered
as the bench renders its frames (`worker.bench.appearance`: Lambert shading under a random
light, backgrounds, sensor noise) from random directions all round, with the true clothed
surface's camera-frame normals at every person pixel.

Beside the truth each view keeps two baselines an estimator must beat: the normals of the
true naked body in the true pose, and those of a stand-in for the fitted naked body (the
naked body with its joints turned, scaled and shifted as a monocular fit is off; the
stand-in of `worker.implicit.data`).

Camera frame throughout: x right, y down, z forward (OpenCV); a normal seen by the camera
has n . p < 0 for its surface point p, so sheets seen from behind are flipped to face it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from worker.bench import subjects as S
from worker.implicit.data import posed, random_photo, random_subject, stand_in_fit
from worker.normals.crop import crop_matrix, to_crop, unit
from worker.render.camera import Camera
from worker.render.raster import interpolate_vertex, rasterize, vertex_normals

FRAME = (256, 384)  # rendered frame width, height (the bench's small preset)

__all__ = ["View", "normal_map", "random_subject", "views"]


@dataclass
class View:
    """One training view, on the crop (S = `crop.SIZE` pixels).

    rgb: (3, S, S) uint8 the frame's colours; mask: (S, S) uint8 0/1 the person;
    normals: (3, S, S) float16 the true clothed surface's unit camera-frame normals (0 off
    the person); naked, fitted: (3, S, S) float16 the true naked body's and the stand-in
    fitted body's normals (0 where that body does not cover the pixel).
    """

    rgb: np.ndarray
    mask: np.ndarray
    normals: np.ndarray
    naked: np.ndarray
    fitted: np.ndarray


def normal_map(vertices: np.ndarray, faces: np.ndarray, camera: Camera
               ) -> tuple[np.ndarray, np.ndarray]:
    """The camera-frame unit normals (H, W, 3) float32 of a mesh (vertices (V, 3) world,
    metres; faces (F, 3)) at its covered pixels, each turned to face the camera (0 off the
    mesh), and the covered pixels (H, W) bool. Vertex normals interpolated (smooth)."""
    frags = rasterize(vertices, faces, camera)
    n = vertex_normals(vertices, faces) @ camera.R.T
    nm = unit(interpolate_vertex(frags, faces, n))
    H, W = frags.mask.shape
    rows, cols = np.mgrid[0:H, 0:W]
    ray = np.stack([(cols - camera.K[0, 2]) / camera.K[0, 0],
                    (rows - camera.K[1, 2]) / camera.K[1, 1], np.ones((H, W))], -1)
    away = np.einsum("hwc,hwc->hw", nm, ray) > 0
    nm = np.where(away[..., None], -nm, nm).astype(np.float32)
    return nm, frags.mask


def _crop_normals(nm: np.ndarray, M: np.ndarray, keep: np.ndarray | None = None
                  ) -> np.ndarray:
    """A normal map (H, W, 3) on the crop `M`, renormalised, (3, S, S) float16 (zero off
    `keep` (S, S) when given)."""
    c = unit(to_crop(nm, M))
    if keep is not None:
        c = c * keep[..., None]
    return np.moveaxis(c, 2, 0).astype(np.float16)


def views(subject: S.Subject, count: int, rng: np.random.Generator, seed: int = 0
          ) -> list[View]:
    """`count` views of `subject`, each in a random static pose (limb joints turned at
    random) from a random direction and distance, under a random light, on a random
    background."""
    out = []
    for tpl, fr, stand, lift in posed(subject, count, rng, seed):
        clothed = fr.clothed + lift
        cam, frags, photo = random_photo(tpl, clothed, fr.faces, rng, FRAME, (2.2, 3.6),
                                         (0.8, 1.6), (0.75, 0.95), (36, 52), (0.2, 0.55))
        truth, mask = normal_map(clothed, fr.faces, cam)
        naked, _ = normal_map(fr.naked + lift, tpl.body_faces, cam)
        fit = stand_in_fit(stand.naked + lift, rng)
        fitted, _ = normal_map(fit, tpl.body_faces, cam)
        M = crop_matrix(mask)
        mc = to_crop(mask.astype(np.float32), M) > 0.5
        rgb = to_crop(photo, M)

        out.append(View(np.moveaxis(np.clip(np.rint(rgb), 0, 255), 2, 0).astype(np.uint8),
                        mc.astype(np.uint8), _crop_normals(truth, M, mc),
                        _crop_normals(naked, M), _crop_normals(fitted, M)))
    return out


def normal_error_deg(vertices: np.ndarray, faces: np.ndarray, true_vertices: np.ndarray,
                     true_faces: np.ndarray, camera: Camera) -> tuple[float, float]:
    """How far a mesh's rendered normals are from a true surface's, seen by `camera`:
    (mean angle in degrees over the pixels both cover, the share of the true surface's
    pixels the mesh covers). Vertices (V, 3) world, metres; faces (F, 3)."""
    a, ma = normal_map(vertices, faces, camera)
    b, mb = normal_map(true_vertices, true_faces, camera)
    both = ma & mb
    cos = np.clip(np.einsum("nc,nc->n", a[both], b[both]), -1, 1)
    return float(np.degrees(np.arccos(cos)).mean()), float(both.sum() / max(mb.sum(), 1))
