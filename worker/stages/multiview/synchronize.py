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
The cost is a detection per frame of the window and view (about 3x a default job's
perception for 4 views of 100 frames), so this is off unless asked for.

Returns the state with its views' frames decoded again when offsets are applied; adds
``metrics["synchronization"]``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from doppel.media import Frames
from worker.context import JobContext
from worker.multiview import sync
from worker.multiview.skeleton import (
    AGREEMENT_RADIUS,
    INLIER_SHARE,
    other_person,
    triangulate,
    view_targets,
)
from worker.multiview.views import decode_at
from worker.perception.pose import detect
from worker.stages.multiview.state import MultiviewState
from worker.stages.state import need

WINDOW_FRAMES = 120  # consecutive source frames searched (the whole clip when shorter)
MAX_OFFSET_S = 0.2  # the largest offset searched, seconds
# offsets are applied only when they lower the mean disagreement by this share and px
MIN_GAIN_SHARE = 0.05
MIN_GAIN_PX = 0.5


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
    xy, conf = [], []
    for c in range(C):
        per = detect(decode(c, window), ctx.settings.min_visible_landmarks,
                     lambda p, c=c: ctx.progress(0.8 * (c + p) / C))
        a, b = view_targets([per], np.arange(n))  # one view at a time: its masks go
        xy.append(a[0])
        conf.append(b[0])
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
    ctx.metrics["synchronization"] = {
        "window_frames": [window[0], window[-1]],
        "offsets_frames": {nm: int(o) for nm, o in zip(names, offsets, strict=True)},
        "offsets_s": {nm: round(float(o) / fps, 4)
                      for nm, o in zip(names, offsets, strict=True)},
        "applied": applied,
        "frames_of_another_person": {nm: int(k) for nm, k in zip(names, other.sum(1),
                                                                 strict=True)},
        "disagreement_px_before": round(float(before), 2),
        "disagreement_px_after": round(float(after), 2),
    }
    ctx.progress(1.0)
    return replace(state, views=views)


def _first(f: Frames, k: int) -> Frames:
    return replace(f, images=f.images[:k], indices=f.indices[:k])
