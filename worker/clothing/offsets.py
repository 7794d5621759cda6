"""Clothed offsets on the body mesh: where they may grow, and the silhouette solver that
both the consensus shape (seed 000 Sec. 3.3.2) and the frame refinement (Sec. 3.3.3) use.

Offsets are D = d * n: a signed distance d per vertex along the rest-pose vertex normal n.
A monocular silhouette only constrains motion across the viewing ray; normal offsets keep
one degree of freedom per vertex, which the silhouettes of many frames can pin down, and
stay smooth (Laplacian), left-right symmetric and zero where they must not grow (face,
hands, eyes, mouth).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np
import scipy.sparse as sp
import torch
from scipy.spatial import cKDTree

from worker.body.avatar import Avatar
from worker.fitting import silhouette
from worker.parallel import one_thread
from worker.render.camera import Camera
from worker.render.raster import coverage, vertex_normals


@functools.lru_cache(maxsize=1)
def face_parts() -> dict[str, np.ndarray]:
    """Per-face part masks (F,) bool from anny's segmentation."""
    from anny.face_segmentation import get_face_segmentation_mask

    from worker.body import model as body

    m = body.model()

    def get(labels: list[str]) -> np.ndarray:
        return get_face_segmentation_mask(m, labels).cpu().numpy().astype(bool)

    return {
        "head": get(["head"]),
        "hands": get(["hand.L", "hand.R"]),
        "inner": get(["eye_front.L", "eye_front.R", "eye_back.L", "eye_back.R",
                      "eye_cavity.L", "eye_cavity.R", "mouth_cavity", "tongue"]),
    }


def face_to_vertex(mask: np.ndarray, faces: np.ndarray, n: int) -> np.ndarray:
    out = np.zeros(n, bool)
    out[faces[mask].ravel()] = True
    return out


@dataclass
class Regions:
    """Per-vertex masks (V,) bool: where offsets may grow, and which are face and hands."""

    free: np.ndarray
    face: np.ndarray
    hands: np.ndarray


def regions(rest: np.ndarray, faces: np.ndarray, allow_face: bool = False,
            allow_hands: bool = False) -> Regions:
    """Hands, the face (head vertices facing forward below the hairline) and the inner
    mouth/eyes get no offsets unless allowed; hair may grow on the rest of the head."""
    parts = face_parts()
    n = len(rest)
    head = face_to_vertex(parts["head"], faces, n)
    hands = face_to_vertex(parts["hands"], faces, n)
    inner = face_to_vertex(parts["inner"], faces, n)
    normals = vertex_normals(rest, faces)
    top = rest[head, 2].max()
    face = head & (normals[:, 1] < -0.35) & (rest[:, 2] < top - 0.07)
    free = ~inner
    if not allow_face:
        free &= ~face
    if not allow_hands:
        free &= ~hands
    return Regions(free=free, face=face, hands=hands)


def laplacian(faces: np.ndarray, n: int) -> torch.Tensor:
    """Uniform graph Laplacian L = I - D^-1 A of the mesh, sparse (V, V)."""
    i = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])
    j = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]])
    a = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n)).tocsr()
    a = ((a + a.T) > 0).astype(np.float64)
    deg = np.asarray(a.sum(1)).ravel()
    lap = (sp.eye(n) - sp.diags(1 / np.maximum(deg, 1)) @ a).tocoo()
    idx = torch.tensor(np.stack([lap.row, lap.col]), dtype=torch.int64)
    return torch.sparse_coo_tensor(idx, torch.tensor(lap.data, dtype=torch.float32),
                                   (n, n), check_invariants=False).coalesce()


def scipy_csr(a: torch.Tensor) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """A torch sparse COO matrix (n, m) as scipy CSR float32, with its transpose."""
    a = a.coalesce()
    i, j = a.indices().numpy()
    m = sp.csr_matrix((a.values().numpy().astype(np.float32), (i, j)), shape=tuple(a.shape))
    return m, m.T.tocsr()


def mirror_map(rest: np.ndarray) -> np.ndarray:
    """(V,) index of each vertex's left-right mirror (x -> -x) in the rest mesh."""
    flipped = rest * np.array([-1.0, 1.0, 1.0])
    return cKDTree(rest).query(flipped)[1]


@dataclass(frozen=True)
class OffsetWeights:
    """The weights of `solve`'s energy (one set per fit that uses it)."""

    data: float = 1e4
    """Squared reprojection distance of each matched vertex to its mask point, in image
    diagonals, averaged over the matches."""
    laplacian: float = 5.0
    """Squared Laplacian of the offsets (metres): smoothness over the mesh."""
    symmetry: float = 0.5
    """Squared difference to the mirrored vertex's offset (metres); 0 leaves it out."""
    step: float = 0.02
    """Squared change from the previous round's offsets (metres): damping."""
    l2: float = 0.002
    """Squared offset (metres): a small pull to the naked body."""


@dataclass
class Observation:
    """Correspondences of one frame: vertices (M,) with their matched mask points (M, 2),
    and per vertex its posed position without the solved offsets (M, 3) and the posed
    direction of its offset (M, 3), both in anny's world."""

    vertices: np.ndarray
    targets: np.ndarray
    base: np.ndarray
    direction: np.ndarray


def working_scale(camera: Camera, side: int | None) -> float:
    """The scale (<= 1) at which `observe` matches silhouettes seen by `camera` for at most
    `side` pixels on the longer side (None: 1, the frame's own size). On the real GIF
    (512 px) the consensus and frame refinement at 384 px held out IoU 0.9003 and 0.9311
    against 0.9020 and 0.9371 at 512, at 256 px 0.8959 and 0.9232: the rasterizer's time
    grows with the pixels, and it was half those stages' time."""
    return 1.0 if side is None else min(1.0, side / max(camera.width, camera.height))


def scale_mask(mask: np.ndarray, s: float) -> np.ndarray:
    """(round(H s), round(W s)) bool: the mask (H, W) averaged down by s <= 1 (area
    resampling, so pixel centres stay where `Camera.scaled` puts them), over half
    covered."""
    if s >= 1.0:
        return np.asarray(mask) > 0
    h, w = mask.shape
    small = cv2.resize((np.asarray(mask) > 0).astype(np.float32), (round(w * s), round(h * s)),
                       interpolation=cv2.INTER_AREA)
    return small >= 0.5


def observe(avatar: Avatar, t: int, base_rest: np.ndarray, d: np.ndarray, normals: np.ndarray,
            mask: np.ndarray, max_px: float, stride: int = 2, scale: float = 1.0
            ) -> Observation:
    """Render frame t of the rest mesh `base_rest` (V, 3) plus offsets d (V,) along
    `normals`, and match its silhouette boundary to the person mask (Algorithm 1).
    scale: match at this share of the frame's size (`working_scale`; the misaligned
    pixels then on a grid of stride * scale pixels, at least 1); the targets are in the
    frame's pixels. max_px: longest match, frame pixels."""
    from worker.body.model import skin_transforms

    av = avatar
    rest = base_rest.astype(np.float64) + d[:, None] * normals
    # one blend of the bone transforms poses both the points and their offset directions
    M = skin_transforms(av.skin_indices, av.skin_weights, av.bone_poses[t],
                        av.rest_bone_poses, skin=av.skin)
    posed = (np.einsum("vij,vj->vi", M[:, :3, :3], rest) + M[:, :3, 3]).astype(np.float32)
    dirs = np.einsum("vij,vj->vi", M[:, :3, :3], normals)
    cam = av.camera.scaled(scale) if scale < 1.0 else av.camera
    fid = coverage(posed, av.faces, cam, closed=True)
    rendered = fid >= 0
    vid, src = silhouette.boundary_vertices(posed, av.faces, cam, fid)
    tgt = silhouette.misaligned(rendered, scale_mask(mask, scale),
                                max(1, round(stride * scale)))
    k, y = silhouette.correspondences(src, tgt)
    keep = np.linalg.norm(src[k] - y, axis=1) < max_px * scale
    k, y = k[keep], y[keep]
    if scale < 1.0:  # back to the frame's pixels (u = (u' + 0.5) / scale - 0.5)
        y = ((y + 0.5) / scale - 0.5).astype(np.float32)
    v = vid[k]
    return Observation(v, y, posed[v] - d[v, None] * dirs[v], dirs[v])


def solve(obs: list[Observation], d0: np.ndarray, free: np.ndarray, lap: torch.Tensor,
          mirror: np.ndarray | None, avatar: Avatar, weights: OffsetWeights,
          iters: int = 40, bounds: tuple[float, float] = (-0.03, 0.30)) -> np.ndarray:
    """Signed normal offsets d (V,) metres minimising, over the observations, the squared
    reprojection distance (px, normalised by the image diagonal) of each matched vertex to
    its mask point, plus Laplacian smoothness, symmetry, a damping pull to d0 (the last
    round's answer) and a small L2 pull to zero; clipped to `bounds` metres.

    torch's L-BFGS (strong Wolfe line search) minimises it; the energy and its gradient
    are written out in numpy (float64), all observations in one array: autograd over one
    projection per observation was most of the consensus and refinement's solve time.
    torch and OpenBLAS run on one thread here (`worker.parallel.one_thread`):
    L-BFGS is many small torch calls between the numpy ones, and on both cores the
    consensus on the real GIF took 7.1 s wall and 11.3 CPU s against 3.9 and 5.1 on one
    (`doppel bench speed`, quiet 2-core box)."""
    energy = _Energy(obs, d0, free, lap, mirror, avatar.camera, weights)
    d = torch.tensor(d0, dtype=torch.float32, requires_grad=True)
    opt = torch.optim.LBFGS([d], lr=1.0, max_iter=iters, line_search_fn="strong_wolfe")

    def closure() -> torch.Tensor:
        e, g = energy(d.detach().numpy().astype(np.float64))
        d.grad = torch.from_numpy(g.astype(np.float32))
        return torch.tensor(e, dtype=torch.float32)

    with one_thread():
        opt.step(closure)
    out = (d.detach().numpy() * free).astype(np.float64)
    return np.clip(out, *bounds)


def _stack(arrays: list[np.ndarray], width: int) -> np.ndarray:
    """The arrays (N_i,) or (N_i, width) one after the other, float64 ((0,) or (0, width)
    when there are none)."""
    if not arrays:
        return np.zeros((0, width) if width else 0)
    return np.concatenate(arrays).astype(np.float64)


class _Energy:
    """`solve`'s energy E(d) and its gradient dE/dd (V,), d (V,) metres. The matched
    vertices of all observations sit in one array; each one's camera-frame position is
    affine in its offset: p = B + d_v D (B, D (M, 3) in the camera frame)."""

    def __init__(self, obs: list[Observation], d0: np.ndarray, free: np.ndarray,
                 lap: torch.Tensor, mirror: np.ndarray | None, cam: Camera,
                 weights: OffsetWeights) -> None:
        self.n = len(d0)
        self.free = np.asarray(free, np.float64)
        self.w = weights
        self.diag = float(np.hypot(cam.width, cam.height))
        obs = [o for o in obs if len(o.vertices)]
        self.n_obs = sum(len(o.vertices) for o in obs) or 1
        self.v = _stack([o.vertices for o in obs], 0).astype(np.int64)
        self.y = _stack([o.targets for o in obs], 2)
        base, dirn = _stack([o.base for o in obs], 3), _stack([o.direction for o in obs], 3)
        R = np.asarray(cam.R, np.float64)
        self.B = base @ R.T + np.asarray(cam.t, np.float64)
        self.D = dirn @ R.T
        self.K = np.asarray(cam.K, np.float64)
        self.lap_a, self.lap_at = scipy_csr(lap)
        self.mirror = mirror
        self.d_prior = np.asarray(d0, np.float64)

    def __call__(self, d: np.ndarray) -> tuple[float, np.ndarray]:
        w, K = self.w, self.K
        dd = d * self.free
        grad = np.zeros(self.n)
        e = 0.0
        if len(self.v):
            pc = self.B + dd[self.v, None] * self.D  # (M, 3) camera frame
            z = pc[:, 2]
            zc = np.maximum(z, 1e-3)  # as `Camera.project_torch` clamps it
            num = pc @ K[:2].T  # (M, 2)
            r = (num / zc[:, None] - self.y) / self.diag
            scale = w.data / self.n_obs
            e = scale * float((r * r).sum())
            gu = 2.0 * scale * r / (self.diag * zc[:, None])  # dE / d(num), (M, 2)
            gp = gu @ K[:2]  # dE / d pc through the numerators, (M, 3)
            gp[:, 2] -= np.where(z > 1e-3, (gu * num).sum(1) / zc, 0.0)
            grad += np.bincount(self.v, (gp * self.D).sum(1), minlength=self.n)
        lap_d = self.lap_a @ dd
        e += w.laplacian * float(lap_d @ lap_d)
        grad += 2.0 * w.laplacian * (self.lap_at @ lap_d)
        if self.mirror is not None:
            rs = dd - dd[self.mirror]
            e += w.symmetry * float(rs @ rs)
            grad += 2.0 * w.symmetry * (rs - np.bincount(self.mirror, rs, minlength=self.n))
        step = dd - self.d_prior
        e += w.step * float(step @ step) + w.l2 * float(dd @ dd)
        grad += 2.0 * w.step * step + 2.0 * w.l2 * dd
        return e, grad * self.free
