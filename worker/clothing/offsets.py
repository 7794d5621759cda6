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


class _MatVec(torch.autograd.Function):
    """y = A x for a fixed scipy CSR matrix A (n, n) and x (n,) float32, differentiable in
    x (the gradient is A^T g). torch's COO `sparse.mm` took 9 ms a call on anny's
    Laplacian (and its backward more); scipy's CSR product takes well under 1 ms."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, a: sp.csr_matrix, at: sp.csr_matrix) -> torch.Tensor:
        ctx.at = at
        return torch.from_numpy(a @ x.detach().numpy())

    @staticmethod
    def backward(ctx, g: torch.Tensor) -> tuple[torch.Tensor, None, None]:
        return torch.from_numpy(ctx.at @ g.detach().numpy()), None, None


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
    from worker.body.model import lbs

    av = avatar
    rest = base_rest.astype(np.float64) + d[:, None] * normals
    posed = lbs(rest, av.skin_indices, av.skin_weights, av.bone_poses[t], av.rest_bone_poses,
                skin=av.skin)
    dirs = lbs_directions(normals, av, t)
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


def lbs_directions(dirs: np.ndarray, av: Avatar, t: int) -> np.ndarray:
    """Rest-pose directions (V, 3) rotated by each vertex's blended bone rotation."""
    from worker.body.model import skin_transforms

    M = skin_transforms(av.skin_indices, av.skin_weights, av.bone_poses[t],
                        av.rest_bone_poses, skin=av.skin)
    return np.einsum("vij,vj->vi", M[:, :3, :3], dirs)


def solve(obs: list[Observation], d0: np.ndarray, free: np.ndarray, lap: torch.Tensor,
          mirror: np.ndarray | None, avatar: Avatar, weights: OffsetWeights,
          iters: int = 40, bounds: tuple[float, float] = (-0.03, 0.30)) -> np.ndarray:
    """Signed normal offsets d (V,) metres minimising, over the observations, the squared
    reprojection distance (px, normalised by the image diagonal) of each matched vertex to
    its mask point, plus Laplacian smoothness, symmetry, a damping pull to d0 (the last
    round's answer) and a small L2 pull to zero; clipped to `bounds` metres."""
    cam = avatar.camera
    diag = float(np.hypot(cam.width, cam.height))
    d = torch.tensor(d0, dtype=torch.float32, requires_grad=True)
    fmask = torch.tensor(free, dtype=torch.float32)
    tensors = [(torch.tensor(o.vertices), torch.tensor(o.targets, dtype=torch.float32),
                torch.tensor(o.base, dtype=torch.float32),
                torch.tensor(o.direction, dtype=torch.float32)) for o in obs if len(o.vertices)]
    n_obs = sum(len(t[0]) for t in tensors) or 1
    mir = torch.tensor(mirror) if mirror is not None else None
    d_prior = torch.tensor(d0, dtype=torch.float32)
    lap_a, lap_at = scipy_csr(lap)
    opt = torch.optim.LBFGS([d], lr=1.0, max_iter=iters, line_search_fn="strong_wolfe")

    def closure() -> torch.Tensor:
        opt.zero_grad()
        dd = d * fmask
        e = torch.zeros(())
        for v, y, base, dirn in tensors:
            uv, _ = cam.project_torch(base + dd[v, None] * dirn)
            e = e + (((uv - y) / diag) ** 2).sum()
        e = e / n_obs * weights.data
        lap_d = _MatVec.apply(dd, lap_a, lap_at)
        e = e + weights.laplacian * (lap_d**2).sum()
        if mir is not None:
            e = e + weights.symmetry * ((dd - dd[mir]) ** 2).sum()
        e = e + weights.step * ((dd - d_prior) ** 2).sum()
        e = e + weights.l2 * (dd**2).sum()
        e.backward()
        return e

    opt.step(closure)
    out = (d.detach() * fmask).numpy().astype(np.float64)
    return np.clip(out, *bounds)
