"""Wrinkles from estimated normals (seed 000, Sec. 3.3.4, Eq. 3.13-3.14), optimised.

The unknown is one displacement per vertex of the (finer) avatar mesh along its rest
normals, `h` (V,) metres, shared by every frame (a garment's folds move with it; the
per-frame offsets stay as they were). In each used frame t, the posed mesh is the
avatar's (body + D + the frame's offsets, skinned) plus h times the skinned rest normal,
which is linear in h: x_t = x0_t + h * d_t. The energy is Eq. 3.13 taken over the
person's pixels rather than the vertices (what the bench's normal consistency measures,
and every pixel counts once however fine the mesh): at each pixel the frame's mesh
covers inside the person's pixels the estimator gave a normal (`_seen`), |n - I|^2 with
n the mesh's interpolated unit normal there (the triangle and barycentrics of the depth
test held fixed) and I the estimated normal (Eq. 3.14), plus a Laplacian term on h (its
smoothness) and a small L2 term (no drift where nothing is seen):

    E(h) = mean_t mean_p |n_p(x_t) - I_p|^2 + w_lap |L h|^2 / V + w_l2 |h|^2 / V  (h in mm)

minimised by Adam from h = 0 over `ITERATIONS` steps (the step's cosine decay to a
tenth), |h| bounded by `MAX_MM` (tanh).
The seen pixels are found again every `REVISIT` steps. A final Laplacian filter
(`SMOOTH_PASSES`) removes what is left of single-vertex noise.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import torch

from worker.body.avatar import Avatar
from worker.body.model import skin_transforms
from worker.clothing.offsets import laplacian
from worker.normals.estimate import estimate
from worker.render.raster import rasterize, vertex_normals
from worker.texture.bake import pick_views
from worker.training import cosine_lr
from worker.wrinkles.subdivide import subdivide

ITERATIONS = 40
REVISIT = 20
DETAIL_SIGMA = 0.02  # `detail_target`'s blur, a share of the person's height in pixels
FRAMES = 6  # frames whose estimated normals drive the displacements (`from_frames`)
LR = 0.02  # Adam's step on the unbounded parameter (h = MAX_MM tanh(u)): ~0.3 mm
MAX_MM = 15.0
W_LAP = 3e-3
W_L2 = 1e-5
SMOOTH_PASSES = 2
OUTLIER_DEG = 60.0  # a seen vertex further than this from its estimate is left out


@dataclass(frozen=True)
class WrinkleResult:
    """avatar: with offsets D + h n; h: (V,) float32 metres; energy_start / energy_end:
    the normal term of E at h = 0 and at the end; seen: (V,) bool seen in some used
    frame; wall_s: seconds."""

    avatar: Avatar
    h: np.ndarray
    energy_start: float
    energy_end: float
    seen: np.ndarray
    wall_s: float


def _blend(av: Avatar, t: int) -> np.ndarray:
    """(V, 3, 4) each vertex's skinning transform in avatar frame t."""
    return skin_transforms(av.skin_indices, av.skin_weights, av.bone_poses[t],
                           av.rest_bone_poses, av.skin)[:, :3, :]


def _torch_normals(x: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Area-weighted unit vertex normals (V, 3) of x (V, 3), differentiable."""
    fn = torch.cross(x[faces[:, 1]] - x[faces[:, 0]], x[faces[:, 2]] - x[faces[:, 0]], dim=1)
    n = torch.zeros_like(x)
    for k in range(3):
        n = n.index_add(0, faces[:, k], fn)
    return torch.nn.functional.normalize(n, dim=1, eps=1e-12)


def _seen(x_cam: np.ndarray, faces: np.ndarray, av: Avatar, valid: np.ndarray,
          normals: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pixels of `valid` (H, W) the camera-frame mesh x_cam (V, 3) covers, as their
    triangles' corners (N, 3) int64, barycentrics (N, 3) and the estimated normals there
    (N, 3); a pixel whose mesh normal is further than `OUTLIER_DEG` from the estimate
    (a neighbouring part's, an occluding edge) is left out."""
    cam = av.camera
    frags = rasterize(cam.to_world(x_cam), faces, cam)
    pix = valid & frags.mask
    corners = faces[frags.face_id[pix]]
    bary = frags.bary[pix].astype(np.float64)
    n = np.einsum("nk,nkc->nc", bary, vertex_normals(x_cam, faces)[corners])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    target = normals[pix].astype(np.float64)
    target /= np.maximum(np.linalg.norm(target, axis=1, keepdims=True), 1e-12)
    keep = np.einsum("nk,nk->n", n, target) > np.cos(np.radians(OUTLIER_DEG))
    return corners[keep], bary[keep], target[keep]


def detail_target(estimated: np.ndarray, valid: np.ndarray, own: np.ndarray,
                  sigma_px: float) -> np.ndarray:
    """Only the estimate's detail, on the mesh's own normals: (H, W, 3) float32 unit,
    normalise(own + estimated - blur(estimated)), the blur Gaussian with `sigma_px` taken
    over `valid` (H, W) only (normalised convolution). estimated, own: (H, W, 3) unit
    camera-frame normal maps."""
    import cv2

    w = valid.astype(np.float32)
    k = int(2 * round(3 * sigma_px) + 1)
    num = cv2.GaussianBlur(estimated * w[..., None], (k, k), sigma_px)
    den = cv2.GaussianBlur(w, (k, k), sigma_px)[..., None]
    low = num / np.maximum(den, 1e-6)
    out = own + (estimated - low)
    norm = np.linalg.norm(out, axis=-1, keepdims=True)
    return (out / np.maximum(norm, 1e-6) * valid[..., None]).astype(np.float32)


def wrinkles(av: Avatar, frames: np.ndarray, normals: list[np.ndarray],
             valid: list[np.ndarray], iterations: int = ITERATIONS,
             progress: Callable[[float], None] | None = None,
             detail_sigma: float | None = None) -> WrinkleResult:
    """Fit the displacements h (module docstring).

    av: the avatar on the mesh to displace (its camera fixed, its frames' offsets kept);
    frames: (K,) avatar frame indices used; normals: K maps (H, W, 3) float32 of the
    estimated unit camera-frame normals; valid: K (H, W) bool, where they hold.
    detail_sigma: when given, the targets keep only the estimates' detail finer than this
    share of the person's height in pixels, on the mesh's own normals (`detail_target`):
    the estimator's broad errors left out."""
    t0 = time.perf_counter()
    faces_np = np.asarray(av.faces, np.int64)
    V = len(av.rest_vertices)
    rest = av.rest_vertices.astype(np.float64) + av.offsets
    n_rest = vertex_normals(rest, faces_np)
    R, tc = av.camera.R, av.camera.t
    x0, dirs = [], []
    for t in frames:
        A = _blend(av, int(t))
        r = rest if av.frame_offsets is None else rest + av.frame_offsets[int(t)]
        posed = np.einsum("vij,vj->vi", A[:, :, :3], r) + A[:, :, 3]
        x0.append(torch.tensor(posed @ R.T + tc, dtype=torch.float64))
        dirs.append(torch.tensor(np.einsum("vij,vj->vi", A[:, :, :3], n_rest) @ R.T,
                                 dtype=torch.float64))
    faces = torch.as_tensor(faces_np)
    if detail_sigma is not None:
        from worker.normals.data import normal_map

        normals = list(normals)
        for k in range(len(frames)):
            own, _ = normal_map(av.camera.to_world(x0[k].numpy()), faces_np, av.camera)
            rows = np.nonzero(valid[k].any(1))[0]
            height = float(rows.max() - rows.min() + 1) if len(rows) else 1.0
            normals[k] = detail_target(normals[k], valid[k], own, detail_sigma * height)
    lap = laplacian(faces_np, V).double()
    u = torch.zeros(V, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.Adam([u], lr=LR)
    seen_any = np.zeros(V, bool)
    obs: list[tuple[torch.Tensor, ...]] = []

    def h_mm() -> torch.Tensor:
        return MAX_MM * torch.tanh(u)

    start = end = 0.0
    for it in range(iterations):
        if it % REVISIT == 0:
            with torch.no_grad():
                h = h_mm().numpy() / 1000
            obs = []
            for k in range(len(frames)):
                corners, bary, tgt = _seen((x0[k] + torch.tensor(h)[:, None] * dirs[k]
                                            ).numpy(), faces_np, av, valid[k], normals[k])
                seen_any[corners.ravel()] = True
                obs.append((torch.as_tensor(corners), torch.tensor(bary),
                             torch.tensor(tgt)))
            if it == 0:
                with torch.no_grad():
                    start = float(normal_term_at(h_mm(), x0, dirs, obs, faces))
        cosine_lr(opt, LR, it / iterations, floor=0.1)
        h = h_mm()
        e_n = normal_term_at(h, x0, dirs, obs, faces)
        lap_h = torch.sparse.mm(lap, h[:, None])[:, 0]
        loss = e_n + W_LAP * (lap_h ** 2).sum() / V + W_L2 * (h ** 2).sum() / V
        opt.zero_grad()
        loss.backward()
        opt.step()
        end = float(e_n.detach())
        if progress is not None:
            progress((it + 1) / iterations)
    with torch.no_grad():
        h = h_mm()
        for _ in range(SMOOTH_PASSES):
            h = h - 0.5 * torch.sparse.mm(lap, h[:, None])[:, 0]
        end = float(normal_term_at(h, x0, dirs, obs, faces))
        h_m = (h.numpy() / 1000).astype(np.float32)
    out = replace(av, offsets=(av.offsets + h_m[:, None] * n_rest).astype(np.float32))
    return WrinkleResult(out, h_m, start, end, seen_any, time.perf_counter() - t0)


def normal_term_at(h_mm: torch.Tensor, x0: list[torch.Tensor], dirs: list[torch.Tensor],
                   obs: list[tuple[torch.Tensor, ...]], faces: torch.Tensor) -> torch.Tensor:
    """The normal term of E for displacements h_mm (V,) millimetres: per frame the mean
    over its seen pixels of |n - I|^2, n the mesh's interpolated unit normal."""
    h = h_mm / 1000
    tot = torch.zeros((), dtype=torch.float64)
    for k, (corners, bary, tgt) in enumerate(obs):
        vn = _torch_normals(x0[k] + h[:, None] * dirs[k], faces)
        n = torch.nn.functional.normalize((bary[..., None] * vn[corners]).sum(1), dim=1)
        tot = tot + ((n - tgt) ** 2).sum(1).mean()
    return tot / max(len(obs), 1)


@dataclass(frozen=True)
class FrameWrinkles:
    """`from_frames`' result: the solve's, the avatar frames used (K,), and the seconds
    the estimates and the subdivision took."""

    result: WrinkleResult
    used: np.ndarray
    estimate_s: float
    subdivide_s: float


def from_frames(av: Avatar, images: list[np.ndarray], masks: np.ndarray,
                found: np.ndarray | None = None, frames: int = FRAMES,
                progress: Callable[[float], None] | None = None,
                detail_sigma: float | None = None, iterations: int = ITERATIONS
                ) -> FrameWrinkles:
    """The wrinkle stage on a coarse avatar: the normals estimated on up to `frames`
    frames spread over the usable ones, the avatar subdivided, then `wrinkles`.

    images: the sampled frames (H, W, 3) uint8 RGB and masks (N, H, W) their person
    masks, both indexed by `av.sample_indices`; found: (N,) bool, where the person was
    found (None: everywhere)."""
    sample = np.asarray(av.sample_indices, np.int64)
    usable = np.array([bool(np.any(masks[i])) for i in sample])
    if found is not None:
        usable &= np.asarray(found, bool)[sample]
    used = pick_views(av.num_frames, frames, usable)
    t0 = time.perf_counter()
    est = [estimate(images[int(sample[t])], masks[int(sample[t])]) for t in used]
    t1 = time.perf_counter()
    fine = subdivide(av)
    t2 = time.perf_counter()
    res = wrinkles(fine, used, [n for n, _ in est], [v for _, v in est], iterations,
                   progress, detail_sigma)
    return FrameWrinkles(res, used, t1 - t0, t2 - t1)
