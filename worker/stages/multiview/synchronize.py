"""Synchronisation (opt-in, ``options.synchronize``): finding and removing frame offsets
between views that were started or cut by hand.

A person moving at 2 m/s is several centimetres away from where the other views saw them
when one view runs a few frames late, and no body then meets every view. This stage
decodes every frame of a window of up to `WINDOW_FRAMES` consecutive source frames (the
middle of the clip) in every view, detects the person (`worker.perception.pose.detect`), drops the
detections of somebody else (`worker.multiview.skeleton.other_person`, against a first triangulation
with every offset zero), and searches each view's integer offset against the first fit
view (`worker.multiview.sync.estimate_offsets`; all views: the timing is the data's, not the
fit's). When the offsets lower the views' disagreement clearly, every view's sampled
frames are decoded again at the reference's frames plus its offset.

Short windows mislead: on the Pose2Sim capture 30 frames gave offsets at the search
bound, 50 gave 1 to 4 frames, the whole 100 frames 2 frames for cam03 and 0 for the rest.
The cost is a detection per frame of the window and view. The detections of the views'
sampled frames are handed to the perception stage (``window_detections``), which then
does not detect them again: a job whose sampled frames all lie in the window pays for the
window's other frames only.

The same detections then refine the rig's calibration (`worker.multiview.refinement.refine`:
a bundle adjustment of every camera's pose, principal point and focal length near the
file's, over the window's frames once synchronised, the job's own sampled frames left out so
that a held-out view is not scored on what moved its camera), kept when it lowers the
views' leave-one-out disagreement on held-back frames by 10 % (when fewer than
`MIN_REFINE_FRAMES` others remain, the sampled frames are used too, and said so). On the
real Pose2Sim capture it took the job frames' leave-one-out disagreement from 13.9 / 10.3
/ 16.5 / 14.1 px to 8.8 / 8.5 / 9.8 / 12.5 (cam01..04).

Returns the state with its views' frames decoded again when offsets are applied and the
cameras moved when the refinement is applied; adds ``metrics["synchronization"]``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from doppel.media import Frames
from worker.context import JobContext
from worker.multiview import refinement, sync
from worker.multiview.refinement import camera_move
from worker.multiview.skeleton import (
    AGREEMENT_RADIUS,
    INLIER_SHARE,
    other_person,
    triangulate,
    unswap,
    view_targets,
)
from worker.multiview.views import decode_at
from worker.perception.pose import Perception, detect
from worker.render.camera import Camera
from worker.stages.multiview.state import MultiviewState, Views
from worker.stages.state import need

WINDOW_FRAMES = 120  # consecutive source frames searched (the whole clip when shorter)
MAX_OFFSET_S = 0.2  # the largest offset searched, seconds
# offsets are applied only when they lower the mean disagreement by this share and px
MIN_GAIN_SHARE = 0.05
MIN_GAIN_PX = 0.5
# the rig's refinement leaves the job's sampled frames out when this many others remain
MIN_REFINE_FRAMES = 20


def run(ctx: JobContext, state: MultiviewState) -> MultiviewState:
    views = need(state.views, "views")
    frames, names, cams = views.frames, views.names, views.cameras
    ref = views.first_fit

    def decode(c: int, indices: list[int]) -> Frames:
        return decode_at(views.sources[c], views.calibration[c], cams[c], indices,
                         ctx.settings.max_frame_side)

    total, fps = frames[ref].total, frames[ref].source_fps
    n = min(total, WINDOW_FRAMES)
    start = (total - n) // 2
    window = list(range(start, start + n))
    C = len(frames)
    xy, conf, pers = [], [], []
    for c in range(C):
        per = detect(decode(c, window), ctx.settings.min_visible_landmarks,
                     lambda p, c=c: ctx.progress(0.8 * (c + p) / C), smooth=False)
        a, b = view_targets([per], np.arange(n))
        xy.append(a[0])
        conf.append(b[0])
        pers.append(per)
    xy_a, conf_a = np.stack(xy).astype(np.float64), np.stack(conf)
    tau = INLIER_SHARE * max(cams[0].width, cams[0].height)
    X, _ = triangulate(cams, xy_a, conf_a, tau)
    other = other_person(cams, X, xy_a, conf_a, AGREEMENT_RADIUS * tau)
    conf_a = np.where(other[..., None], 0.0, conf_a)
    offsets, info = sync.estimate_offsets(cams, xy_a, conf_a, round(MAX_OFFSET_S * fps), ref)
    before, after = info["disagreement_px_before"], info["disagreement_px_after"]
    gain = before - after
    applied = bool(offsets.any()) and bool(np.isfinite(gain)) and gain >= MIN_GAIN_PX and \
        gain >= MIN_GAIN_SHARE * before
    if applied:
        lo, hi = max(0, -int(offsets.min())), total - max(0, int(offsets.max()))
        base = np.unique(np.clip(frames[ref].indices, lo, hi - 1))
        new = []
        for c in range(C):
            new.append(decode(c, [int(i) for i in base + offsets[c]]))
            ctx.progress(0.8 + 0.2 * (c + 1) / C)
        k = min(len(f.images) for f in new)  # a view that ended early: keep the common
        new = [_first(f, k) for f in new]
        views = replace(views, frames=new)
        ctx.warn("the views were not synchronised: " + ", ".join(
            f"{nm} {int(o):+d}" for nm, o in zip(names, offsets, strict=True) if o) +
            f" frames (at {fps:g} fps) against {names[ref]}, removed")
    cams, refined = _refine_rig(views, xy_a, conf_a, offsets if applied else
                                np.zeros_like(offsets), window, tau)
    if refined["applied"]:
        views = replace(views, cameras=cams, records=[
            r | {"K": c.K.tolist(), "R": c.R.tolist(), "t": c.t.tolist(), "refined": mv}
            for r, c, mv in zip(views.records, cams, refined["moves"].values(), strict=True)])
    kept = [_sampled(per, f.indices, start) for per, f in zip(pers, views.frames, strict=True)]
    del pers
    ctx.metrics["synchronization"] = {
        "window_frames": [window[0], window[-1]],
        "detections_reused": {nm: k is not None for nm, k in zip(names, kept, strict=True)},
        "offsets_frames": {nm: int(o) for nm, o in zip(names, offsets, strict=True)},
        "offsets_s": {nm: round(float(o) / fps, 4)
                      for nm, o in zip(names, offsets, strict=True)},
        "applied": applied,
        "frames_of_another_person": {nm: int(k) for nm, k in zip(names, other.sum(1),
                                                                 strict=True)},
        "disagreement_px_before": round(float(before), 2),
        "disagreement_px_after": round(float(after), 2),
        "camera_refinement": refined,
    }
    ctx.progress(1.0)
    return replace(state, views=views, window_detections=kept)


def _sampled(per: Perception, indices: np.ndarray, start: int) -> Perception | None:
    """The window's detections `per` (window frame i is source frame start + i) of a
    view's sampled source frames `indices` (N,), or None when the window lacks one."""
    pos = np.asarray(indices, np.int64) - start
    if len(pos) == 0 or pos.min() < 0 or pos.max() >= len(per.found):
        return None
    return Perception(per.landmarks[pos], per.world[pos], per.masks[pos], per.found[pos])


def _refine_rig(views: Views, xy: np.ndarray, conf: np.ndarray,
                offsets: np.ndarray, window: list[int], tau: float
                ) -> tuple[list[Camera], dict]:
    """Every camera's bundle adjustment from the window's detections xy (C, N, J, 2), conf
    (C, N, J) once shifted by offsets (C,), leaving out the job's sampled frames: the
    cameras (moved when applied) and the report."""
    cams, names = views.cameras, views.names
    lo = max(0, -int(offsets.min()))
    hi = min(len(window), len(window) - int(offsets.max()))
    xs = np.stack([xy[c, lo + o:hi + o] for c, o in enumerate(offsets)])
    cs = np.stack([conf[c, lo + o:hi + o] for c, o in enumerate(offsets)])
    sampled = np.isin(np.asarray(window[lo:hi]), views.frames[views.first_fit].indices)
    left_out = (~sampled).sum() >= MIN_REFINE_FRAMES
    if left_out:
        xs, cs = xs[:, ~sampled], cs[:, ~sampled]
    xs, cs, _ = unswap(cams, xs, cs, AGREEMENT_RADIUS * tau)
    moves, info = refinement.refine(cams, xs, cs, tau)
    info |= {"frames": int(xs.shape[1]), "sampled_frames_left_out": bool(left_out),
             "moves": {n: camera_move(m) for n, m in zip(names, moves, strict=True)}}
    return (refinement.moved(cams, moves) if info["applied"] else cams), info


def _first(f: Frames, k: int) -> Frames:
    return replace(f, images=f.images[:k], indices=f.indices[:k])
