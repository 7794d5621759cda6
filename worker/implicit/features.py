"""What the implicit network sees of one photo: pixel-aligned inputs (a square crop of the
person mask, the fitted body's own silhouette, the photo's colours inside the mask and the
fitted body's rendered normals) and voxel-aligned ones (a semantic voxel grid of the
fitted body), over a box around the body in camera coordinates.

Seed 001 feeds a normal map predicted from the photo; no such predictor is kept here, so
the normal channels are the fitted body's own (its surface orientation under the mask).

Camera coordinates throughout (metres; x right, y down, z forward; `K` the intrinsics).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from worker.render.camera import Camera
from worker.render.raster import interpolate_vertex, rasterize, vertex_normals

GRID = 32  # semantic voxels per axis
CROP = 128  # pixels of the square image crop the network sees
MARGIN_M = 0.15  # the box reaches this far past the fitted body, metres
SDF_SCALE_M = 0.1  # signed distances are given in units of this, clipped to +-1
VOXEL_CHANNELS = 5  # inside, signed distance, rest-pose x y z (the semantic code)
IMAGE_CHANNELS = 8  # person mask, body silhouette, RGB in the mask, body normals x y z


@dataclass
class Scene:
    """One photo as the network sees it.

    image: (8, CROP, CROP) float32 on the crop: the person mask and the body's silhouette
        (0..1), the photo's RGB (0..1) inside the mask (0 outside), the fitted body's
        camera-frame unit normals (x, y, z; 0 off the body).
    crop: (x0, y0, side) pixels of the crop in the photo.
    grid: (5, G, G, G) float32 semantic voxels indexed [c, z, y, x] over the box lo..hi.
    lo, hi: (3,) float64 the box, camera coordinates, metres.
    K: (3, 3) intrinsics. body: (V, 3) the fitted body's vertices, camera coordinates;
    normals: (V, 3) unit; rest: (V, 3) their rest-pose positions scaled to about -1..1.
    """

    image: np.ndarray
    crop: tuple[float, float, float]
    grid: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    K: np.ndarray
    body: np.ndarray
    normals: np.ndarray
    rest: np.ndarray

    def __post_init__(self) -> None:
        self._tree = cKDTree(self.body)

    def body_sdf(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(signed distance (N,) metres to the body, negative inside; nearest body vertex
        (N,) int) of points (N, 3), camera coordinates: the nearest vertex's distance,
        signed by its normal."""
        d, i = self._tree.query(points, workers=1)
        s = np.einsum("nk,nk->n", points - self.body[i], self.normals[i])
        return np.where(s < 0, -d, d), i

    def point_inputs(self, points: np.ndarray, sdf: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The network's per-point inputs for points (N, 3), camera coordinates: grid
        coordinates (N, 3) x, y, z in -1..1 over the box; crop coordinates (N, 2) in -1..1;
        extra (N, 2): the clipped body signed distance / `SDF_SCALE_M` and the depth
        relative to the box centre / half its depth. All float32. sdf: the points'
        `body_sdf` (N,) metres when the caller has it already."""
        gc = 2 * (points - self.lo) / (self.hi - self.lo) - 1
        pix = points @ self.K.T
        pix = pix[:, :2] / pix[:, 2:3]
        x0, y0, side = self.crop
        uv = 2 * (pix - [x0, y0]) / side - 1
        if sdf is None:
            sdf, _ = self.body_sdf(points)
        mid, half = (self.lo + self.hi) / 2, (self.hi - self.lo) / 2
        extra = np.stack([np.clip(sdf / SDF_SCALE_M, -1, 1), (points[:, 2] - mid[2]) / half[2]],
                         1)
        return gc.astype(np.float32), uv.astype(np.float32), extra.astype(np.float32)


def make_scene(body: np.ndarray, faces: np.ndarray, rest: np.ndarray, K: np.ndarray,
               mask: np.ndarray, photo: np.ndarray) -> Scene:
    """The scene of one photo. body: (V, 3) the fitted body's vertices, camera
    coordinates; faces: (F, 3); rest: (V, 3) the same vertices in the rest pose (anny
    world, metres); K: (3, 3); mask: (H, W) the person mask of the photo; photo: (H, W, 3)
    uint8 RGB."""
    body = np.asarray(body, np.float64)
    normals = vertex_normals(body, faces).astype(np.float64)
    lo, hi = body.min(0) - MARGIN_M, body.max(0) + MARGIN_M
    h, w = mask.shape
    cam = Camera(K, np.eye(3), np.zeros(3), w, h)
    frags = rasterize(body, faces, cam)
    sil = frags.mask
    nmap = interpolate_vertex(frags, faces, normals)  # (H, W, 3), 0 off the body
    inside = (mask > 0).astype(np.float32)
    rgb = np.asarray(photo, np.float32) / 255.0 * inside[..., None]
    # the crop: the square around the box's projection (its near face is the widest)
    corners = np.array([[x, y, lo[2]] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
    pc = corners @ np.asarray(K).T
    pc = pc[:, :2] / pc[:, 2:3]
    c, side = (pc.min(0) + pc.max(0)) / 2, float((pc.max(0) - pc.min(0)).max())
    x0, y0 = c - side / 2
    s = CROP / side
    M = np.array([[s, 0, -x0 * s], [0, s, -y0 * s]], np.float32)
    layers = [inside, sil.astype(np.float32), *np.moveaxis(rgb, 2, 0),
              *np.moveaxis(nmap, 2, 0)]
    img = np.stack([cv2.warpAffine(np.ascontiguousarray(m, np.float32), M, (CROP, CROP),
                                   flags=cv2.INTER_AREA) for m in layers])
    r = np.asarray(rest, np.float64)
    rc = (r - r.mean(0)) / (np.abs(r - r.mean(0)).max() + 1e-9)
    sc = Scene(img.astype(np.float32), (float(x0), float(y0), side), np.zeros(0), lo, hi,
               np.asarray(K, np.float64), body, normals, rc)
    sc.grid = semantic_grid(sc)
    return sc


def semantic_grid(sc: Scene, res: int = GRID) -> np.ndarray:
    """(5, res, res, res) float32 [c, z, y, x]: at each voxel centre of the box, inside the
    body (0/1), the clipped signed distance / `SDF_SCALE_M`, and the rest-pose position of
    the nearest body vertex (which body part is there: the semantic code)."""
    axes = [sc.lo[a] + (np.arange(res) + 0.5) * (sc.hi[a] - sc.lo[a]) / res for a in range(3)]
    z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    pts = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    sdf, i = sc.body_sdf(pts)
    ch = [(sdf < 0).astype(np.float32), np.clip(sdf / SDF_SCALE_M, -1, 1)] + \
        [sc.rest[i, k] for k in range(3)]
    return np.stack(ch).reshape(VOXEL_CHANNELS, res, res, res).astype(np.float32)
