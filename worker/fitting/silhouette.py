"""Silhouette terms and correspondences between a rendered body and a person mask.

`correspondences` is the 2D correspondence search of seed 000, Appendix A (Algorithm 1):
the source set S is the boundary of the rendered silhouette, the target set T the pixels
where rendered and observed silhouettes disagree; every target pixel votes for its
closest source point, and each source point takes the farthest pixel that voted for it.
Unlike closest-point matching this reaches pixels the rendered boundary does not face
(a missing loose trouser leg, an arm hidden against the torso).
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from scipy.spatial import cKDTree

from worker.render.camera import Camera
from worker.render.raster import Fragments, coverage


def outside_distance(mask: np.ndarray) -> np.ndarray:
    """(H, W) float32: for pixels outside `mask` their distance (px) to it, 0 inside."""
    m = (mask > 0).astype(np.uint8)
    return cv2.distanceTransform(1 - m, cv2.DIST_L2, 5).astype(np.float32)


def sample(maps: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
    """Bilinear lookup of maps (T, H, W) at pixel positions xy (T, N, 2) -> (T, N),
    differentiable in xy; positions outside the image read the border."""
    _, h, w = maps.shape
    gx = xy[..., 0] / (w - 1) * 2 - 1
    gy = xy[..., 1] / (h - 1) * 2 - 1
    grid = torch.stack([gx, gy], -1)[:, :, None]  # (T, N, 1, 2)
    out = F.grid_sample(maps[:, None], grid, align_corners=True, padding_mode="border")
    return out[:, 0, :, 0]


def boundary_pixels(mask: np.ndarray) -> np.ndarray:
    """(N, 2) float32 (x, y) pixels on the inner boundary of a mask."""
    m = (mask > 0).astype(np.uint8)
    edge = m - cv2.erode(m, np.ones((3, 3), np.uint8))
    ys, xs = np.nonzero(edge)
    return np.stack([xs, ys], 1).astype(np.float32)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a > 0, b > 0
    inter = np.count_nonzero(a & b)  # counting is several times faster than bool sums
    union = np.count_nonzero(a) + np.count_nonzero(b) - inter
    return float(inter / union) if union else 1.0


def render_mask(vertices: np.ndarray, faces: np.ndarray, camera: Camera,
                closed: bool = False) -> np.ndarray:
    """(H, W) bool silhouette of the mesh (closed: see `raster.coverage`)."""
    return coverage(vertices, faces, camera, closed) >= 0


def mesh_iou(vertices: np.ndarray, faces: np.ndarray, camera: Camera, mask: np.ndarray,
             closed: bool = False) -> float:
    """IoU of the mesh's silhouette seen by `camera` with the (H, W) person mask.
    vertices: (V, 3) metres, world; closed: see `raster.coverage`."""
    return iou(render_mask(vertices, faces, camera, closed), mask)


def boundary_vertices(vertices: np.ndarray, faces: np.ndarray, camera: Camera,
                      frags: Fragments | np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Vertices on the rendered silhouette's boundary.

    Returns (vertex ids (S,), their projections (S, 2) px): for every boundary pixel of
    the rendered mask, the corner of a covering triangle that projects closest to it.
    frags: the mesh already rendered with `camera`: its `Fragments` or the (H, W) triangle
    ids of `raster.coverage` (saves rendering it again).
    """
    if frags is None:
        frags = coverage(vertices, faces, camera)
    face_id = frags.face_id if isinstance(frags, Fragments) else frags
    m = (face_id >= 0).astype(np.uint8)
    # only the rendered pixels' box, one pixel wider, is eroded and searched: the same
    # pixels in the same order as over the whole frame, in a fraction of the time
    x0, y0, w, h = cv2.boundingRect(m)
    if w == 0:
        return np.zeros(0, np.int64), np.zeros((0, 2), np.float32)
    x0, y0 = max(x0 - 1, 0), max(y0 - 1, 0)
    x1, y1 = min(x0 + w + 2, m.shape[1]), min(y0 + h + 2, m.shape[0])
    box = m[y0:y1, x0:x1]
    ys, xs = np.nonzero(box - cv2.erode(box, np.ones((3, 3), np.uint8)))
    ys, xs = ys + y0, xs + x0
    tri = faces[face_id[ys, xs]]  # (P, 3)
    xy, _ = camera.project(vertices)
    corners = xy[tri]  # (P, 3, 2)
    d = ((corners - np.stack([xs, ys], 1)[:, None]) ** 2).sum(-1)
    vid = np.unique(tri[np.arange(len(tri)), d.argmin(1)])
    return vid, xy[vid].astype(np.float32)


def correspondences(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Seed 000, Algorithm 1. source: (S, 2) rendered-boundary points; target: (T, 2)
    misaligned pixels. Returns (indices into source that got a match (M,), their matched
    target points (M, 2)). Source points no target voted for get no correspondence."""
    if len(source) == 0 or len(target) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 2), np.float32)
    d, k = cKDTree(source).query(target)
    order = np.lexsort((d, k))  # by source, then by distance: the last of each run is max
    k_sorted = k[order]
    last = np.r_[k_sorted[1:] != k_sorted[:-1], True]
    pick = order[last]
    return k[pick].astype(np.int64), target[pick].astype(np.float32)


def misaligned(rendered: np.ndarray, observed: np.ndarray, stride: int = 1) -> np.ndarray:
    """(N, 2) float32 pixels where the two silhouettes disagree (optionally subsampled on a
    grid of `stride` px)."""
    step = max(stride, 1)  # only the grid's pixels are compared
    ys, xs = np.nonzero(np.logical_xor(rendered[::step, ::step] > 0,
                                       observed[::step, ::step] > 0))
    return np.stack([xs * step, ys * step], 1).astype(np.float32)


def resize_mask(mask: np.ndarray, s: float) -> np.ndarray:
    """`mask` (H, W) scaled by s < 1 (nearest neighbour; as it is when s >= 1)."""
    import cv2

    if s >= 1.0:
        return mask
    h, w = mask.shape
    return cv2.resize(mask, (round(w * s), round(h * s)), interpolation=cv2.INTER_NEAREST)


def boundary_samples(masks: np.ndarray, used: np.ndarray, s: float, n: int = 160
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """Up to n boundary pixels of each used mask at scale s: (T, n, 2) and validity (T, n)."""
    rng = np.random.default_rng(0)
    pts = np.zeros((len(used), n, 2), np.float32)
    ok = np.zeros((len(used), n), np.float32)
    for i, f in enumerate(used):
        b = boundary_pixels(resize_mask(masks[f], s))
        if len(b):
            pick = rng.choice(len(b), size=min(n, len(b)), replace=False)
            pts[i, : len(pick)] = b[pick]
            ok[i, : len(pick)] = 1.0
    return torch.tensor(pts), torch.tensor(ok)
