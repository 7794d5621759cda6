"""Baking a UV texture for an `Avatar` from the frames that saw it.

Each texel of the (S, S) atlas belongs to one triangle of anny's UV layout (found once per
size by rasterizing the mesh in UV space, see `texel_map`). In every used frame the texel's
surface point is posed, projected into the image and given a weight: zero when it is
hidden (its depth behind the frame's depth buffer), seen at a grazing angle (< 15 degrees
between the view ray and the surface), outside the person's mask or close to its border or
to a depth edge of the fitted mesh; else cos^2 of the angle between the view ray and the
surface normal. The texel's colour is the weighted mean of the frames' bilinear samples.
Texels no frame saw are filled by diffusing colour over the mesh (vertex graph) and
interpolating it; finally every texel outside the UV islands is filled, first by
extending the islands' borders a few texels outwards (so bilinear sampling and mipmaps at
seams do not pick up the background) and then by push-pull.

At most `max_views` frames (24 by default) are used, spread evenly over the clip: on a
53-frame turn all 53 views see 0.856 of the atlas against 0.84 for 24, at twice the time.
Colour, weights and accumulation are float32 and vectorised over texels; per view only
the texels of triangles in (or next to) the frame's face buffer are looked at.

Texture convention: an (S, S, 3) uint8 RGB image, rows top to bottom, with anny's v up:
v = 1 is row 0, texel (row, col) centred at u = (col + 0.5) / S, v = 1 - (row + 0.5) / S.
The same image serves glTF, whose TEXCOORD_0 has v down: uv_gltf = (u, 1 - v_anny).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import scipy.sparse as sp

from worker.body.avatar import Avatar
from worker.parallel import map_frames
from worker.render.camera import Camera
from worker.render.raster import rasterize, vertex_normals

MIN_GRAZING_DEG = 15.0  # views closer than this to the tangent plane get no weight
DEPTH_EDGE_M = 0.05  # depth jump (metres) between neighbouring pixels counted as an edge
FILL_PRIOR = 0.02  # weight of the diffused colour mixed into sparsely seen texels

_TEXEL_MAPS: dict[tuple, TexelMap] = {}


@dataclass(frozen=True)
class TexelMap:
    """Which surface point each texel of an (S, S) atlas shows.

    size: S, texels per side. index: (N,) int64 flat texel indices (row * S + col) of the
    N texels whose centre lies inside a UV triangle. face: (N,) int64 triangle per texel.
    bary: (N, 3) float32 barycentrics of the texel centre in its triangle (they apply to
    the triangle's vertices as well as to its UV corners). island: (S, S) bool, the texels
    inside the UV layout.
    """

    size: int
    index: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    island: np.ndarray


def texel_map(uv: np.ndarray, face_uv: np.ndarray, size: int) -> TexelMap:
    """Rasterize the UV layout into an (size, size) atlas (cached per layout and size).

    uv: (U, 2) texture coordinates in [0, 1], v up; face_uv: (F, 3) UV index per corner.
    Texel (row, col) is assigned to the triangle covering the UV point of its centre,
    col = u * S - 0.5, row = (1 - v) * S - 0.5 (the `sample_bilinear` convention).
    """
    uv = np.ascontiguousarray(uv, dtype=np.float64)
    face_uv = np.ascontiguousarray(face_uv, dtype=np.int64)
    key = (int(size), uv.shape, hash(uv.tobytes()), hash(face_uv.tobytes()))
    hit = _TEXEL_MAPS.get(key)
    if hit is not None:
        return hit
    S = int(size)
    pts = np.stack([uv[:, 0] * S - 0.5, (1.0 - uv[:, 1]) * S - 0.5, np.ones(len(uv))], 1)
    # an identity pinhole at the origin maps (x, y, 1) to pixel (x, y): affine barycentrics
    flat = Camera(np.eye(3), np.eye(3), np.zeros(3), S, S)
    frags = rasterize(pts, face_uv, flat)
    island = frags.mask
    index = np.flatnonzero(island.ravel())
    out = TexelMap(S, index, frags.face_id.ravel()[index].astype(np.int64),
                   frags.bary.reshape(-1, 3)[index].astype(np.float32), island)
    if len(_TEXEL_MAPS) >= 4:
        _TEXEL_MAPS.pop(next(iter(_TEXEL_MAPS)))
    _TEXEL_MAPS[key] = out
    return out


@dataclass
class Bake:
    """A baked texture and how well the frames covered it.

    texture: (S, S, 3) uint8 RGB (see the module docstring for the convention).
    weight: (S, S) float32, the summed view weights per texel (0 where no frame saw it;
        each view adds at most 1).
    island: (S, S) bool, texels inside the UV layout.
    views: (M,) int64, the avatar frame indices (0..T-1) that were used.
    wall_s: seconds spent baking.
    """

    texture: np.ndarray
    weight: np.ndarray
    island: np.ndarray
    views: np.ndarray
    wall_s: float

    @property
    def seen_share(self) -> float:
        """Share (0..1) of the UV islands' texels that at least one frame saw."""
        return texels_seen_share(self.weight, self.island)


def texels_seen_share(weight: np.ndarray, island: np.ndarray) -> float:
    """weight: (S, S) per-texel view weights; island: (S, S) bool -> share seen, 0..1."""
    n = int(island.sum())
    return float(((weight > 0) & island).sum() / n) if n else 0.0


def pick_views(num_frames: int, max_views: int, usable: np.ndarray | None = None) -> np.ndarray:
    """Up to max_views frame indices (0..T-1) spread evenly over the usable frames.

    usable: (T,) bool or None (all usable). Returns (M,) int64, increasing.
    """
    idx = np.arange(num_frames) if usable is None else np.flatnonzero(usable)
    if len(idx) <= max_views:
        return idx.astype(np.int64)
    pick = np.unique(np.round(np.linspace(0, len(idx) - 1, max_views)).astype(np.int64))
    return idx[pick].astype(np.int64)


def _valid_pixels(depth: np.ndarray, mask: np.ndarray | None, erode_px: int) -> np.ndarray:
    """(H, W) bool pixels whose colour may be used: inside the (eroded) person mask and the
    rendered silhouette, and at least erode_px from a depth edge of the render.

    depth: (H, W) float32 metres, inf for background; mask: (H, W) uint8 person mask.
    """
    finite = np.isfinite(depth)
    d = np.where(finite, depth, 1e3).astype(np.float32)
    k3 = np.ones((3, 3), np.uint8)
    jump = (cv2.dilate(d, k3) - cv2.erode(d, k3)) > DEPTH_EDGE_M
    ok = finite & ~jump
    if mask is not None:
        ok &= np.asarray(mask) > 0
    if erode_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * erode_px + 1, 2 * erode_px + 1))
        ok = cv2.erode(ok.astype(np.uint8), k) > 0
    return ok


def _bilinear(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples (N, C) float32 of image (H, W, C) at pixel coords x=col, y=row (N,)
    (pixel centres at integers, clamped to the image). Uses cv2.remap, whose weights are
    quantised to 1/32 pixel."""
    H, W = image.shape[:2]
    n = len(x)
    if n == 0:
        return np.zeros((0, image.reshape(H, W, -1).shape[2]), np.float32)
    cols = 4096
    rows = -(-n // cols)
    mx = np.zeros(rows * cols, np.float32)
    my = np.zeros(rows * cols, np.float32)
    mx[:n] = np.clip(x, 0.0, W - 1.0)
    my[:n] = np.clip(y, 0.0, H - 1.0)
    out = cv2.remap(np.asarray(image, np.float32), mx.reshape(rows, cols),
                    my.reshape(rows, cols), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(rows * cols, -1)[:n]


def view_weights(vertices: np.ndarray, faces: np.ndarray, texel_face: np.ndarray,
                 texel_corners: np.ndarray, bary: np.ndarray, camera: Camera,
                 mask: np.ndarray | None,
                 erode_px: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-texel weights of one view and where the texels fall in its image.

    vertices: (V, 3) posed surface, metres; faces: (F, 3); texel_face: (N,) triangle of
    each texel; texel_corners: (N, 3) int32 its vertices (faces[texel_face]); bary: (N, 3)
    float32 texel barycentrics; mask: (H, W) uint8 person mask or
    None. Returns (sel (M,) int64 the texels with a non-zero weight, weight (M,) float32 in
    0..1, x (M,), y (M,) float32 their pixel coordinates). Only texels of triangles next to
    a triangle in the frame's face buffer are looked at; per-vertex projections, depths
    and view cosines are interpolated linearly over each (centimetre-sized) triangle.
    """
    frags = rasterize(vertices, faces, camera)
    F, V = len(faces), len(vertices)
    drawn = np.zeros(F, bool)
    drawn[frags.face_id[frags.mask]] = True
    vis_v = np.zeros(V, bool)
    vis_v[faces[drawn].ravel()] = True
    fv = np.take(vis_v, faces)
    near = fv[:, 0] | fv[:, 1] | fv[:, 2]  # drawn faces and their neighbours (sub-pixel ones)
    cand = np.flatnonzero(np.take(near, texel_face))
    empty = np.zeros(0, np.float32)
    if len(cand) == 0:
        return np.zeros(0, np.int64), empty, empty, empty
    pix, z = camera.project(vertices)
    n = vertex_normals(vertices, faces)
    ray = camera.center[None] - np.asarray(vertices, np.float64)
    cos = np.einsum("vc,vc->v", n, ray) / np.maximum(np.linalg.norm(ray, axis=1), 1e-9)
    attr = np.concatenate([pix, z[:, None], cos[:, None]], 1).astype(np.float32)  # (V, 4)
    # np.take: several times faster than indexing rows with an index array
    corners = np.take(texel_corners, cand, axis=0)
    b = np.take(bary, cand, axis=0)
    t = (b[:, 0:1] * np.take(attr, corners[:, 0], axis=0)
         + b[:, 1:2] * np.take(attr, corners[:, 1], axis=0)
         + b[:, 2:3] * np.take(attr, corners[:, 2], axis=0))  # (M, 4)
    x, y, zt, ct = t[:, 0], t[:, 1], t[:, 2], t[:, 3]
    c_min = np.float32(np.sin(np.radians(MIN_GRAZING_DEG)))
    c_full = np.float32(np.sin(np.radians(MIN_GRAZING_DEG + 10.0)))
    H, W = camera.height, camera.width
    col = np.rint(x).astype(np.int64)
    row = np.rint(y).astype(np.int64)
    keep = ((ct > c_min) & (col >= 0) & (col < W) & (row >= 0) & (row < H) & (zt > 0))
    lin = row * W + col
    # visible: in front of (or on) the depth buffer; the tolerance grows with the pixel's
    # footprint on an oblique surface (one pixel at depth z spans z / f metres)
    f = np.float32(camera.K[0, 0])
    tan = np.sqrt(np.maximum(1.0 - ct ** 2, 0.0)) / np.maximum(ct, c_min)
    tol = 0.01 + 1.5 * (zt / f) * tan
    lin_k = np.where(keep, lin, 0)
    keep &= zt <= frags.depth.ravel()[lin_k] + tol
    keep &= _valid_pixels(frags.depth, mask, erode_px).ravel()[lin_k]
    k = np.flatnonzero(keep)
    ramp = np.clip((ct[k] - c_min) / (c_full - c_min), 0.0, 1.0)
    w = (np.minimum(ct[k], 1.0) ** 2) * ramp
    return cand[k], w.astype(np.float32), x[k], y[k]


def _vertex_adjacency(faces: np.ndarray, num_vertices: int) -> sp.csr_matrix:
    """(V, V) symmetric 0/1 CSR adjacency of the mesh's edges."""
    f = np.asarray(faces, np.int64)
    i = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    j = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    A = sp.csr_matrix((np.ones(len(i), np.float32), (i, j)), shape=(num_vertices,) * 2)
    A.data[:] = 1.0
    return A


def diffuse_vertex_colors(colors: np.ndarray, known: np.ndarray, faces: np.ndarray,
                          max_iter: int = 2000) -> np.ndarray:
    """Fill unknown vertex colours from their known neighbours over the mesh graph.

    colors: (V, C) float32; known: (V,) bool; faces: (F, 3). Each round gives every unknown
    vertex with known neighbours their mean; repeats until all reachable vertices are
    filled, then relaxes the filled ones a little. Vertices not connected to any known one
    get the mean known colour. Returns (V, C) float32.
    """
    V = len(colors)
    out = np.array(colors, np.float32, copy=True)
    known = np.asarray(known, bool).copy()
    if not known.any():
        return out
    A = _vertex_adjacency(faces, V)
    filled = ~known
    for _ in range(max_iter):
        if known.all():
            break
        s = A @ (out * known[:, None])
        c = A @ known.astype(np.float32)
        new = (~known) & (c > 0)
        if not new.any():
            break
        out[new] = s[new] / c[new, None]
        known |= new
    out[~known] = out[known].mean(0)
    deg = np.maximum(np.asarray(A.sum(1)).ravel(), 1.0)[:, None]
    for _ in range(10):  # smooth the filled region only; measured colours stay
        out[filled] = ((A @ out) / deg)[filled]
    return out


def extend_borders(color: np.ndarray, known: np.ndarray,
                   steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Copy each known texel's colour to the unknown texels within `steps` texels of it
    (each takes its nearest known texel, Euclidean): the islands' borders extended outward.
    color: (S, S, C) float32; known: (S, S) bool. Returns (color, known) updated."""
    if steps <= 0 or known.all() or not known.any():
        return color.copy(), known.copy()
    dist, labels = cv2.distanceTransformWithLabels((~known).astype(np.uint8), cv2.DIST_L2,
                                                   cv2.DIST_MASK_5,
                                                   labelType=cv2.DIST_LABEL_PIXEL)
    lut = np.zeros(int(labels.max()) + 1, np.int64)
    lut[labels[known]] = np.flatnonzero(known.ravel())
    grow = (~known) & (dist <= steps)
    out = color.reshape(-1, color.shape[-1]).copy()
    out[np.flatnonzero(grow.ravel())] = out[lut[labels[grow]]]
    return out.reshape(color.shape), known | grow


def push_pull(color: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Fill the unknown texels of color (S, S, C) float32 (known: (S, S) bool) with a smooth
    interpolation of the known ones (push-pull over a 2x pyramid). Known texels stay."""
    levels = [(color * known[..., None], known.astype(np.float32))]
    while min(levels[-1][1].shape) > 1:
        c, w = levels[-1]
        h, wd = w.shape
        h2, w2 = (h + 1) // 2, (wd + 1) // 2
        cp = np.zeros((2 * h2, 2 * w2, c.shape[2]), np.float32)
        wp = np.zeros((2 * h2, 2 * w2), np.float32)
        cp[:h, :wd] = c
        wp[:h, :wd] = w
        levels.append((cp.reshape(h2, 2, w2, 2, -1).sum((1, 3)),
                       wp.reshape(h2, 2, w2, 2).sum((1, 3))))
    c, w = levels[-1]
    est = c / np.maximum(w, 1e-12)[..., None]
    for c, w in reversed(levels[:-1]):
        h, wd = w.shape
        up = cv2.resize(est, (est.shape[1] * 2, est.shape[0] * 2),
                        interpolation=cv2.INTER_LINEAR).reshape(est.shape[0] * 2,
                                                                 est.shape[1] * 2, -1)
        up = up[:h, :wd]
        wn = np.minimum(w, 1.0)[..., None]
        est = wn * (c / np.maximum(w, 1e-12)[..., None]) + (1.0 - wn) * up
    return np.where(known[..., None], color, est).astype(np.float32)


def bake_texture(avatar: Avatar, images: Sequence[np.ndarray], masks: np.ndarray | None,
                 size: int = 1024, max_views: int = 24, found: np.ndarray | None = None,
                 erode_px: int | None = None, gutter_px: int | None = None,
                 progress: Callable[[float], None] | None = None, workers: int = 1) -> Bake:
    """Bake the avatar's texture from its frames.

    images: the sampled frames, (H, W, 3) uint8 RGB each, indexed by
        `avatar.sample_indices`; they must match `avatar.camera`'s size.
    masks: (N, H, W) uint8 person masks indexed the same way (0 background), or None.
    size: texture side S in texels. max_views: at most this many frames are used, spread
        evenly over the usable ones (`found` (N,) bool, frames where the person was found).
    erode_px: pixels trimmed off the mask and depth-edge borders (default ~1/200 of the
        shorter image side, at least 2). gutter_px: texels the UV islands are extended by
        (default S / 128, at least 2). progress: called with 0..1. workers: as
        `bake_shots`'.
    Returns a `Bake`; its texture is (S, S, 3) uint8.
    """
    t0 = time.perf_counter()
    S = int(size)
    cam = avatar.camera
    sample = np.asarray(avatar.sample_indices, np.int64)
    img0 = images[int(sample[0])]
    if img0.shape[:2] != (cam.height, cam.width):
        raise ValueError(f"frames are {img0.shape[1]}x{img0.shape[0]}, the camera is "
                         f"{cam.width}x{cam.height}")
    if erode_px is None:
        erode_px = max(2, round(min(cam.width, cam.height) / 200))
    if gutter_px is None:
        gutter_px = max(2, S // 128)
    usable = None
    if found is not None:
        usable = np.asarray(found, bool)[sample]
    if masks is not None:
        nonempty = np.array([bool(np.any(masks[i])) for i in sample])
        usable = nonempty if usable is None else usable & nonempty
    views = pick_views(avatar.num_frames, max_views, usable)
    shots = [Shot(int(t), images[int(sample[t])],
                  masks[sample[t]] if masks is not None else None, cam) for t in views]
    return bake_shots(avatar, shots, S, erode_px, gutter_px, progress, t0, workers)


@dataclass(frozen=True)
class Shot:
    """One picture of the avatar for baking: frame (0..T-1, the avatar's pose), image
    (H, W, 3) uint8 RGB, mask (H, W) person mask or None, and the camera that took it."""

    frame: int
    image: np.ndarray
    mask: np.ndarray | None
    camera: Camera


def bake_shots(avatar: Avatar, shots: Sequence[Shot], size: int = 1024, erode_px: int = 2,
               gutter_px: int | None = None,
               progress: Callable[[float], None] | None = None,
               t0: float | None = None, workers: int = 1) -> Bake:
    """Bake the texture from any (pose, image, mask, camera) shots, e.g. the same frame seen
    by several calibrated cameras. erode_px: mask / depth-edge trim in pixels; gutter_px:
    texels the UV islands are extended by (default S / 128, at least 2); workers:
    processes sampling views side by side (`worker.parallel.map_frames`; the same
    texture). Returns a `Bake` whose ``views`` are the shots' frames."""
    t0 = time.perf_counter() if t0 is None else t0
    S = int(size)
    if gutter_px is None:
        gutter_px = max(2, S // 128)
    faces = np.asarray(avatar.faces, np.int64)
    tm = texel_map(avatar.uv, avatar.face_uv, S)
    corners = faces[tm.face].astype(np.int32)  # (N, 3) vertex ids
    N = len(tm.index)
    acc = np.zeros((N, 3), np.float32)
    wsum = np.zeros(N, np.float32)

    # each frame posed once (a calibrated capture has a shot per camera of each frame);
    # forked workers inherit them
    posed = {f: avatar.posed(f) for f in dict.fromkeys(shot.frame for shot in shots)}

    def sample(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        shot = shots[k]
        sel, w, x, y = view_weights(posed[shot.frame], faces, tm.face, corners, tm.bary,
                                    shot.camera, shot.mask, erode_px)
        return sel, w, _bilinear(shot.image, x, y) if len(sel) else np.zeros((0, 3))

    # each view is sampled on its own (in `workers` processes); summed here in order
    for sel, w, colour in map_frames(sample, range(len(shots)), workers,
                                     (lambda f: progress(0.9 * f)) if progress else None):
        if len(sel):
            acc[sel] += w[:, None] * colour
            wsum[sel] += w

    # colour for what no frame saw (and a prior for what few saw): diffuse over the mesh
    V = len(avatar.rest_vertices)
    seen = wsum > 0
    vw = np.zeros(V, np.float64)
    vc = np.zeros((V, 3), np.float64)
    if seen.any():
        cs, bs, ws = corners[seen], tm.bary[seen].astype(np.float64), wsum[seen]
        mean = acc[seen] / ws[:, None]
        for j in range(3):
            bw = bs[:, j] * ws
            vw += np.bincount(cs[:, j], weights=bw, minlength=V)
            for c in range(3):
                vc[:, c] += np.bincount(cs[:, j], weights=bw * mean[:, c], minlength=V)
    known = vw > 1e-3
    vcol = np.where(known[:, None], vc / np.maximum(vw, 1e-12)[:, None], 0.0).astype(np.float32)
    if known.any():
        vcol = diffuse_vertex_colors(vcol, known, faces)
    else:
        vcol[:] = 128.0
    fill = np.einsum("nk,nkc->nc", tm.bary, vcol[corners])
    texel = (acc + FILL_PRIOR * fill) / (wsum + FILL_PRIOR)[:, None]

    img = np.zeros((S * S, 3), np.float32)
    img[tm.index] = texel
    img = img.reshape(S, S, 3)
    img, grown = extend_borders(img, tm.island, gutter_px)
    img = push_pull(img, grown)
    weight = np.zeros(S * S, np.float32)
    weight[tm.index] = wsum
    if progress is not None:
        progress(1.0)
    tex = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return Bake(tex, weight.reshape(S, S), tm.island.copy(),
                np.array([sh.frame for sh in shots], np.int64), time.perf_counter() - t0)


def texture_coverage(avatar: Avatar, masks: np.ndarray | None, size: int = 256,
                     max_views: int = 24, found: np.ndarray | None = None,
                     erode_px: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-texel coverage of the avatar's UV atlas by its frames, without colours.

    masks: (N, H, W) uint8 person masks indexed by `avatar.sample_indices` or None;
    size: atlas side S (coverage changes little with S, so a small one is cheap).
    Returns (weight (S, S) float32 summed view weights, island (S, S) bool); pass them to
    `texels_seen_share` for the share of texels seen.
    """
    cam = avatar.camera
    sample = np.asarray(avatar.sample_indices, np.int64)
    if erode_px is None:
        erode_px = max(2, round(min(cam.width, cam.height) / 200))
    usable = None if found is None else np.asarray(found, bool)[sample]
    views = pick_views(avatar.num_frames, max_views, usable)
    faces = np.asarray(avatar.faces, np.int64)
    tm = texel_map(avatar.uv, avatar.face_uv, size)
    corners = faces[tm.face].astype(np.int32)
    wsum = np.zeros(len(tm.index), np.float32)
    for t in views:
        m = masks[sample[t]] if masks is not None else None
        sel, w, _, _ = view_weights(avatar.posed(int(t)), faces, tm.face, corners, tm.bary,
                                    cam, m, erode_px)
        wsum[sel] += w
    weight = np.zeros(size * size, np.float32)
    weight[tm.index] = wsum
    return weight.reshape(size, size), tm.island.copy()
