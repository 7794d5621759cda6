"""Semantic-driven shape deformation (seed 002, Sec. 5.2) with an embedded deformation graph.

The graph (Sumner et al. 2007): nodes are body vertices picked by farthest-point sampling at
a spacing (distances on the rest mesh, where anny's A-pose keeps limbs apart); every vertex is
blended from its k nearest nodes of its own or a touching part (`worker.body.parts.adjacency`, so a
thigh never follows the other thigh), weights (1 - d / d_max)^2. Node j carries an affine map
A_j = I + E_j and a translation t_j; a vertex moves to

    v' = v + sum_k w_k (E_k (v - g_k) + t_k)        (zero parameters: the identity),

which is linear in the parameters: v' = v + B x with a sparse B (3V, 12N).

Energy, all residuals in metres (pixel residuals times depth / focal length):
- semantic silhouette alignment, E_s (paper eq. 7): per fit view, the vertices on the
  rendered silhouette of their part, matched to the closest contour pixel of the same part in
  the target part mask whose 2D normal agrees with the projected vertex normal; residual
  n_target . (projection - target). Inner-boundary vertices (whose contour pixels border
  another part at a similar depth: a seam between parts, not a silhouette) are excluded;
  on the target side a part's border with a touching part (a possible seam) is no target.
- smoothness, E_r (eq. 8-9): E_j (g_k - g_j) + t_j - t_k for graph neighbours, weighted
  exp(-|g_j - g_k|^2 / 2 sigma^2), sigma the spacing, times 3 on hands and 5 on the head
  (`worker.body.parts.REGULARISATION`);
- rigidity (Sumner's E_rot): columns of A_j orthonormal, weighted with the smoothness;
- sliding (ours, `tangent_rows`): node translations along the surface, weight lambda_t. The
  paper has no such term; without it silhouettes leave sliding free and whole regions
  drift along themselves (measured on the synthetic test body, 80 -> 40 mm levels: vertex
  error against the true clothed surface 10.2 mm mean / 108 mm max without, 3.6 / 34 mm
  with lambda_t = 1000, point-to-surface 2.81 -> 2.05 mm, held-out IoU 0.945 -> 0.967).
Coarse to fine: spacing 80 -> 40 -> 20 mm, lambda_m 20 -> 80, lambda_r 10 -> 0.8 (geometric in
between; `worker.clothing.shape_matching` ends lambda_r at 5, measured better), each level a few
Gauss-Newton steps with an explicit sparse Jacobian and a damped normal-equation solve
(correspondences re-found every step).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial import cKDTree

from worker.body.parts import BACKGROUND, PARTS, face_parts, regularisation
from worker.render.camera import Camera
from worker.render.raster import rasterize, vertex_normals

NODE_PARAMS = 12  # E (3x3, row-major) then t (3)


@dataclass
class Graph:
    """An embedded deformation graph over a mesh.

    node_vertex: (N,) int64 vertex each node sits on; nodes: (N, 3) float64 metres, node
    positions in the frame being deformed; node_parts: (N,) int64.
    vertex_nodes, vertex_weights: (V, k) int64 / float64 influences (rows sum to 1).
    edges: (E, 2) int64 node pairs (both directions); edge_weights: (E,) float64.
    spacing: metres between nodes.
    """

    node_vertex: np.ndarray
    nodes: np.ndarray
    node_parts: np.ndarray
    vertex_nodes: np.ndarray
    vertex_weights: np.ndarray
    edges: np.ndarray
    edge_weights: np.ndarray
    spacing: float

    @property
    def num_nodes(self) -> int:
        return len(self.nodes)


def farthest_points(points: np.ndarray, spacing: float, start: int = 0) -> np.ndarray:
    """Farthest-point sampling until every point is within `spacing` (metres) of a pick.

    points: (V, 3). Returns (N,) int64 indices in pick order."""
    picks = [start]
    dist = np.linalg.norm(points - points[start], axis=1)
    while True:
        i = int(dist.argmax())
        if dist[i] < spacing:
            break
        picks.append(i)
        dist = np.minimum(dist, np.linalg.norm(points - points[i], axis=1))
    return np.asarray(picks, np.int64)


def build_graph(vertices: np.ndarray, rest: np.ndarray, labels: np.ndarray,
                adjacency: np.ndarray, spacing: float, k: int = 4) -> Graph:
    """The graph at one spacing.

    vertices: (V, 3) metres, the surface to deform (node positions are taken from it);
    rest: (V, 3) the same mesh in its rest pose (sampling and influence distances); labels:
    (V,) parts; adjacency: (P, P) bool touching parts; spacing: metres; k: nodes per vertex.
    """
    rest = np.asarray(rest, np.float64)
    labels = np.asarray(labels, np.int64)
    nv = farthest_points(rest, spacing)
    nparts = labels[nv]
    tree = cKDTree(rest[nv])
    q = min(len(nv), 6 * k + 1)
    d, idx = tree.query(rest, q)
    d, idx = d.reshape(len(rest), q), idx.reshape(len(rest), q)
    ok = adjacency[labels[:, None], nparts[idx]]
    ok[:, 0] |= ~ok.any(1)  # a vertex with no allowed node keeps its nearest
    # first k + 1 allowed nodes per vertex (the (k+1)-th gives d_max)
    order = np.argsort(~ok, axis=1, kind="stable")
    rows = np.arange(len(rest))[:, None]
    idx, d, ok = idx[rows, order], d[rows, order], ok[rows, order]
    kk = min(k, q - 1) if q > 1 else 1
    have = ok[:, :kk + 1].sum(1)
    dmax = np.where(have > kk, d[:, min(kk, q - 1)], d[:, :kk].max(1) * 1.5 + 1e-9)
    w = np.clip(1.0 - d[:, :kk] / dmax[:, None], 0.0, None) ** 2 * ok[:, :kk]
    w[:, 0] += (w.sum(1) <= 1e-12)  # degenerate: all weight on the nearest
    w /= w.sum(1, keepdims=True)
    vn = idx[:, :kk]
    # edges: nodes that share a vertex
    pairs = np.concatenate([np.stack([vn[:, a], vn[:, b]], 1)
                            for a in range(kk) for b in range(kk) if a != b])
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    key = np.unique(pairs[:, 0] * len(nv) + pairs[:, 1])
    pairs = np.stack([key // len(nv), key % len(nv)], 1)
    nodes = np.asarray(vertices, np.float64)[nv]
    dd = np.linalg.norm(rest[nv][pairs[:, 0]] - rest[nv][pairs[:, 1]], axis=1)
    ew = np.exp(-dd ** 2 / (2 * spacing ** 2))
    return Graph(nv, nodes, nparts, vn.astype(np.int64), w, pairs.astype(np.int64), ew,
                 float(spacing))


def blend_matrix(graph: Graph, vertices: np.ndarray) -> sp.csr_matrix:
    """B (3V, 12N): displacement of the vertices (V, 3) metres = B @ params.ravel()."""
    V, k = graph.vertex_nodes.shape
    d = np.asarray(vertices, np.float64)[:, None, :] - graph.nodes[graph.vertex_nodes]  # V,k,3
    w = graph.vertex_weights
    rows, cols, vals = [], [], []
    vi = np.arange(V)
    for a in range(3):
        r = np.repeat(3 * vi + a, k)
        j = graph.vertex_nodes.ravel()
        for b in range(3):
            rows.append(r)
            cols.append(NODE_PARAMS * j + 3 * a + b)
            vals.append((w * d[..., b]).ravel())
        rows.append(r)
        cols.append(NODE_PARAMS * j + 9 + a)
        vals.append(w.ravel())
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(3 * V, NODE_PARAMS * graph.num_nodes))


def deform(graph: Graph, params: np.ndarray, vertices: np.ndarray,
           blend: sp.csr_matrix | None = None) -> np.ndarray:
    """Deformed vertices (V, 3) metres; params (N, 12) (zeros: the identity)."""
    B = blend_matrix(graph, vertices) if blend is None else blend
    return np.asarray(vertices, np.float64) + (B @ np.ravel(params)).reshape(-1, 3)


# --------------------------------------------------------------------------- correspondences


@dataclass
class Matches:
    """Silhouette correspondences in one view. vertex: (M,) int64; target: (M, 2) px;
    normal: (M, 2) unit target contour normals; scale: (M,) metres per pixel at the vertex."""

    vertex: np.ndarray
    target: np.ndarray
    normal: np.ndarray
    scale: np.ndarray
    inner: int = 0  # boundary vertices left out as inner (between two parts)


_SHIFTS = ((0, 1), (0, -1), (1, 0), (-1, 0))


def _shift(a: np.ndarray, dy: int, dx: int, fill) -> np.ndarray:
    """a shifted so out[y, x] = a[y + dy, x + dx] (fill outside)."""
    out = np.full_like(a, fill)
    H, W = a.shape
    ys, yd = (slice(dy, H), slice(0, H - dy)) if dy >= 0 else (slice(0, H + dy), slice(-dy, H))
    xs, xd = (slice(dx, W), slice(0, W - dx)) if dx >= 0 else (slice(0, W + dx), slice(-dx, W))
    out[yd, xd] = a[ys, xs]
    return out


def contour_normals(labels: np.ndarray, adjacency: np.ndarray | None = None
                    ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per part: contour pixels (n, 2) (col, row) of its region in a label map (H, W) and
    their outward unit normals (n, 2), from the gradient of the smoothed region.

    With `adjacency` (P, P) bool, a region's border with a touching part is left out: seams
    lie only between touching parts, so such a border may be one, while a border with the
    background or with a part it does not touch (a hand over the torso) is a silhouette."""
    pts, nrm = [], []
    for p in range(len(PARTS)):
        reg = labels == p
        if not reg.any():
            pts.append(np.zeros((0, 2)))
            nrm.append(np.zeros((0, 2)))
            continue
        edge = np.zeros_like(reg)
        for dy, dx in _SHIFTS:
            nl = _shift(labels, dy, dx, BACKGROUND)
            side = nl != p
            if adjacency is not None:
                side &= (nl < 0) | ~adjacency[p][np.maximum(nl, 0)]
            edge |= reg & side
        ys, xs = np.nonzero(edge)
        sm = cv2.GaussianBlur(reg.astype(np.float32), (0, 0), 1.5)
        gx = cv2.Sobel(sm, cv2.CV_32F, 1, 0, ksize=3)[ys, xs]
        gy = cv2.Sobel(sm, cv2.CV_32F, 0, 1, ksize=3)[ys, xs]
        g = -np.stack([gx, gy], 1).astype(np.float64)
        g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-9)
        pts.append(np.stack([xs, ys], 1).astype(np.float64))
        nrm.append(g)
    return pts, nrm


def boundary_vertices(vertices: np.ndarray, faces: np.ndarray, face_labels: np.ndarray,
                      camera: Camera, depth_gap: float = 0.04) -> tuple[np.ndarray, int]:
    """Vertices on the outer contour of their part's rendered region.

    A rendered part pixel is on an outer contour when a 4-neighbour is background or another
    part more than `depth_gap` metres behind it (this part occludes it); pixels whose only
    other-part neighbours lie at a similar depth are on an inner boundary (a seam between
    parts) and are left out. Each kept pixel names the corner of its triangle projecting
    closest. Returns (vertex ids (S,) int64, number of inner-boundary pixels left out).
    """
    frags = rasterize(vertices, faces, camera)
    fid = frags.face_id
    lab = np.where(fid >= 0, np.asarray(face_labels)[np.maximum(fid, 0)], BACKGROUND)
    depth = frags.depth
    outer = np.zeros(lab.shape, bool)
    other = np.zeros(lab.shape, bool)
    fg = lab >= 0
    for dy, dx in _SHIFTS:
        nl = _shift(lab, dy, dx, BACKGROUND)
        nd = _shift(depth, dy, dx, np.inf)
        diff = fg & (nl != lab)
        with np.errstate(invalid="ignore"):  # background - background: inf - inf
            occl = diff & ((nl < 0) | (nd - depth > depth_gap))
        outer |= occl
        other |= diff & ~occl
    inner = int((other & ~outer).sum())
    ys, xs = np.nonzero(outer)
    if len(xs) == 0:
        return np.zeros(0, np.int64), inner
    tri = np.asarray(faces)[fid[ys, xs]]
    xy, _ = camera.project(vertices)
    dist = ((xy[tri] - np.stack([xs, ys], 1)[:, None]) ** 2).sum(-1)
    return np.unique(tri[np.arange(len(tri)), dist.argmin(1)]), inner


def match(vertices: np.ndarray, faces: np.ndarray, vertex_labels: np.ndarray,
          camera: Camera, target: np.ndarray, max_px: float, min_cos: float = 0.5,
          max_matches: int = 1500, normals: np.ndarray | None = None,
          adjacency: np.ndarray | None = None) -> Matches:
    """Part-aware, normal-aware silhouette correspondences (paper eq. 7) in one view.

    vertices: (V, 3) metres, the current surface; vertex_labels: (V,) parts; target: (H, W)
    int8 part mask of the view; max_px: farthest match, pixels; min_cos: least cosine
    between the projected vertex normal and the target contour normal; adjacency: see
    `contour_normals` (None: every border of the part's region is a target).
    """
    flab = face_parts(faces, vertex_labels)
    vid, inner = boundary_vertices(vertices, faces, flab, camera)
    empty = Matches(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0),
                    inner)
    if len(vid) == 0:
        return empty
    n3 = vertex_normals(vertices, faces) if normals is None else normals
    p0, z = camera.project(vertices[vid])
    p1, _ = camera.project(vertices[vid] + 0.01 * n3[vid])
    n2 = p1 - p0
    ln = np.linalg.norm(n2, axis=1)
    keep = ln > 1e-6
    vid, p0, z, n2 = vid[keep], p0[keep], z[keep], n2[keep] / ln[keep, None]
    pts, nrm = contour_normals(target, adjacency)
    lab = np.asarray(vertex_labels, np.int64)[vid]
    out_v, out_t, out_n, out_s = [], [], [], []
    for p in np.unique(lab):
        sel = np.nonzero(lab == p)[0]
        if len(pts[p]) == 0:
            continue
        kq = min(8, len(pts[p]))
        d, j = cKDTree(pts[p]).query(p0[sel], kq, distance_upper_bound=max_px)
        d, j = d.reshape(len(sel), kq), j.reshape(len(sel), kq)
        valid = np.isfinite(d)
        jj = np.where(valid, j, 0)
        cos = (nrm[p][jj] * n2[sel][:, None]).sum(-1)
        good = valid & (cos > min_cos)
        first = good.argmax(1)
        has = good.any(1)
        pick = jj[np.arange(len(sel)), first][has]
        out_v.append(vid[sel][has])
        out_t.append(pts[p][pick])
        out_n.append(nrm[p][pick])
        out_s.append(z[sel][has] / camera.K[0, 0])
    if not out_v:
        return empty
    m = Matches(np.concatenate(out_v), np.concatenate(out_t), np.concatenate(out_n),
                np.concatenate(out_s), inner)
    if len(m.vertex) > max_matches:
        keep = np.linspace(0, len(m.vertex) - 1, max_matches).astype(np.int64)
        m = Matches(m.vertex[keep], m.target[keep], m.normal[keep], m.scale[keep], inner)
    return m


# --------------------------------------------------------------------------- energy terms


def _projection_gradients(points: np.ndarray, camera: Camera, normal: np.ndarray
                          ) -> np.ndarray:
    """(M, 3): gradient of normal . projection(point) (px) with respect to the world point."""
    pc = camera.to_camera(points)
    X, Y, Z = pc[:, 0], pc[:, 1], pc[:, 2]
    fx, fy = camera.K[0, 0], camera.K[1, 1]
    s = camera.K[0, 1]
    du = np.stack([fx / Z, s / Z, -(fx * X + s * Y) / Z ** 2], 1)
    dv = np.stack([np.zeros_like(Z), fy / Z, -fy * Y / Z ** 2], 1)
    g_cam = normal[:, :1] * du + normal[:, 1:] * dv
    return g_cam @ camera.R


def data_rows(matches: Matches, points: np.ndarray, camera: Camera, B: sp.csr_matrix,
              weight: float) -> tuple[sp.csr_matrix, np.ndarray]:
    """Jacobian rows (M, 12N) and residuals (M,) metres of E_s in one view, points the
    current deformed vertices (V, 3)."""
    M = len(matches.vertex)
    if M == 0:
        return sp.csr_matrix((0, B.shape[1])), np.zeros(0)
    pv = points[matches.vertex]
    pix, _ = camera.project(pv)
    sw = np.sqrt(weight) * matches.scale
    r = sw * ((pix - matches.target) * matches.normal).sum(1)
    g = _projection_gradients(pv, camera, matches.normal) * sw[:, None]  # (M, 3)
    G = sp.csr_matrix((g.ravel(), (np.repeat(np.arange(M), 3),
                                   (3 * matches.vertex[:, None] + np.arange(3)).ravel())),
                      shape=(M, B.shape[0]))
    return (G @ B).tocsr(), r


def smooth_rows(graph: Graph, params: np.ndarray, weight: float) -> tuple[sp.csr_matrix,
                                                                          np.ndarray]:
    """E_r (3E rows): E_j (g_k - g_j) + t_j - t_k per edge (j, k), weighted by the edge
    weight and the parts' regularisation. Linear in the parameters."""
    j, k = graph.edges[:, 0], graph.edges[:, 1]
    mult = np.maximum(regularisation(graph.node_parts[j]), regularisation(graph.node_parts[k]))
    sw = np.sqrt(weight * graph.edge_weights * mult)
    dg = graph.nodes[k] - graph.nodes[j]
    E = len(j)
    rows, cols, vals = [], [], []
    for a in range(3):
        r = 3 * np.arange(E) + a
        for b in range(3):
            rows.append(r)
            cols.append(NODE_PARAMS * j + 3 * a + b)
            vals.append(sw * dg[:, b])
        rows += [r, r]
        cols += [NODE_PARAMS * j + 9 + a, NODE_PARAMS * k + 9 + a]
        vals += [sw, -sw]
    J = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(3 * E, NODE_PARAMS * graph.num_nodes))
    return J, J @ np.ravel(params)


def tangent_rows(graph: Graph, params: np.ndarray, normals: np.ndarray, weight: float
                 ) -> tuple[sp.csr_matrix, np.ndarray]:
    """Sliding (3N rows): the part of each node's translation along its surface,
    (I - n n^T) t_j, n the unit normal at the node (normals: (V, 3) of the current surface).
    Silhouettes only see motion across the surface; without this term whole regions slide
    along themselves (a knee moving up the thigh) at no cost. Linear in the parameters."""
    N = graph.num_nodes
    n = normals[graph.node_vertex]
    P = np.eye(3)[None] - n[:, :, None] * n[:, None, :]  # (N, 3, 3)
    sw = np.sqrt(weight * regularisation(graph.node_parts))
    node = np.arange(N)
    rows = np.repeat(3 * node[:, None] + np.arange(3), 3, axis=1).ravel()
    cols = np.tile(NODE_PARAMS * node[:, None] + 9 + np.arange(3), (1, 3)).ravel()
    J = sp.csr_matrix(((sw[:, None, None] * P).ravel(), (rows, cols)),
                      shape=(3 * N, NODE_PARAMS * N))
    return J, J @ np.ravel(params)


def rigid_rows(graph: Graph, params: np.ndarray, weight: float) -> tuple[sp.csr_matrix,
                                                                         np.ndarray]:
    """Sumner's E_rot (6N rows): the columns of A = I + E orthonormal."""
    N = graph.num_nodes
    A = np.eye(3)[None] + params[:, :9].reshape(N, 3, 3)
    sw = np.sqrt(weight * regularisation(graph.node_parts))
    pairs = ((0, 1), (0, 2), (1, 2), (0, 0), (1, 1), (2, 2))
    res = np.empty((N, 6))
    rows, cols, vals = [], [], []
    node = np.arange(N)
    for q, (a, b) in enumerate(pairs):
        ca, cb = A[:, :, a], A[:, :, b]
        res[:, q] = (ca * cb).sum(1) - (1.0 if a == b else 0.0)
        r = 6 * node + q
        for i in range(3):  # d/dA[i, a] = cb[i], d/dA[i, b] = ca[i] (twice when a == b)
            rows += [r, r]
            cols += [NODE_PARAMS * node + 3 * i + a, NODE_PARAMS * node + 3 * i + b]
            vals += [sw * cb[:, i], sw * ca[:, i]]
    J = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(6 * N, NODE_PARAMS * N))
    return J, (res * sw[:, None]).ravel()


# --------------------------------------------------------------------------- solver


@dataclass
class Level:
    """One coarse-to-fine level: node spacing (metres), weights, Gauss-Newton steps and the
    farthest silhouette match (pixels)."""

    spacing: float
    lambda_m: float
    lambda_r: float
    steps: int
    max_px: float
    lambda_t: float = 1000.0


def schedule(spacings: tuple[float, ...] = (0.08, 0.04, 0.02), steps: int = 3,
             max_px: tuple[float, float] = (40.0, 12.0),
             lambda_m: tuple[float, float] = (20.0, 80.0),
             lambda_r: tuple[float, float] = (10.0, 0.8)) -> list[Level]:
    """Seed 002's schedule: lambda_m 20 -> 80 and lambda_r 10 -> 0.8, geometric over the
    levels (other end points may be given); the match radius shrinks geometrically from
    max_px[0] to max_px[1]."""
    n = len(spacings)
    f = np.linspace(0.0, 1.0, n) if n > 1 else np.ones(1)

    def geo(ends: tuple[float, float], x: float) -> float:
        return float(ends[0] * (ends[1] / ends[0]) ** x)

    return [Level(s, geo(lambda_m, fi), geo(lambda_r, fi), steps, geo(max_px, fi))
            for s, fi in zip(spacings, f, strict=True)]


def solve_normal(H: sp.spmatrix, b: np.ndarray, tol: float = 1e-6, iters: int = 400
                 ) -> np.ndarray:
    """Solve the damped normal equations H x = b (H symmetric positive definite) by
    conjugate gradients with a Jacobi preconditioner (a Gauss-Newton step needs no exact
    solve; a direct factorisation of the 20 mm level is ~10x slower on two cores)."""
    d = H.diagonal()
    pre = spla.LinearOperator(H.shape, matvec=lambda v: v / d, dtype=np.float64)
    x, _ = spla.cg(H.tocsr(), b, rtol=tol, maxiter=iters, M=pre)
    return x


@dataclass
class Result:
    """vertices: (V, 3) metres, the deformed surface; levels: per level node count, matches
    and inner boundary pixels left out (summed over its steps), and its solve seconds."""

    vertices: np.ndarray
    levels: list[dict] = field(default_factory=list)
    seconds: float = 0.0


def fit(vertices: np.ndarray, rest: np.ndarray, faces: np.ndarray, labels: np.ndarray,
        adjacency: np.ndarray, cameras: list[Camera], targets: np.ndarray,
        levels: list[Level] | None = None, damping: float = 1e-4, progress=None,
        semantic: bool = True) -> Result:
    """Deform a posed body to the part masks of its views.

    vertices: (V, 3) metres, the fitted body in this frame; rest: (V, 3) its rest pose;
    faces: (F, 3); labels: (V,) parts; adjacency: (P, P) bool; cameras: C fit views;
    targets: (C, H, W) int8 part masks (-1 background). progress: optional callable(0..1).
    semantic: False matches the plain silhouettes instead (the paper's binary-mask baseline,
    Fig. 5c; the graph and its per-part regularisation stay the same).
    """
    t0 = time.perf_counter()
    levels = schedule() if levels is None else levels
    match_labels, match_adj = labels, adjacency
    if not semantic:
        match_labels, match_adj = np.zeros_like(labels), None
        targets = np.where(np.asarray(targets) >= 0, 0, BACKGROUND).astype(np.int8)
    cur = np.asarray(vertices, np.float64).copy()
    out = Result(cur)
    total = sum(lv.steps for lv in levels)
    done = 0
    for lv in levels:
        g = build_graph(cur, rest, labels, adjacency, lv.spacing)
        B = blend_matrix(g, cur)
        x = np.zeros(g.num_nodes * NODE_PARAMS)
        info = {"spacing_mm": round(lv.spacing * 1000), "nodes": g.num_nodes, "matches": 0,
                "inner_px": 0, "lambda_m": lv.lambda_m, "lambda_r": lv.lambda_r}
        base = cur
        for _ in range(lv.steps):
            pts = base + (B @ x).reshape(-1, 3)
            normals = vertex_normals(pts, faces)
            Js, rs = [], []
            for cam, tgt in zip(cameras, targets, strict=True):
                m = match(pts, faces, match_labels, cam, tgt, lv.max_px, normals=normals,
                          adjacency=match_adj)
                info["matches"] += len(m.vertex)
                info["inner_px"] += m.inner
                J, r = data_rows(m, pts, cam, B, lv.lambda_m)
                Js.append(J)
                rs.append(r)
            P = x.reshape(-1, NODE_PARAMS)
            for term in (smooth_rows(g, P, lv.lambda_r), rigid_rows(g, P, lv.lambda_r),
                         tangent_rows(g, P, normals, lv.lambda_t)):
                Js.append(term[0])
                rs.append(term[1])
            J = sp.vstack(Js).tocsr()
            r = np.concatenate(rs)
            H = (J.T @ J).tocsc()
            mu = damping * max(H.diagonal().max(), 1e-12)
            H = H + mu * sp.identity(H.shape[0], format="csc")
            dx = solve_normal(H, -(J.T @ r))
            x = x + dx
            done += 1
            if progress is not None:
                progress(done / total)
        cur = base + (B @ x).reshape(-1, 3)
        info["seconds"] = round(time.perf_counter() - t0, 2)
        out.levels.append(info)
    out.vertices = cur
    out.seconds = time.perf_counter() - t0
    return out


# --------------------------------------------------------------------------- scoring


def silhouette_scores(vertices: np.ndarray, faces: np.ndarray, camera: Camera,
                      mask: np.ndarray) -> tuple[float, float]:
    """(IoU, boundary error px) of the mesh's silhouette against a person mask (H, W) bool:
    the boundary error is the mean over both contours of each contour pixel's distance to
    the other contour."""
    from worker.fitting.silhouette import boundary_pixels, iou

    rend = rasterize(vertices, faces, camera).mask
    a, b = boundary_pixels(rend), boundary_pixels(mask)
    if len(a) == 0 or len(b) == 0:
        return iou(rend, mask), float("inf")
    da, _ = cKDTree(b).query(a)
    db, _ = cKDTree(a).query(b)
    return iou(rend, mask), float((da.sum() + db.sum()) / (len(da) + len(db)))
