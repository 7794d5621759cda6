"""Scoring geometry for the benchmark: surface distances, alignment, joint errors, images.

All inputs are numpy arrays in metres (meshes, joints) unless stated; distance scores are
returned in millimetres. Meshes are (vertices (V, 3) float, faces (F, 3) int).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MM = 1000.0


def closest_point_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray,
                               c: np.ndarray) -> np.ndarray:
    """Exact closest points (N, 3) on triangles (a, b, c) (N, 3 each) to points p (N, 3).

    Ericson, Real-Time Collision Detection, 5.1.5, vectorised over N.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v = vb / denom
        w = vc / denom
        out = a + ab * v[:, None] + ac * w[:, None]  # interior
        # edges
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    e_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    out = np.where(e_bc[:, None], b + (c - b) * np.nan_to_num(t_bc)[:, None], out)
    e_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    out = np.where(e_ac[:, None], a + ac * np.nan_to_num(t_ac)[:, None], out)
    e_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    out = np.where(e_ab[:, None], a + ab * np.nan_to_num(t_ab)[:, None], out)
    # vertices
    out = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, out)
    out = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, out)
    out = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, out)
    # degenerate triangles fall back to their nearest corner
    bad = ~np.isfinite(out).all(axis=1)
    if bad.any():
        corners = np.stack([a[bad], b[bad], c[bad]], axis=1)
        k = np.argmin(np.linalg.norm(corners - p[bad, None], axis=2), axis=1)
        out[bad] = corners[np.arange(len(k)), k]
    return out


CLOSEST_CHUNK = 2048  # query points per candidate search
RADIUS_GROUPS = (0.3, 0.6, 0.85, 0.97, 1.0)  # triangles grouped by radius, upper quantiles


@dataclass
class Surface:
    """A triangle mesh prepared for exact closest-point queries.

    vertices: (V, 3) float64 metres; faces: (F, 3) int64. Each query point's candidate
    triangles are the ones that can be nearer than an upper bound on its distance (the
    nearest of the triangles with the nearest centroids): a triangle of radius r (its
    farthest corner from its centroid) whose centroid is farther than bound + r, or whose
    bounding box is farther than the bound, cannot be. The triangles are grouped by radius
    (`RADIUS_GROUPS`), each group with a k-d tree of its centroids searched to the bound +
    its largest radius, so the many small triangles are not searched as far as the few
    large ones. The distances come from `closest_point_on_triangles`, and the nearest
    candidate wins.
    """

    vertices: np.ndarray
    faces: np.ndarray

    def __post_init__(self) -> None:
        from scipy.spatial import cKDTree

        self.vertices = np.asarray(self.vertices, dtype=np.float64)
        self.faces = np.asarray(self.faces, dtype=np.int64)
        self._tri = self.vertices[self.faces]
        centre = self._tri.mean(axis=1)
        radius = np.linalg.norm(self._tri - centre[:, None], axis=2).max(axis=1)
        self._lo, self._hi = self._tri.min(axis=1), self._tri.max(axis=1)
        self._centres = cKDTree(centre) if len(centre) else None
        self._groups: list[tuple[np.ndarray, float, cKDTree]] = []
        order = np.argsort(radius, kind="stable")
        start = 0
        for q in RADIUS_GROUPS:
            stop = int(np.ceil(q * len(order)))
            if stop > start:
                idx = np.sort(order[start:stop])
                self._groups.append((idx, float(radius[idx].max()), cKDTree(centre[idx])))
            start = stop

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact closest surface points.

        points: (N, 3) metres. Returns (closest (N, 3) metres, distance (N,) metres,
        face index (N,) int64); of triangles at the same distance (a closest point on a
        shared edge or corner) the lowest face index wins. (trimesh's own
        `closest_point` is not used: it takes squared distances within 1e-8 of each
        other as a tie, e.g. 0.2 and 0.22 mm in metres, and breaks it by normals, so near
        the surface it can pick a farther face.)
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(p)
        if n == 0 or self._centres is None:
            return np.zeros((0, 3)), np.zeros(0), np.zeros(0, dtype=np.int64)
        parts = [self._closest(p[s:s + CLOSEST_CHUNK]) for s in range(0, n, CLOSEST_CHUNK)]
        q, d, f = (np.concatenate(x) for x in zip(*parts, strict=True))
        return q, d, f

    def _closest(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = len(p)
        rows = np.arange(n)
        # an upper bound: the distance to the nearest of the triangles with the 4 nearest
        # centroids
        k = int(min(4, len(self.faces)))
        _, j = self._centres.query(p, k)
        j = np.asarray(j, np.int64).reshape(n, k)
        _, d0, _ = self._best(p, np.repeat(rows, k), j.ravel(), n)
        bound = d0 * (1 + 1e-9) + 1e-12
        row, face = [], []
        for idx, reach, tree in self._groups:
            cand = tree.query_ball_point(p, bound + reach, return_sorted=False)
            counts = np.fromiter(map(len, cand), dtype=np.int64, count=n)
            row.append(np.repeat(rows, counts))
            face.append(idx[np.concatenate(cand).astype(np.int64)] if counts.sum() else
                        np.zeros(0, np.int64))
        row, face = np.concatenate(row), np.concatenate(face)
        gap = np.maximum(np.maximum(self._lo[face] - p[row], p[row] - self._hi[face]), 0)
        keep = np.einsum("ij,ij->i", gap, gap) <= bound[row] ** 2
        row, face = row[keep], face[keep]
        order = np.lexsort((face, row))  # rows sorted, each row's faces ascending
        return self._best(p, row[order], face[order], n)

    def _best(self, p: np.ndarray, row: np.ndarray, face: np.ndarray,
              n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-row minimum over (row, face) pairs (rows sorted, every row 0..n-1 present);
        of faces at the same distance the first candidate wins."""
        pt = p[row]
        tri = self._tri[face]
        q = closest_point_on_triangles(pt, tri[:, 0], tri[:, 1], tri[:, 2])
        d = np.linalg.norm(q - pt, axis=1)
        starts = np.searchsorted(row, np.arange(n))
        dmin = np.minimum.reduceat(d, starts)
        hit = np.nonzero(d == dmin[row])[0]
        hit = hit[np.r_[True, row[hit][1:] != row[hit][:-1]]]
        return q[hit], d[hit], face[hit]

    def sample(self, count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Area-uniform surface samples: (points (count, 3) metres, face index (count,))."""
        rng = np.random.default_rng(seed)
        tri = self._tri
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]),
                                    axis=1)
        f = rng.choice(len(tri), size=count, p=area / area.sum())
        r1 = np.sqrt(rng.random(count))
        r2 = rng.random(count)
        t = tri[f]
        pts = ((1 - r1)[:, None] * t[:, 0] + (r1 * (1 - r2))[:, None] * t[:, 1]
               + (r1 * r2)[:, None] * t[:, 2])
        return pts, f

    def face_normals(self) -> np.ndarray:
        """Unit face normals (F, 3)."""
        t = self._tri
        n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def point_to_surface(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Distance (N,) float64 in millimetres from points (N, 3) metres to a mesh's surface."""
    return Surface(vertices, faces).closest(points)[1] * MM


def point_to_surface_mean(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> float:
    """Mean point-to-surface distance in millimetres (seed 000 Table 4.1's P2S)."""
    return float(point_to_surface(points, vertices, faces).mean())


def chamfer(vertices_a: np.ndarray, faces_a: np.ndarray, vertices_b: np.ndarray,
            faces_b: np.ndarray, samples: int = 20000, seed: int = 0) -> float:
    """Symmetric mean surface-to-surface Chamfer distance, millimetres.

    `samples` area-uniform points are drawn on each mesh; the score is
    0.5 * (mean dist(A samples -> surface B) + mean dist(B samples -> surface A)), with exact
    point-to-triangle distances (no sample-to-sample bias).
    """
    sa, sb = Surface(vertices_a, faces_a), Surface(vertices_b, faces_b)
    pa, _ = sa.sample(samples, seed)
    pb, _ = sb.sample(samples, seed + 1)
    return float(0.5 * (sb.closest(pa)[1].mean() + sa.closest(pb)[1].mean()) * MM)


def normal_consistency(vertices_a: np.ndarray, faces_a: np.ndarray, vertices_b: np.ndarray,
                       faces_b: np.ndarray, samples: int = 20000, seed: int = 0) -> float:
    """Symmetric mean |n_a . n_b| (in [0, 1]) between sample normals and the normals of their
    closest faces on the other mesh (orientation-agnostic, as in Occupancy Networks)."""
    sa, sb = Surface(vertices_a, faces_a), Surface(vertices_b, faces_b)
    na, nb = sa.face_normals(), sb.face_normals()
    pa, fa = sa.sample(samples, seed)
    pb, fb = sb.sample(samples, seed + 1)
    _, _, ga = sb.closest(pa)
    _, _, gb = sa.closest(pb)
    ab = np.abs(np.einsum("ij,ij->i", na[fa], nb[ga])).mean()
    ba = np.abs(np.einsum("ij,ij->i", nb[fb], na[gb])).mean()
    return float(0.5 * (ab + ba))


@dataclass
class Alignment:
    """pred_aligned = scale * (pred - pred_center) + translation.

    scale: unitless; pred_center: (3,) metres; translation: (3,) metres.
    """

    scale: float
    pred_center: np.ndarray
    translation: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform prediction points (..., 3) metres into the ground truth frame."""
        return self.scale * (np.asarray(points, dtype=np.float64) - self.pred_center) + \
            self.translation


def align_height_translation(pred_vertices: np.ndarray, gt_vertices: np.ndarray,
                             gt_faces: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0),
                             region_faces: np.ndarray | None = None, iterations: int = 30,
                             trim: float = 0.9, tol: float = 1e-6,
                             max_points: int = 3000) -> Alignment:
    """Seed 000 Sec. 4.1.3 (after MonoClothCap): centre and scale the prediction by height,
    then ICP to the ground truth surface under translation only.

    pred_vertices: (N, 3) metres, already in the ground truth's orientation (same up axis).
    gt_vertices (V, 3) metres, gt_faces (F, 3). up: (3,) the vertical axis; height = extent
    along it. region_faces: optional (F,) bool, the ground truth faces to register to (the
    "cloth region"); default all. trim: share of closest pairs (smallest distances) used per
    ICP step, for robustness to parts the other surface lacks. max_points: ICP runs on an
    evenly strided subset of at most this many prediction points.
    """
    pred = np.asarray(pred_vertices, dtype=np.float64)
    gtv = np.asarray(gt_vertices, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    h_pred = np.ptp(pred @ up)
    gt_used = gtv[np.unique(np.asarray(gt_faces)[region_faces])] if region_faces is not None \
        else gtv
    h_gt = np.ptp(gtv @ up)
    scale = float(h_gt / h_pred) if h_pred > 0 else 1.0
    center = pred.mean(axis=0)
    trans = gt_used.mean(axis=0)
    faces = np.asarray(gt_faces)
    surf = Surface(gtv, faces if region_faces is None else faces[region_faces])
    al = Alignment(scale, center, trans.copy())
    sub = pred[:: max(1, int(np.ceil(len(pred) / max_points)))]
    for _ in range(iterations):
        p = al.apply(sub)
        q, d, _ = surf.closest(p)
        keep = d <= np.quantile(d, trim)
        step = (q[keep] - p[keep]).mean(axis=0)
        al.translation = al.translation + step
        if np.linalg.norm(step) < tol:
            break
    return al


@dataclass
class RigidAlignment:
    """pred_aligned = scale * rotation @ (pred - pred_center) + translation.

    scale: unitless; rotation: (3, 3); pred_center, translation: (3,) metres.
    """

    scale: float
    rotation: np.ndarray
    pred_center: np.ndarray
    translation: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform prediction points (..., 3) metres into the ground truth frame."""
        p = np.asarray(points, dtype=np.float64) - self.pred_center
        return self.scale * p @ self.rotation.T + self.translation


def align_height_rigid(pred_vertices: np.ndarray, gt_vertices: np.ndarray,
                       gt_faces: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0),
                       iterations: int = 40, trim: float = 0.9, tol: float = 1e-7,
                       max_points: int = 3000) -> RigidAlignment:
    """Seed 001 Sec. 4.2.1 ("we use the iterative nearest point algorithm to register the
    results with the ground truth"): ICP under rotation and translation. The seed's
    methods predict in the ground truth's normalised scale (the photo is rendered from it);
    a metric fit from one photo has no such scale, so the prediction is first scaled by
    height as in `align_height_translation` and the scale is then kept.

    pred_vertices: (N, 3) metres; gt_vertices (V, 3) metres, gt_faces (F, 3); up: (3,) the
    vertical axis. trim: share of closest pairs used per step; max_points: ICP runs on an
    evenly strided subset of at most this many prediction points.
    """
    start = align_height_translation(pred_vertices, gt_vertices, gt_faces, up,
                                     iterations=iterations, trim=trim,
                                     max_points=max_points)
    al = RigidAlignment(start.scale, np.eye(3), start.pred_center, start.translation.copy())
    pred = np.asarray(pred_vertices, dtype=np.float64)
    surf = Surface(np.asarray(gt_vertices, np.float64), np.asarray(gt_faces))
    sub = pred[:: max(1, int(np.ceil(len(pred) / max_points)))]
    for _ in range(iterations):
        p = al.apply(sub)
        q, d, _ = surf.closest(p)
        keep = d <= np.quantile(d, trim)
        pk, qk = p[keep], q[keep]
        mp, mq = pk.mean(0), qk.mean(0)
        R, _ = best_rotation(pk - mp, qk - mq)  # taking pk about mp onto qk about mq
        # p' = R (p - mp) + mq, composed with p = s R0 (x - c) + t0
        al.rotation = R @ al.rotation
        al.translation = R @ (al.translation - mp) + mq
        if np.linalg.norm(mq - mp) < tol and abs(np.trace(R) - 3) < tol:
            break
    return al


def aligned_point_to_surface(pred_vertices: np.ndarray, gt_vertices: np.ndarray,
                             gt_faces: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0),
                             region_faces: np.ndarray | None = None) -> float:
    """Mean P2S in mm after `align_height_translation` (the seed 000 protocol)."""
    al = align_height_translation(pred_vertices, gt_vertices, gt_faces, up, region_faces)
    faces = np.asarray(gt_faces)
    f = faces if region_faces is None else faces[region_faces]
    return point_to_surface_mean(al.apply(pred_vertices), gt_vertices, f)


def mpjpe(pred: np.ndarray, gt: np.ndarray, root: int | None = None) -> float:
    """Mean per-joint position error in millimetres.

    pred, gt: (..., J, 3) metres (e.g. (T, J, 3)). root: when given, both are expressed
    relative to that joint first (pelvis-relative, as in seed 002 / Human3.6M).
    Joints with nan in gt are ignored.
    """
    p = np.asarray(pred, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    if root is not None:
        p = p - p[..., root:root + 1, :]
        g = g - g[..., root:root + 1, :]
    err = np.linalg.norm(p - g, axis=-1)
    return float(np.nanmean(err) * MM)


def best_rotation(p0: np.ndarray, g0: np.ndarray) -> tuple[np.ndarray, float]:
    """Kabsch: the rotation R (3, 3) with R @ p ~ g for centred point sets p0, g0 (N, 3),
    no reflection; and the sum of the singular values it keeps (Umeyama's scale is that
    over the squared norm of p0)."""
    U, S, Vt = np.linalg.svd(p0.T @ g0)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt))
    return (U @ D @ Vt).T, float(np.trace(np.diag(S) @ D))


def procrustes(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Similarity transform (Umeyama) of pred (J, 3) onto gt (J, 3); returns aligned pred."""
    p = np.asarray(pred, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    mp, mg = p.mean(0), g.mean(0)
    p0, g0 = p - mp, g - mg
    R, kept = best_rotation(p0, g0)
    s = kept / max((p0 ** 2).sum(), 1e-300)
    return s * p0 @ R.T + mg


def pa_mpjpe(pred: np.ndarray, gt: np.ndarray) -> float:
    """MPJPE in mm after per-frame Procrustes (rotation, translation, scale) alignment.

    pred, gt: (J, 3) or (T, J, 3) metres.
    """
    p = np.asarray(pred, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    if p.ndim == 2:
        p, g = p[None], g[None]
    aligned = np.stack([procrustes(a, b) for a, b in zip(p, g, strict=True)])
    return mpjpe(aligned, g)


def silhouette_iou(mask_a: np.ndarray, mask_b: np.ndarray) -> float:
    """Intersection over union of two (H, W) masks (bool or non-zero); 1.0 if both empty."""
    a = np.asarray(mask_a) != 0
    b = np.asarray(mask_b) != 0
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)


def psnr(image: np.ndarray, reference: np.ndarray, mask: np.ndarray | None = None,
         max_value: float = 255.0) -> float:
    """Peak signal-to-noise ratio in dB of image vs reference ((H, W[, C]) same range),
    optionally over the pixels of mask (H, W). inf for identical images."""
    a = np.asarray(image, dtype=np.float64)
    b = np.asarray(reference, dtype=np.float64)
    if mask is not None:
        m = np.asarray(mask) != 0
        a, b = a[m], b[m]
    mse = np.mean((a - b) ** 2)
    return float("inf") if mse == 0 else float(10.0 * np.log10(max_value ** 2 / mse))
