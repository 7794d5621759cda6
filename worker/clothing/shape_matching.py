"""Multi-view shape matching (seed 002 Sec. 5): view-consistent part masks, then the
semantic embedded-deformation fit (`worker.clothing.deformation`), taken back into the
avatar's rest pose so the rig wears it.

1. The reference frame (`reference_frame`: seen by the most fit views, nearest the middle)
   is deformed coarse to fine (80 -> 40 -> 20 mm) to the part masks of the fit views; its
   deformed vertices are taken back to the rest pose through the inverse of each vertex's
   blended skinning transform: the avatar's offsets D (V, 3), so
   ``avatar.posed(r, refined=False)`` is the deformed reference surface.
2. Every frame, starting from the posed body plus D, gets a short fine fit to its own part
   masks; its residual, unposed the same way, is smoothed over time (a Gaussian of
   `SMOOTH_FRAMES` frames): the avatar's ``frame_offsets`` (T, V, 3).
3. `measure`: silhouette IoU and boundary error (px) of the fitted body and of the
   deformed surface on the fit and on the held-out views.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.ndimage import gaussian_filter1d

from worker.body import model as body
from worker.body import parts
from worker.body.avatar import Avatar
from worker.clothing import deformation as D
from worker.clothing.partmasks import part_masks
from worker.fitting.motion import interpolate_frames, keyframe_indices
from worker.render.camera import Camera

# The paper's levels and lambda_m; lambda_r ends at 5 instead of 0.8: measured on the
# synthetic test body (3 steps a level), 10 -> 0.8 gave 2.39 mm point-to-surface and a
# held-out IoU of 0.953, 10 -> 5 gave 1.81 mm and 0.967 (10 -> 10: 1.78 mm, 0.968).
REFERENCE_LEVELS = D.schedule((0.08, 0.04, 0.02), steps=3, lambda_r=(10.0, 5.0))
# per-frame residual: one level at 40 mm, the last weights of the schedule
FRAME_LEVELS = [D.Level(0.04, 80.0, 5.0, 2, 12.0)]
SMOOTH_FRAMES = 1.0  # Gaussian sigma of the per-frame residuals, frames
FRAME_FITS = 16  # frames (evenly spread) whose residual is fitted; the others interpolated


def skinning_transforms(avatar: Avatar, t: int) -> np.ndarray:
    """(V, 4, 4) float64 blended LBS transform of every vertex in frame t (rest -> posed),
    the matrices `worker.body.model.lbs` applies."""
    return body.skin_transforms(avatar.skin_indices, avatar.skin_weights,
                                avatar.bone_poses[t], avatar.rest_bone_poses,
                                skin=avatar.skin)


def unpose(avatar: Avatar, t: int, posed: np.ndarray) -> np.ndarray:
    """Rest-pose points (V, 3) metres that frame t's skinning maps onto `posed` (V, 3)."""
    M = skinning_transforms(avatar, t)
    return np.linalg.solve(M[:, :3, :3], (np.asarray(posed, np.float64) - M[:, :3, 3])[..., None]
                           )[..., 0]


def reference_frame(masks: np.ndarray) -> int:
    """The frame to deform fully: of those that most views (C, T, H, W) see the person in,
    the one nearest the middle of the sequence."""
    seen = np.asarray(masks).any(axis=(2, 3)).sum(0)  # (T,)
    best = np.flatnonzero(seen == seen.max())
    return int(best[np.abs(best - (len(seen) - 1) / 2).argmin()])


@dataclass
class Deformed:
    """What `deform_avatar` found. reference: frame index; surfaces: (T, V, 3) metres, each
    frame's deformed surface before temporal smoothing; targets: (C_fit, H, W) int8 part masks
    of the reference frame; levels: per-level info of the reference fit; seconds: solve time
    of the reference frame and of the whole sequence."""

    reference: int
    surfaces: np.ndarray
    targets: np.ndarray
    levels: list[dict] = field(default_factory=list)
    reference_s: float = 0.0
    sequence_s: float = 0.0


def deform_avatar(avatar: Avatar, cameras: list[Camera], masks: np.ndarray,
                  fit_views: np.ndarray, levels: list[D.Level] | None = None,
                  frame_levels: list[D.Level] | None = None, smooth: float = SMOOTH_FRAMES,
                  progress: Callable[[float], None] | None = None,
                  frame_fits: int = FRAME_FITS) -> tuple[Avatar, Deformed]:
    """The avatar deformed to the fit views' part masks (its ``offsets`` and
    ``frame_offsets`` set; `avatar` itself is not changed), and what the fit found.

    cameras: C views; masks: (C, T, H, W) bool; fit_views: (C,) bool. The per-frame
    residuals are fitted on at most `frame_fits` evenly spread frames (the reference
    frame among them) and interpolated linearly (in the rest pose) between them; the
    surfaces of the other frames are the avatar's posed with those residuals.
    """
    levels = REFERENCE_LEVELS if levels is None else levels
    frame_levels = FRAME_LEVELS if frame_levels is None else frame_levels
    fit_views = np.asarray(fit_views, bool)
    cams = [c for c, f in zip(cameras, fit_views, strict=True) if f]
    fmasks = np.asarray(masks)[fit_views]
    labels = parts.vertex_parts(avatar.skin_indices, avatar.skin_weights, avatar.bone_labels)
    adj = parts.adjacency(avatar.bone_labels, avatar.bone_parents)
    rest = avatar.rest_vertices.astype(np.float64)
    T = avatar.num_frames
    r = reference_frame(fmasks)
    share = 0.6 if T > 1 else 1.0

    def report(lo: float, span: float) -> Callable[[float], None] | None:
        return None if progress is None else (lambda p: progress(lo + span * p))

    t0 = time.perf_counter()
    start = avatar.posed(r, refined=False).astype(np.float64)
    targets = part_masks(start, avatar.faces, labels, cams, fmasks[:, r])
    res = D.fit(start, rest, avatar.faces, labels, adj, cams, targets, levels,
                progress=report(0.0, share))
    avatar = replace(avatar, offsets=(unpose(avatar, r, res.vertices) - rest).astype(np.float32))
    reference_s = time.perf_counter() - t0
    surfaces = np.empty((T, len(rest), 3))
    surfaces[r] = res.vertices
    residual = np.zeros((T, len(rest), 3))
    keys = np.union1d(keyframe_indices(T, frame_fits), [r])
    for k, t in enumerate(keys):
        if t == r:
            continue
        base = avatar.posed(int(t), refined=False).astype(np.float64)
        tg = part_masks(base, avatar.faces, labels, cams, fmasks[:, t])
        ft = D.fit(base, rest, avatar.faces, labels, adj, cams, tg, frame_levels)
        surfaces[t] = ft.vertices
        residual[t] = unpose(avatar, int(t), ft.vertices) - rest - avatar.offsets
        if progress is not None:
            progress(share + (1 - share) * (k + 1) / len(keys))
    if len(keys) < T:  # the frames between fitted ones: their residuals interpolated
        residual = interpolate_frames(residual[keys], keys, T)
    if len(keys) > 1 and smooth > 0:  # smoothed over the fitted frames' spacing
        residual = gaussian_filter1d(residual, smooth * T / len(keys), axis=0, mode="nearest")
    avatar = replace(avatar, frame_offsets=residual.astype(np.float32))
    for t in np.setdiff1d(np.arange(T), keys):
        surfaces[t] = avatar.posed(int(t)).astype(np.float64)
    return avatar, Deformed(r, surfaces, targets, res.levels, reference_s,
                            time.perf_counter() - t0)


def scores(vertices: np.ndarray, faces: np.ndarray, cameras: list[Camera], masks: np.ndarray
           ) -> tuple[float, float, int]:
    """Mean (IoU, boundary error px, pairs scored) of per-frame surfaces (n, V, 3) against
    the same frames' person masks (C, n, H, W) over all C views; a view that lost the person
    in a frame (empty mask) is not scored."""
    s = [D.silhouette_scores(v, faces, cam, masks[c, i])
         for c, cam in enumerate(cameras) for i, v in enumerate(vertices) if masks[c, i].any()]
    if not s:
        return float("nan"), float("nan"), 0
    a = np.asarray(s)
    return float(a[:, 0].mean()), float(a[:, 1].mean()), len(s)


def _num(x: float, digits: int) -> float | None:
    """Rounded for metrics.json; None when not finite (a body rendered off every image)."""
    return round(float(x), digits) if np.isfinite(x) else None


def measure(fitted: np.ndarray, deformed: np.ndarray, faces: np.ndarray,
            cameras: list[Camera], masks: np.ndarray, fit_views: np.ndarray) -> dict:
    """Fitted vs deformed silhouettes on fit and held-out views.

    fitted, deformed: (n, V, 3) surfaces of the scored frames; masks: (C, n, H, W)."""
    out = {}
    fit_views = np.asarray(fit_views, bool)
    for name, sel in (("fit_views", fit_views), ("held_out_views", ~fit_views)):
        if not sel.any():
            out[name] = None
            continue
        cams = [c for c, f in zip(cameras, sel, strict=True) if f]
        iou0, be0, n = scores(fitted, faces, cams, masks[sel])
        iou1, be1, _ = scores(deformed, faces, cams, masks[sel])
        if n == 0:
            out[name] = None
            continue
        out[name] = {"views": np.nonzero(sel)[0].tolist(), "scored": n,
                     "iou_fitted": _num(iou0, 4), "iou_deformed": _num(iou1, 4),
                     "boundary_px_fitted": _num(be0, 3), "boundary_px_deformed": _num(be1, 3)}
    return out


def preview(targets: np.ndarray) -> np.ndarray:
    """(H, C * W, 3) uint8 RGB strip of part label maps (C, H, W)."""
    return np.concatenate([parts.colorize(t) for t in targets], axis=1)
