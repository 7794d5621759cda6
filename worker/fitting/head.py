"""Head fit: anny's face to FaceMesh's landmarks in every frame of a head video.

Each of FaceMesh's 468 face landmarks marks a fixed point of anny's surface (the map
`worker/fitting/facemesh_anny.npz`, learnt from rendered heads by
`worker.bench.face_correspondence`; the 10 iris points lie on the eyeballs and are not
used). A landmark's rest point is ``P_k + weights[t] @ D_k + o_k``: the body's rest mesh
(the body video's phenotype, or anny's average one for a head alone), anny's 52 facial
actions (`worker.body.expressions`, weights in 0..1 per frame) and the head's own shape
offsets o, one displacement per landmark spread over the face by a Gaussian kernel
(`SHAPE_SIGMA_M`), the same for every frame, less any part of it a similarity motion of the
landmarks explains (`similarity_free`: moving or turning the whole face is the pose's, its
size the body's; left free, the shape turned the face on the skull by 11 degrees on the
bench). Each frame moves the head rigidly (rotation
about the face's centre, translation); the camera is the video's (`camera_for`).

Energy: Geman-McClure reprojection of the landmarks in percent of the face's height, over
the landmarks whose surface faces the camera in the current pose (FaceMesh also places
the far side of a turned face, a guess rather than a view);
L1 on the action weights (most actions are off most of the time) and their change between
consecutive fitted frames (per sampled frame between them, `action_change`); L2 on the
shape displacements. Poses start from OpenCV's PnP on the neutral face; nothing ties one
frame's pose to the next (a smoothness on the rotation pulled distant views together: the
bench's head clip turns 30 degrees a sampled frame, and its two runs of found frames, 120
degrees apart, were neighbours in the fitted order; it left the held-out heads 6-34
degrees off the truth, where PnP alone is 0.4-9.9 off). The shape is fitted on the key
frames (every other found frame) with their poses and expressions; then the shape is
frozen and every frame's pose and expression are fitted, so the held-out frames'
reprojection scores a shape that never saw them.

The rigid motion is expressed in anny's world: frame t's bones are ``M_t @ rest_bone_poses``
(`HeadFit.world`), so an `Avatar` of the head video is the body moved as one piece with the
head in front of the camera (`head_avatar`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import roma
import torch

from worker.body.avatar import Avatar, naked_avatar
from worker.body.expressions import action_deltas
from worker.fitting.optimise import gmof
from worker.perception.face import FaceTrack
from worker.render.camera import Camera
from worker.render.raster import vertex_normals

MAP_PATH = Path(__file__).with_name("facemesh_anny.npz")
FIT_LANDMARKS = 468  # the face's own landmarks (the iris points are not used)
SHAPE_SIGMA_M = 0.015  # Gaussian reach of a landmark's shape displacement, metres
SHAPE_FLOOR = 0.05  # kernel mass below which a vertex gets no shape offset (back of head)
FACING_MIN = 0.1  # cosine between the surface and the view ray below which a landmark is
# hidden: the fit leaves it out (softly, over 0.05)


@dataclass(frozen=True)
class HeadWeights:
    """Weights of the head fit's energy terms."""

    reproj: float = 1.0
    """Geman-McClure of the landmark residuals, percent of the face's height (sigma 3)."""
    actions_l1: float = 0.3
    """Mean action weight (sparsity)."""
    actions_dt: float = 0.5
    """Mean squared change of the action weights between consecutive frames."""
    shape: float = 0.02
    """Mean squared shape displacement, in cm^2."""


@dataclass(frozen=True)
class HeadFit:
    """A head video's fit.

    used: (T,) int64 sampled-frame indices fitted (those with a face).
    key: (T,) bool, the frames the shape was fitted on (the others are held out).
    world: (T, 4, 4) float64 rigid transforms of anny's world moving the rest body so its
        face is where the frame shows it (camera = `camera`).
    weights: (T, 52) float32 action weights in 0..1 (anny's order, `names`).
    names: anny's facial action labels.
    offsets: (V, 3) float32 metres, the head's shape offsets on the rest mesh.
    coverage: (V,) float32 in 0..1, how much each vertex is face (1 on the face, falling
        to 0 over ~2 sigma outside it): the blend weight of the fusion.
    error_px: (T, 468) float32 landmark reprojection errors, pixels of the sampled frames.
    camera: the video's camera.
    visible: (T, 468) bool, the landmarks whose surface faces the camera in the fitted pose
        (FaceMesh also places the hidden side of a turned face: a guess, not a view).
    """

    used: np.ndarray
    key: np.ndarray
    world: np.ndarray
    weights: np.ndarray
    names: tuple[str, ...]
    offsets: np.ndarray
    coverage: np.ndarray
    error_px: np.ndarray
    camera: Camera
    visible: np.ndarray | None = None

    def held_out_error_px(self, visible_only: bool = True) -> float | None:
        """Mean landmark reprojection over the held-out frames (None without any), over
        the landmarks whose surface faces the camera in the fit (all when visible_only is
        False or no visibility is known)."""
        e = self.error_px[~self.key]
        if visible_only and self.visible is not None:
            e = e[self.visible[~self.key]]
        return float(e.mean()) if e.size else None


@functools.lru_cache(maxsize=1)
def landmark_map() -> tuple[np.ndarray, np.ndarray]:
    """(triangle (478,) int64 of anny's default topology, barycentrics (478, 3) float32)."""
    d = np.load(MAP_PATH)
    return d["face"].astype(np.int64), d["bary"].astype(np.float32)


def landmark_points(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(..., 478, 3) the FaceMesh landmarks' points on a mesh of anny's topology
    (vertices (..., V, 3), faces (F, 3))."""
    tri, bary = landmark_map()
    corners = np.asarray(vertices)[..., np.asarray(faces)[tri], :]  # (..., 478, 3, 3)
    return np.einsum("...kcd,kc->...kd", corners, bary)


def _kernel(points: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """(N, K) Gaussian weights of the K centres at N points (metres)."""
    d2 = ((points[:, None, :] - centres[None]) ** 2).sum(-1)
    return np.exp(-0.5 * d2 / SHAPE_SIGMA_M ** 2)


def spread(points: np.ndarray, centres: np.ndarray,
           displacement: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shape offsets at `points` (N, 3) from displacements (K, 3) at `centres` (K, 3):
    the kernel-weighted mean, faded to 0 where the kernel mass is below `SHAPE_FLOOR`.
    Returns (offsets (N, 3), coverage (N,) in 0..1)."""
    k = _kernel(points, centres)
    mass = k.sum(1)
    cov = np.clip(mass / (mass + SHAPE_FLOOR), 0, 1)
    cov = np.where(mass > 1e-6, cov, 0.0)
    cov = np.clip((cov - 0.5) * 2.0, 0.0, 1.0)  # 1 on the face, 0 a few sigma outside
    off = (k @ displacement) / np.maximum(mass, 1e-9)[:, None]
    return (off * cov[:, None]).astype(np.float32), cov.astype(np.float32)


def similarity_free(points: np.ndarray) -> np.ndarray:
    """(3K, 3K) float64 projector that removes from displacements (K, 3) of `points`
    (K, 3), flattened, their best small similarity motion (translation, rotation about
    the points' centre, scaling about it): what is left is the change of shape alone."""
    c = np.asarray(points, np.float64) - np.mean(points, 0)
    k = len(c)
    cols = [np.tile(e, k) for e in np.eye(3)]  # translations
    for axis in np.eye(3):  # small rotations: axis x (p - centre)
        cols.append(np.cross(axis, c).ravel())
    cols.append(c.ravel())  # scaling
    B = np.stack(cols, 1)
    return np.eye(3 * k) - B @ np.linalg.pinv(B)


def action_change(weights: torch.Tensor, when: torch.Tensor) -> torch.Tensor:
    """Mean squared change of the action weights (S, 52) between consecutive fitted frames,
    each pair's divided by how many sampled frames apart they are (`when`, (S,) sampled-frame
    indices): a random walk's variance grows with the time between two frames, and frames
    with no face between them are further apart than their order says. 0 for one frame."""
    if len(when) < 2:
        return weights.sum() * 0
    gap = (when[1:] - when[:-1]).clamp(min=1.0)
    return (((weights[1:] - weights[:-1]) ** 2).mean(1) / gap).mean()


def _pnp(P: np.ndarray, xy: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation vector and translation (camera frame) of points P (N, 3) seen at xy."""
    ok, rv, tv = cv2.solvePnP(P.astype(np.float64), xy.astype(np.float64), K, None,
                              flags=cv2.SOLVEPNP_EPNP)
    if ok:
        ok, rv, tv = cv2.solvePnP(P.astype(np.float64), xy.astype(np.float64), K, None, rv,
                                  tv, useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise RuntimeError("PnP failed on the face landmarks")
    return rv.ravel(), tv.ravel()


def fit_head(track: FaceTrack, camera: Camera, rest_vertices: np.ndarray, faces: np.ndarray,
             weights: HeadWeights = HeadWeights(), iters: tuple[int, int] = (250, 200),
             progress: Callable[[float], None] | None = None) -> HeadFit:
    """Fit pose, expressions and shape to the found frames of `track` (see the module
    docstring). rest_vertices: (V, 3) the body's rest mesh (metres, anny world); faces:
    (F, 3) anny's triangles; iters: Adam steps of the shape fit and of the all-frames
    fit."""
    used = np.flatnonzero(track.found)
    if len(used) == 0:
        raise ValueError("no frame with a face")
    names, deltas = action_deltas()
    L = FIT_LANDMARKS
    P = landmark_points(rest_vertices, faces)[:L]  # (L, 3)
    D = landmark_points(deltas, faces)[:, :L]  # (52, L, 3)
    obs = track.landmarks[used, :L, :2].astype(np.float64)  # (T, L, 2)
    height = np.maximum(track.face_height_px()[used], 1.0)
    # the camera frame of anny's world: cam = C @ x (t = 0 for `camera_for`'s camera)
    C, ct = camera.R, camera.t
    Kt = torch.tensor(camera.K, dtype=torch.float32)
    centre = P.mean(0)
    rv0, t0 = [], []
    for i in range(len(used)):
        rv, tv = _pnp(P, obs[i], camera.K)  # model -> camera
        R = cv2.Rodrigues(rv)[0]
        Rw = C.T @ R  # model -> anny world: x_w = C^T (R x + tv - ct)
        tw = C.T @ (tv - ct)
        rv0.append(cv2.Rodrigues(Rw)[0].ravel())
        t0.append(Rw @ centre + tw - centre)  # as a rotation about the face centre
    T = len(used)
    key = np.zeros(T, bool)
    key[::2] = True
    if T == 1:
        key[:] = True
    Kmat = torch.tensor(_kernel(P, P), dtype=torch.float32)
    Knorm = Kmat / Kmat.sum(1, keepdim=True)
    # a motion of the whole face is the pose's (and its size the body's): the shape keeps
    # only what no similarity motion of the landmarks explains
    free = torch.tensor(similarity_free(P), dtype=torch.float32)
    Pt = torch.tensor(P, dtype=torch.float32)
    Nt = torch.tensor(landmark_points(vertex_normals(np.asarray(rest_vertices, np.float64),
                                                     faces), faces)[:L], dtype=torch.float32)
    Dt = torch.tensor(D, dtype=torch.float32)
    ctr = torch.tensor(centre, dtype=torch.float32)
    Ct = torch.tensor(C, dtype=torch.float32)
    ctt = torch.tensor(ct, dtype=torch.float32)
    obs_t = torch.tensor(obs, dtype=torch.float32)
    scale = torch.tensor(100.0 / height, dtype=torch.float32)[:, None]

    rv = torch.nn.Parameter(torch.tensor(np.array(rv0), dtype=torch.float32))
    tr = torch.nn.Parameter(torch.tensor(np.array(t0), dtype=torch.float32))
    act = torch.nn.Parameter(torch.full((T, len(names)), -4.0))
    disp_cm = torch.nn.Parameter(torch.zeros(L, 3))
    frames_now = {"sel": torch.tensor(np.flatnonzero(key))}
    when = torch.tensor(used, dtype=torch.float32)  # sampled-frame index of each fitted frame

    def place(sel: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(pixels (S, L, 2), visibility weight (S, L) in 0..1, no gradient)."""
        w = torch.sigmoid(act[sel])  # (S, 52)
        o = (free @ (Knorm @ disp_cm).reshape(-1)).reshape(L, 3) / 100.0  # (L, 3)
        X = Pt[None] + torch.einsum("sa,ald->sld", w, Dt) + o[None]
        R = roma.rotvec_to_rotmat(rv[sel])  # (S, 3, 3)
        Xw = torch.einsum("sij,slj->sli", R, X - ctr) + ctr + tr[sel][:, None]
        Xc = Xw @ Ct.T + ctt
        uvw = Xc @ Kt.T
        with torch.no_grad():  # the surface at the landmark faces the camera, or not
            nc = torch.einsum("sij,lj->sli", R, Nt) @ Ct.T
            facing = -(nc * Xc).sum(-1) / Xc.norm(dim=-1).clamp(min=1e-6)
            vis = torch.sigmoid((facing - FACING_MIN) / 0.05)
        return uvw[..., :2] / uvw[..., 2:3].clamp(min=1e-3), vis

    def project(sel: torch.Tensor) -> torch.Tensor:
        return place(sel)[0]

    def energy(stage: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        sel = frames_now["sel"]
        xy, vis = place(sel)
        r = (xy - obs_t[sel]) * scale[sel][..., None]
        e_rep = (gmof((r ** 2).sum(-1), 3.0) * vis).sum() / vis.sum().clamp(min=1.0)
        w = torch.sigmoid(act[sel])
        e_l1 = w.mean()
        e_dt = action_change(w, when[sel])
        e_shape = (disp_cm ** 2).sum(-1).mean()
        terms = {"reprojection": e_rep, "actions_l1": e_l1, "actions_dt": e_dt,
                 "shape": e_shape}
        loss = (weights.reproj * e_rep + weights.actions_l1 * e_l1
                + weights.actions_dt * e_dt + weights.shape * e_shape)
        return loss, terms

    total = sum(iters)

    def adam(stage: int, steps: int, groups: list[tuple[torch.Tensor, float]]) -> None:
        opt = torch.optim.Adam([{"params": [p], "lr": lr} for p, lr in groups])
        for i in range(steps):
            opt.zero_grad()
            loss, _ = energy(stage)
            loss.backward()
            opt.step()
            if progress is not None:
                progress((i + 1 + (iters[0] if stage else 0)) / total)

    # Adam moves every parameter by about its rate at first: a few mm and milliradians for
    # the pose that PnP started well, more for the action logits
    adam(0, iters[0], [(rv, 0.003), (tr, 0.001), (act, 0.1), (disp_cm, 0.02)])
    disp_cm.requires_grad_(False)
    frames_now["sel"] = torch.arange(T)
    adam(1, iters[1], [(rv, 0.003), (tr, 0.001), (act, 0.1)])
    with torch.no_grad():
        pred, vis = place(torch.arange(T))
        pred, visible = pred.numpy(), vis.numpy() > 0.5
        disp = (free @ (Knorm @ disp_cm).reshape(-1)).reshape(L, 3).numpy() / 100.0
        R = roma.rotvec_to_rotmat(rv).numpy().astype(np.float64)
        tw = tr.numpy().astype(np.float64)
        w = torch.sigmoid(act).numpy().astype(np.float32)
    err = np.linalg.norm(pred - obs, axis=-1).astype(np.float32)
    world = np.tile(np.eye(4), (T, 1, 1))
    world[:, :3, :3] = R
    world[:, :3, 3] = centre + tw - np.einsum("tij,j->ti", R, centre)
    offsets, coverage = spread(np.asarray(rest_vertices, np.float64), P, disp)
    return HeadFit(used.astype(np.int64), key, world, w, tuple(names), offsets, coverage,
                   err, camera, visible)


def shape_mismatch_mm(a: HeadFit, b: HeadFit) -> float:
    """RMS distance (mm) between two head fits' shape offsets (V, 3) over the vertices both
    count as face (coverage over 0.5): how far apart two faces are, fitted on one rest
    body."""
    face = (a.coverage > 0.5) & (b.coverage > 0.5)
    d = np.linalg.norm(a.offsets[face] - b.offsets[face], axis=1)
    return float(np.sqrt((d ** 2).mean()) * 1000) if face.any() else 0.0


def head_avatar(base: Avatar, fit: HeadFit, frame_indices: np.ndarray, fps: float) -> Avatar:
    """`base` (the fused avatar: rest mesh, offsets, skin and expressions as they are)
    moved through the head video: bones ``world[t] @ rest_bone_poses``, each frame's
    expression (``base.expressions``, one weight row per fitted frame) as its frame
    offsets, the head video's camera. frame_indices: (T,) source-video index of each
    fitted frame."""
    poses = np.einsum("tij,bjk->tbik", fit.world, base.rest_bone_poses)
    frame_offsets = None if base.expressions is None else base.expressions.offsets()
    return replace(base, bone_poses=poses, camera=fit.camera,
                   frame_indices=np.asarray(frame_indices, np.int64),
                   sample_indices=fit.used.copy(), fps=float(fps),
                   frame_offsets=frame_offsets, texture=None)


def rest_body(camera: Camera, phenotype: np.ndarray | None = None) -> Avatar:
    """anny's body (default rig and topology) in its rest pose as a one-frame `Avatar`,
    no offsets: the base of a head fit without a body video. phenotype: (6,) in 0..1
    (None: anny's average, 0.5 everywhere)."""
    from worker.body import model as body

    m = body.model()
    ph = np.full(6, 0.5, np.float32) if phenotype is None else np.asarray(phenotype,
                                                                          np.float32)
    with torch.no_grad():
        out = m(phenotype_kwargs=torch.tensor(ph)[None])
    av = naked_avatar(m, out, camera, np.zeros(1), np.zeros(1), 1.0, ph)
    # the rest pose itself as the one frame (anny's zero pose is not its rest pose)
    return replace(av, bone_poses=av.rest_bone_poses[None].copy())
