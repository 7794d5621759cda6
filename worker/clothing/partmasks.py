"""View-consistent body-part masks from a fitted body and person masks (seed 002, Sec. 5.1).

1. `render_parts`: the fitted body, its triangles labelled with their part
   (`worker.body.parts`), rasterised into each view (`worker.render.raster`).
2. `refine`: each person-mask pixel takes the most frequent rendered label within a radius
   r around it (the paper's vote); mask pixels with no labelled pixel within r (gaps
   between the body and loose clothes) take the label of the nearest labelled pixel (the
   paper's growing radius, done exactly by a distance transform); rendered pixels outside
   the person mask are dropped.
3. `reconcile`: the visual hull of the person masks (voxel centres inside every mask that
   sees them) carries the views' labels: each hull voxel near the surface takes the
   majority of the labels of the views that see it (front-most in a z-buffer of voxel
   splats), with the part of the nearest body vertex as a half vote that breaks ties and
   labels voxels no view sees; the hull is splatted back into every view, and a voxel's
   label replaces the refined one where it covers a mask pixel and at least `agreement`
   of its votes agree (the hull is fatter than the body, so weakly agreed voxels, often
   phantom volume between limbs, keep each view's own label).

Label maps are (H, W) int8 with `worker.body.parts.BACKGROUND` (-1) outside the person.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from worker.body.parts import BACKGROUND, PARTS, face_parts
from worker.render.camera import Camera
from worker.render.raster import Fragments, rasterize


def render_parts(vertices: np.ndarray, faces: np.ndarray, face_labels: np.ndarray,
                 camera: Camera) -> tuple[np.ndarray, Fragments]:
    """Rasterise a labelled mesh: vertices (V, 3) metres, faces (F, 3), face_labels (F,)
    part per triangle. Returns the (H, W) int8 label map (-1 background) and the fragments."""
    frags = rasterize(vertices, faces, camera)
    labels = np.full(frags.face_id.shape, BACKGROUND, np.int8)
    hit = frags.mask
    labels[hit] = np.asarray(face_labels, np.int8)[frags.face_id[hit]]
    return labels, frags


def _disk(radius: int) -> np.ndarray:
    y, x = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    return (x * x + y * y <= radius * radius).astype(np.float32)


def vote(labels: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Majority label within a disk of `radius` px around every pixel.

    labels: (H, W) int (-1 unlabelled). Returns (winner (H, W) int8, count (H, W) float32 of
    labelled pixels in the disk; winner is -1 where count is 0).
    """
    kernel = _disk(radius)
    present = [p for p in range(len(PARTS)) if np.any(labels == p)]
    H, W = labels.shape
    best = np.full((H, W), BACKGROUND, np.int8)
    best_n = np.zeros((H, W), np.float32)
    total = np.zeros((H, W), np.float32)
    for p in present:
        n = cv2.filter2D((labels == p).astype(np.float32), -1, kernel,
                         borderType=cv2.BORDER_CONSTANT)
        better = n > best_n + 1e-3
        best[better] = p
        best_n = np.maximum(best_n, n)
        total += n
    return best, total


def fill_nearest(labels: np.ndarray, where: np.ndarray) -> np.ndarray:
    """Give every pixel of `where` (H, W) bool that is unlabelled (-1) in `labels` the label
    of its nearest labelled pixel; pixels outside `where` become -1. Returns (H, W) int8."""
    out = np.where(where, labels, BACKGROUND).astype(np.int8)
    known = labels >= 0
    if not known.any():
        return out
    hole = where & ~known
    if hole.any():
        _, (iy, ix) = ndimage.distance_transform_edt(~known, return_indices=True)
        out[hole] = labels[iy[hole], ix[hole]]
    return out


def refine(rendered: np.ndarray, person_mask: np.ndarray, radius: int = 3) -> np.ndarray:
    """Rendered part labels (H, W) int8 -> labels on exactly the person mask (H, W) bool."""
    rendered = np.where(person_mask, rendered, BACKGROUND)
    voted, count = vote(rendered, radius)
    voted = np.where(count > 0, voted, BACKGROUND)
    return fill_nearest(voted, person_mask)


@dataclass
class Hull:
    """Voxel centres of the visual hull. points: (N, 3) metres; voxel: edge, metres;
    labels: (N,) int8 part of each point after reconciliation; agreement: (N,) float32 share
    of the point's votes its label got."""

    points: np.ndarray
    voxel: float
    labels: np.ndarray
    agreement: np.ndarray


def _pixels(points: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                         np.ndarray]:
    """Rounded pixels (col, row) of points, their depth and whether they land in the image."""
    xy, z = camera.project(points)
    col = np.rint(xy[:, 0]).astype(np.int64)
    row = np.rint(xy[:, 1]).astype(np.int64)
    inside = (z > 0) & (col >= 0) & (col < camera.width) & (row >= 0) & (row < camera.height)
    return col, row, z, inside


def visual_hull(masks: np.ndarray, cameras: list[Camera], lo: np.ndarray, hi: np.ndarray,
                voxel: float) -> np.ndarray:
    """Voxel centres (N, 3) metres in the box [lo, hi] (3,) metres that every view with the
    point in its image sees inside its person mask (masks: (C, H, W) bool; a view whose mask
    is empty lost the person and carves nothing); only voxels with an empty 6-neighbour (the
    hull's surface layer) are returned."""
    axes = [np.arange(a + voxel / 2, b, voxel) for a, b in zip(lo, hi, strict=True)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    shape = grid.shape[:3]
    pts = grid.reshape(-1, 3)
    occ = np.ones(len(pts), bool)
    for mask, cam in zip(masks, cameras, strict=True):
        if not mask.any():
            continue
        col, row, _, inside = _pixels(pts[occ], cam)
        keep = np.ones(len(col), bool)
        keep[inside] = mask[row[inside], col[inside]]
        occ[np.nonzero(occ)[0][~keep]] = False
    occ3 = occ.reshape(shape)
    interior = ndimage.binary_erosion(occ3, structure=ndimage.generate_binary_structure(3, 1),
                                      border_value=0)
    return pts[(occ3 & ~interior).ravel()]


def splat(points: np.ndarray, voxel: float, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Z-buffer of voxel splats: each point covers a square of its projected voxel size.

    Returns (front (H, W) int64 index of the front-most point per pixel, -1 where none;
    visible (N,) bool points that are front-most somewhere)."""
    H, W = camera.height, camera.width
    col, row, z, inside = _pixels(points, camera)
    key = np.full(H * W, np.iinfo(np.int64).max, np.int64)
    idx = np.nonzero(inside)[0]
    if len(idx):
        f = camera.K[0, 0]
        r = int(np.ceil(0.5 * f * voxel / z[idx].min()))
        depth_key = (z[idx].astype(np.float32).view(np.int32).astype(np.int64) << 32) | idx
        for dy in range(-r, r + 1):
            for dx in range(-r, r + 1):
                cc, rr = col[idx] + dx, row[idx] + dy
                ok = (cc >= 0) & (cc < W) & (rr >= 0) & (rr < H)
                np.minimum.at(key, rr[ok] * W + cc[ok], depth_key[ok])
    hit = key != np.iinfo(np.int64).max
    front = np.full(H * W, -1, np.int64)
    front[hit] = key[hit] & 0xFFFFFFFF
    visible = np.zeros(len(points), bool)
    visible[front[hit]] = True
    return front.reshape(H, W), visible


def reconcile(label_maps: np.ndarray, masks: np.ndarray, cameras: list[Camera],
              body_vertices: np.ndarray, body_labels: np.ndarray, voxel: float = 0.015,
              pad: float = 0.15, agreement: float = 0.8) -> tuple[np.ndarray, Hull]:
    """Make per-view labels agree through the visual hull.

    label_maps: (C, H, W) int8 refined labels; masks: (C, H, W) bool person masks;
    body_vertices: (V, 3) metres, the fitted body in this frame; body_labels: (V,) parts.
    voxel, pad: hull voxel edge and box margin around the body, metres; agreement: share of
    its votes a hull label needs to override a view's label.
    Returns the (C, H, W) int8 consistent labels and the labelled hull.
    """
    lo = body_vertices.min(0) - pad
    hi = body_vertices.max(0) + pad
    pts = visual_hull(masks, cameras, lo, hi, voxel)
    if len(pts) == 0:
        return label_maps.copy(), Hull(pts, voxel, np.zeros(0, np.int8), np.zeros(0, np.float32))
    votes = np.zeros((len(pts), len(PARTS)), np.float32)
    _, near = cKDTree(body_vertices).query(pts)
    prior = np.asarray(body_labels, np.int64)[near]
    votes[np.arange(len(pts)), prior] += 0.5
    fronts = []
    for lab, cam in zip(label_maps, cameras, strict=True):
        front, visible = splat(pts, voxel, cam)
        fronts.append(front)
        col, row, _, inside = _pixels(pts, cam)
        sel = np.nonzero(visible & inside)[0]
        lv = lab[row[sel], col[sel]].astype(np.int64)
        ok = lv >= 0
        np.add.at(votes, (sel[ok], lv[ok]), 1.0)
    hull_labels = votes.argmax(1).astype(np.int8)
    share = (votes.max(1) / votes.sum(1)).astype(np.float32)
    strong = np.append(share >= agreement, False)  # index -1 (no voxel) is never strong
    out = np.empty_like(label_maps)
    for c, (lab, mask, front) in enumerate(zip(label_maps, masks, fronts, strict=True)):
        proj = np.append(hull_labels, BACKGROUND)[front]
        out[c] = np.where(mask, np.where(strong[front], proj, lab), BACKGROUND)
    return out, Hull(pts, voxel, hull_labels, share)


def part_masks(vertices: np.ndarray, faces: np.ndarray, vertex_labels: np.ndarray,
               cameras: list[Camera], person_masks: np.ndarray, radius: int = 3,
               voxel: float = 0.015, consistent: bool = True) -> np.ndarray:
    """Sec. 5.1 end to end for one frame.

    vertices: (V, 3) metres, the fitted body; faces: (F, 3); vertex_labels: (V,) parts;
    cameras: C views; person_masks: (C, H, W) bool. Returns (C, H, W) int8 part labels
    (-1 background): rendered, voted and refined per view, then reconciled on the visual
    hull when `consistent`.
    """
    flab = face_parts(faces, vertex_labels)
    refined = np.stack([refine(render_parts(vertices, faces, flab, cam)[0], m, radius)
                        for cam, m in zip(cameras, person_masks, strict=True)])
    if not consistent:
        return refined
    return reconcile(refined, person_masks, cameras, vertices, vertex_labels, voxel)[0]


def part_iou(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(P,) IoU per part of two label maps (any matching shapes); nan for parts in neither."""
    out = np.full(len(PARTS), np.nan)
    for p in range(len(PARTS)):
        a, b = pred == p, truth == p
        union = np.logical_or(a, b).sum()
        if union:
            out[p] = np.logical_and(a, b).sum() / union
    return out
