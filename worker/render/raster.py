"""A vectorised software rasterizer (numpy) with a z-buffer and shading helpers.

Coverage follows the OpenCV pixel convention of `camera.py`: pixel (col, row) is covered by
a triangle when its centre point (col, row) lies inside the projected triangle. Pixel centres
exactly on an edge go to one triangle only (a top-left style tie rule evaluated in a canonical
edge order), so a closed mesh covers each pixel of its silhouette exactly once, without
cracks or double coverage. Both windings are drawn unless `cull_backfaces` is set.

Depth is z in camera coordinates (metres along the optical axis, not ray length),
interpolated perspective-correctly, as are the barycentric coordinates. Triangles with a
vertex closer than `near` (or behind the camera) are dropped, not clipped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from worker.render.camera import Camera

_MAX_PAIRS = 1 << 22  # candidate (triangle, pixel) pairs processed at once
# the per-triangle edge data `_edge_values` takes. The hot gathers use np.take: on numpy
# 2.4 it is 1.3x (1-D) to 4x ((N, 3) rows) faster than indexing with an index array
_EDGE_KEYS = ("ax", "ay", "dx", "dy", "sign")


@dataclass(frozen=True)
class Fragments:
    """Per-pixel rasterization result.

    depth: (H, W) float32 z-depth, metres; inf where no triangle covers the pixel.
    face_id: (H, W) int32 triangle index into `faces`; -1 for background.
    bary: (H, W, 3) float32 perspective-correct barycentrics of the triangle's corners;
        zeros for background.
    """

    depth: np.ndarray
    face_id: np.ndarray
    bary: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool, True where a triangle covers the pixel."""
        return self.face_id >= 0


def _edge_setup(xc: tuple[np.ndarray, ...], yc: tuple[np.ndarray, ...], faces: np.ndarray
                ) -> tuple[np.ndarray, ...]:
    """Per-triangle edge data in a canonical vertex order.

    xc, yc: each corner's pixel column / row (three (F,) float64 arrays); faces: (F, 3)
    int64. Edge k is opposite corner k and runs from corner k+1 to corner k+2. Returns
    (ax, ay, dx, dy, sign) each (F, 3) and the signed double area (F,). `sign` makes the
    edge function computed from the lower-index endpoint equal the one of the triangle's
    own edge order; shared edges are thus evaluated bitwise identically by both
    neighbours.
    """
    cols: list[list[np.ndarray]] = [[], [], [], [], []]
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        swap = faces[:, i] > faces[:, j]
        ax, ay = np.where(swap, xc[j], xc[i]), np.where(swap, yc[j], yc[i])
        bx, by = np.where(swap, xc[i], xc[j]), np.where(swap, yc[i], yc[j])
        for c, v in zip(cols, (ax, ay, bx - ax, by - ay, np.where(swap, -1.0, 1.0)),
                        strict=True):
            c.append(v)
    area2 = (xc[1] - xc[0]) * (yc[2] - yc[0]) - (yc[1] - yc[0]) * (xc[2] - xc[0])
    return (*(np.stack(c, 1) for c in cols), area2)


def _edge_values(px: np.ndarray, py: np.ndarray, ax: np.ndarray, ay: np.ndarray,
                 dx: np.ndarray, dy: np.ndarray, sign: np.ndarray) -> np.ndarray:
    """Edge functions (N, 3) at points (N,) for gathered edge data (N, 3)."""
    return sign * (dx * (py[:, None] - ay) - dy * (px[:, None] - ax))


def _sum3(a: np.ndarray) -> np.ndarray:
    """a (N, 3) summed over its rows' three entries (N,), in the order numpy's sum takes
    them, without numpy's slow reduction along a short axis."""
    return a[:, 0] + a[:, 1] + a[:, 2]


def _setup(vertices: np.ndarray, faces: np.ndarray, camera: Camera, cull_backfaces: bool,
           near: float) -> dict | None:
    """The drawn triangles `tri` (N,) (ids into faces) with their edge data and pixel
    bounding boxes, indexed 0..N-1 (None when nothing is drawn). Reductions over a
    triangle's three corners or edges are written out column by column: numpy's reduce
    along an axis of length 3 was most of the rasterizer's time."""
    H, W = camera.height, camera.width
    xy, z = camera.project(np.asarray(vertices, dtype=np.float64).reshape(-1, 3))
    if len(faces) == 0:
        return None
    ok_v = (z > near) & np.isfinite(xy[:, 0]) & np.isfinite(xy[:, 1])
    x = np.where(ok_v, xy[:, 0], 0.0)
    y = np.where(ok_v, xy[:, 1], 0.0)
    f0, f1, f2 = faces[:, 0], faces[:, 1], faces[:, 2]
    x0, x1, x2 = np.take(x, f0), np.take(x, f1), np.take(x, f2)
    y0, y1, y2 = np.take(y, f0), np.take(y, f1), np.take(y, f2)
    area2 = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
    keep = np.take(ok_v, f0) & np.take(ok_v, f1) & np.take(ok_v, f2) & (area2 != 0)
    if cull_backfaces:
        # Outward (right-hand) normal towards the camera <=> clockwise on screen with y down
        # <=> negative area2 in (col, row) coordinates.
        keep &= area2 < 0
    cand = np.nonzero(keep)[0]
    xc = tuple(np.take(c, cand) for c in (x0, x1, x2))
    yc = tuple(np.take(c, cand) for c in (y0, y1, y2))
    xmin = np.ceil(np.minimum(np.minimum(xc[0], xc[1]), xc[2])).clip(0, W)
    xmax = np.floor(np.maximum(np.maximum(xc[0], xc[1]), xc[2])).clip(-1, W - 1)
    ymin = np.ceil(np.minimum(np.minimum(yc[0], yc[1]), yc[2])).clip(0, H)
    ymax = np.floor(np.maximum(np.maximum(yc[0], yc[1]), yc[2])).clip(-1, H - 1)
    bw = (xmax - xmin + 1).astype(np.int64)
    bh = (ymax - ymin + 1).astype(np.int64)
    sel = np.nonzero((bw > 0) & (bh > 0))[0]
    tri = np.take(cand, sel)
    ax, ay, dx, dy, sign, area2 = _edge_setup(tuple(np.take(c, sel) for c in xc),
                                              tuple(np.take(c, sel) for c in yc),
                                              np.take(faces, tri, axis=0))
    orient = np.sign(area2)
    # Tie rule on the edge direction after normalising the winding (antisymmetric, so two
    # triangles on either side of a shared edge never both own a centre lying on it).
    s2 = sign * orient[:, None]
    ndx, ndy = dx * s2, dy * s2
    tie = (ndy > 0) | ((ndy == 0) & (ndx < 0))
    bw, bh = np.take(bw, sel), np.take(bh, sel)
    return {"z": z.astype(np.float64), "ax": ax, "ay": ay, "dx": dx, "dy": dy,
            "sign": sign, "orient": orient, "tie": tie, "tri": tri, "bw": bw,
            "counts": bw * bh, "bh": bh, "xmin": np.take(xmin, sel).astype(np.int64),
            "xmax": np.take(xmax, sel).astype(np.int64),
            "ymin": np.take(ymin, sel).astype(np.int64),
            # per edge (3, N), for the row spans: crossing data, which side it bounds
            "edges": (ax.T.copy(), ay.T.copy(), dx.T.copy(),
                      np.where(dy == 0, 1.0, dy).T.copy(), tie.T.copy(),
                      (-s2 * dy).T.copy(), (s2 * dx).T.copy(), (dy == 0).T.copy())}


def _spans(s: dict, first: int, stop: int) -> tuple[np.ndarray, ...]:
    """The covered pixels of drawn triangles first..stop-1, row by row: local triangle
    ids (N,), pixel columns and rows (N,). Each edge's crossing of a pixel row,
    c = ax + dx (y - ay) / dy, is computed from its canonical endpoints alone, so both
    triangles on a shared edge split that row at the same c and a pixel centre on it goes
    to the one the tie rule names: no cracks, no double coverage."""
    bh = s["bh"][first:stop]
    r = int(bh.sum())
    f = first + np.repeat(np.arange(stop - first), bh)
    yi = (np.take(s["ymin"], f) + np.arange(r, dtype=np.int64)
          - np.repeat(np.cumsum(bh) - bh, bh))
    y = yi.astype(np.float64)
    x0 = np.take(s["xmin"], f).astype(np.float64)
    x1 = np.take(s["xmax"], f).astype(np.float64)
    ok = np.ones(r, bool)
    ax, ay, dx, dy1, tie, q, g_dx, flat = s["edges"]
    for k in range(3):
        t = np.take(tie[k], f)
        dyk = y - np.take(ay[k], f)
        c = np.take(ax[k], f) + np.take(dx[k], f) * dyk / np.take(dy1[k], f)
        qk = np.take(q[k], f)
        # q > 0: the edge bounds the row on the left (x > c), q < 0 on the right
        x0 = np.maximum(x0, np.where(qk > 0, np.where(t, np.ceil(c), np.floor(c) + 1), x0))
        x1 = np.minimum(x1, np.where(qk < 0, np.where(t, np.floor(c), np.ceil(c) - 1), x1))
        # a horizontal edge keeps or drops the whole row
        g = np.take(g_dx[k], f) * dyk
        ok &= ~np.take(flat[k], f) | (g > 0) | ((g == 0) & t)
    n = np.where(ok, x1 - x0 + 1, 0).clip(0).astype(np.int64)
    start = np.where(n > 0, x0, 0).astype(np.int64)  # (empty rows' bounds may be +-inf)
    f_px = np.repeat(f, n)
    px = (np.repeat(start, n) + np.arange(int(n.sum()), dtype=np.int64)
          - np.repeat(np.cumsum(n) - n, n))
    return f_px, px, np.repeat(yi, n)


def _covered(s: dict, edges: bool = True):
    """Yield, chunk by chunk, the covered (triangle, pixel) pairs: local triangle ids
    (N,) (into s["tri"]), pixel columns and rows (N,) and, with `edges`, the edge values
    (N, 3) (else None)."""
    counts, cum = s["counts"], np.cumsum(s["counts"])
    start = 0
    while start < len(counts):
        base = cum[start - 1] if start > 0 else 0
        stop = int(np.searchsorted(cum, base + _MAX_PAIRS, side="right"))
        stop = max(stop, start + 1)
        f, px, py = _spans(s, start, stop)
        e = _edge_values(px.astype(np.float64), py.astype(np.float64),
                         *(np.take(s[k], f, axis=0) for k in _EDGE_KEYS)) if edges else None
        yield f, px, py, e
        start = stop


def rasterize(vertices: np.ndarray, faces: np.ndarray, camera: Camera,
              cull_backfaces: bool = False, near: float = 1e-3) -> Fragments:
    """Rasterize a triangle mesh into per-pixel depth, triangle id and barycentrics.

    vertices: (V, 3) world coordinates, metres. faces: (F, 3) integer vertex indices.
    camera: the viewing `Camera` (image size taken from it). cull_backfaces: keep only
    triangles whose right-hand-rule normal points towards the camera.
    near: minimum z-depth in metres a triangle's corners must have to be drawn.
    """
    H, W = camera.height, camera.width
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    depth_buf = np.full(H * W, np.inf, dtype=np.float32)
    fid_buf = np.full(H * W, -1, dtype=np.int32)
    s = _setup(vertices, faces, camera, cull_backfaces, near)
    if s is None or len(s["tri"]) == 0:
        return Fragments(depth_buf.reshape(H, W), fid_buf.reshape(H, W),
                         np.zeros((H, W, 3), np.float32))
    zf = s["z"]
    tf = faces[s["tri"]]
    # the z-buffer covers the drawn triangles' box only (most of a frame is background)
    bx0, by0 = int(s["xmin"].min()), int(s["ymin"].min())
    bw = int(s["xmax"].max()) - bx0 + 1
    bh = int((s["ymin"] + s["bh"]).max()) - by0
    key_buf = np.full(bh * bw, np.iinfo(np.int64).max, dtype=np.int64)
    for f, px, py, e in _covered(s):
        b = e / _sum3(e)[:, None]
        d = (1.0 / _sum3(b / np.take(zf, np.take(tf, f, axis=0)))).astype(np.float32)
        key = (d.view(np.int32).astype(np.int64) << 32) | f.astype(np.int64)
        np.minimum.at(key_buf, (py - by0) * bw + (px - bx0), key)

    box = np.nonzero(key_buf != np.iinfo(np.int64).max)[0]
    won = key_buf[box]
    local = (won & 0xFFFFFFFF).astype(np.int64)
    py, px = np.divmod(box, bw)
    py += by0
    px += bx0
    idx = py * W + px
    fid_buf[idx] = s["tri"][local].astype(np.int32)
    depth_buf[idx] = (won >> 32).astype(np.int32).view(np.float32)

    bary = np.zeros((H * W, 3), dtype=np.float32)
    if len(idx):
        f = local
        e = _edge_values(px.astype(np.float64), py.astype(np.float64),
                         *(np.take(s[k], f, axis=0) for k in _EDGE_KEYS))
        b = e / _sum3(e)[:, None]
        wz = b / np.take(zf, np.take(tf, f, axis=0))
        bary[idx] = (wz / _sum3(wz)[:, None]).astype(np.float32)
    return Fragments(depth_buf.reshape(H, W), fid_buf.reshape(H, W), bary.reshape(H, W, 3))


def coverage(vertices: np.ndarray, faces: np.ndarray, camera: Camera, closed: bool = False,
             near: float = 1e-3) -> np.ndarray:
    """(H, W) int32: for each pixel the id of a triangle covering it (-1: none), without
    a depth test: which covering triangle is unspecified. The silhouette (`>= 0`) is the
    one `rasterize` gives, at a fraction of the cost (no depth, no barycentrics). For
    silhouettes and their boundary, where depth order does not matter.
    vertices: (V, 3) metres, world; faces: (F, 3). closed: the mesh is closed (anny's
    body is): only the triangles facing the camera are drawn, about half, since every
    pixel the mesh covers is covered by one of them."""
    H, W = camera.height, camera.width
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    fid = np.full(H * W, -1, dtype=np.int32)
    s = _setup(vertices, faces, camera, closed, near)
    if s is not None:
        for f, px, py, _ in _covered(s, edges=False):
            fid[py * W + px] = np.take(s["tri"], f)
    return fid.reshape(H, W)


def silhouette(frags: Fragments) -> np.ndarray:
    """(H, W) bool mask of covered pixels."""
    return frags.mask


def interpolate(frags: Fragments, corner_values: np.ndarray,
                background: float = 0.0) -> np.ndarray:
    """Interpolate per-corner attributes.

    corner_values: (F, 3, C) values at each triangle's three corners.
    Returns (H, W, C) float32; `background` where no triangle covers the pixel.
    """
    corner_values = np.asarray(corner_values)
    H, W = frags.face_id.shape
    C = corner_values.shape[-1]
    out = np.full((H, W, C), background, dtype=np.float32)
    m = frags.mask
    vals = corner_values[frags.face_id[m]].astype(np.float32)  # (N, 3, C)
    out[m] = np.einsum("nk,nkc->nc", frags.bary[m], vals)
    return out


def interpolate_vertex(frags: Fragments, faces: np.ndarray, vertex_values: np.ndarray,
                       background: float = 0.0) -> np.ndarray:
    """Interpolate per-vertex attributes (V, C) over faces (F, 3) -> (H, W, C) float32."""
    vertex_values = np.asarray(vertex_values)
    if vertex_values.ndim == 1:
        vertex_values = vertex_values[:, None]
    return interpolate(frags, vertex_values[np.asarray(faces)], background)


def sample_bilinear(texture: np.ndarray, uv: np.ndarray, v_up: bool = True) -> np.ndarray:
    """Bilinear texture lookup with clamp-to-edge.

    texture: (Ht, Wt, C) or (Ht, Wt) any numeric dtype. uv: (N, 2) texture coordinates in
    [0, 1]; u runs left to right; v runs bottom to top when `v_up` (OpenGL / anny / Blender
    convention) else top to bottom (glTF convention). Texel centres sit at (i + 0.5) / size.
    Returns (N, C) float32.
    """
    tex = np.asarray(texture)
    if tex.ndim == 2:
        tex = tex[..., None]
    Ht, Wt = tex.shape[:2]
    uv = np.asarray(uv, dtype=np.float64)
    col = uv[:, 0] * Wt - 0.5
    vv = (1.0 - uv[:, 1]) if v_up else uv[:, 1]
    row = vv * Ht - 0.5
    c0 = np.floor(col)
    r0 = np.floor(row)
    fc = (col - c0)[:, None]
    fr = (row - r0)[:, None]
    c0i = c0.astype(np.int64)
    r0i = r0.astype(np.int64)
    c1i = np.clip(c0i + 1, 0, Wt - 1)
    r1i = np.clip(r0i + 1, 0, Ht - 1)
    c0i = np.clip(c0i, 0, Wt - 1)
    r0i = np.clip(r0i, 0, Ht - 1)
    t = tex.astype(np.float32)
    top = t[r0i, c0i] * (1 - fc) + t[r0i, c1i] * fc
    bot = t[r1i, c0i] * (1 - fc) + t[r1i, c1i] * fc
    return (top * (1 - fr) + bot * fr).astype(np.float32)


def shade_texture(frags: Fragments, corner_uv: np.ndarray, texture: np.ndarray,
                  v_up: bool = True, background: float = 0.0) -> np.ndarray:
    """Textured colour image.

    corner_uv: (F, 3, 2) texture coordinates of each triangle corner (for anny:
    `texture_coordinates[face_texture_coordinate_indices]`). texture: (Ht, Wt, C).
    Returns (H, W, C) float32 in the texture's value range; `background` elsewhere.
    """
    uv = interpolate(frags, corner_uv)
    m = frags.mask
    tex = np.asarray(texture)
    C = 1 if tex.ndim == 2 else tex.shape[2]
    out = np.full(frags.face_id.shape + (C,), background, dtype=np.float32)
    out[m] = sample_bilinear(tex, uv[m], v_up=v_up)
    return out


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit right-hand-rule normals (F, 3) float64 of triangles (zero for degenerate ones)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3) float64 (right-hand rule winding)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    a, b, c = (np.take(v, f[:, k], axis=0) for k in range(3))  # (`_EDGE_KEYS`: np.take)
    fn = np.cross(b - a, c - a)  # length = 2 * area
    corner = f.T.ravel()  # every face once per corner
    n = np.stack([np.bincount(corner, np.tile(fn[:, c], 3), minlength=len(v))
                  for c in range(3)], 1)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def world_positions(frags: Fragments, camera: Camera) -> np.ndarray:
    """World coordinates (H, W, 3) float64 metres of each covered pixel's surface point (nan
    for background)."""
    H, W = frags.face_id.shape
    rows, cols = np.mgrid[0:H, 0:W]
    pix = np.stack([cols, rows], axis=-1).astype(np.float64)
    d = np.where(frags.mask, frags.depth, np.nan).astype(np.float64)
    return camera.unproject(pix, d)


def lambert(frags: Fragments, normals: np.ndarray, camera: Camera,
            light_dir: np.ndarray, ambient: float = 0.3, two_sided: bool = True) -> np.ndarray:
    """Lambertian intensity (H, W) float32 in [0, 1] (0 for background).

    normals: (H, W, 3) interpolated world normals (need not be unit). light_dir: (3,) world
    direction from the surface *towards* the light (a distant light). ambient: share of the
    light that does not depend on orientation. two_sided: flip normals facing away from the
    camera first (sheets, open garments). Only the covered pixels are shaded (`lambert_at`).
    """
    m = frags.mask
    view = None
    if two_sided:
        rows, cols = np.nonzero(m)
        pix = np.stack([cols, rows], axis=-1).astype(np.float64)
        view = camera.center - camera.unproject(pix, frags.depth[m].astype(np.float64))
    out = np.zeros(m.shape, np.float32)
    out[m] = lambert_at(np.asarray(normals)[m], light_dir, ambient, view)
    return out


def lambert_at(normals: np.ndarray, light_dir: np.ndarray, ambient: float = 0.3,
               view: np.ndarray | None = None) -> np.ndarray:
    """Lambertian intensity (N,) float32 in [0, 1] of surface points with normals (N, 3)
    (need not be unit); light_dir: (3,) world direction towards a distant light; view:
    (N, 3) directions from each point towards the camera, to flip the normals facing away
    from it (two-sided surfaces), or None."""
    n = np.asarray(normals, dtype=np.float64)
    n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    if view is not None:
        flip = np.einsum("nc,nc->n", n, view) < 0
        n = np.where(flip[:, None], -n, n)
    light = np.asarray(light_dir, dtype=np.float64)
    light = light / np.linalg.norm(light)
    diffuse = np.clip(n @ light, 0.0, 1.0)
    return (ambient + (1.0 - ambient) * diffuse).astype(np.float32)


def shade_vertex_colors(frags: Fragments, faces: np.ndarray, colors: np.ndarray,
                        vertices: np.ndarray | None = None, camera: Camera | None = None,
                        light_dir: np.ndarray | None = None, ambient: float = 0.3) -> np.ndarray:
    """Per-vertex colour image (H, W, C) float32, optionally Lambert-lit.

    colors: (V, C) per-vertex colours in any range. When `vertices` (V, 3) metres, `camera`
    and `light_dir` (3,) are given, the colours are multiplied by `lambert` with
    interpolated vertex normals.
    """
    img = interpolate_vertex(frags, faces, colors)
    if light_dir is not None:
        if vertices is None or camera is None:
            raise ValueError("lighting needs vertices and camera")
        n = interpolate_vertex(frags, faces, vertex_normals(vertices, faces))
        img = img * lambert(frags, n, camera, light_dir, ambient)[..., None]
    return img


def composite(foreground: np.ndarray, mask: np.ndarray, background: np.ndarray) -> np.ndarray:
    """Paste foreground (H, W, C) over background (H, W, C) where mask (H, W) is True."""
    return np.where(np.asarray(mask)[..., None], foreground, background)
