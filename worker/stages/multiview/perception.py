"""Multi-view perception stage: MediaPipe Pose per view (`worker.perception.pose.detect`).

First everyone on a few probe frames of every view, matched across views
(`worker.multiview.association`): when two or more people are in the capture, a warning
says how many and every view follows the most central one. A frame is fitted when the
person is found in at least two fit views. With one person, a view whose sampled frames
the synchronization stage already looked at keeps its detections (on consecutive frames,
so MediaPipe's tracker saw the motion between them) instead of detecting again. Returns
the state with ``detections`` (`Detections`, on the undistorted frames); writes
``keypoints.json`` (one entry per view) and ``preview.png`` (one contact sheet row per
view).
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from api_schemas.errors import DoppelError, ErrorCode
from worker.context import JobContext
from worker.export.preview import write_png
from worker.multiview import association
from worker.perception.pose import Perception, detect
from worker.perception.preview import contact_sheet, keypoints_doc
from worker.stages.multiview.state import Detections, MultiviewState
from worker.stages.state import need


def run(ctx: JobContext, state: MultiviewState) -> MultiviewState:
    views = need(state.views, "views")
    frames, fit, names = views.frames, views.fit, views.names
    C = len(frames)
    found = association.find_people(frames, views.cameras, ctx.settings.min_visible_landmarks)
    ctx.progress(0.1)
    tracks: list = [None] * C
    if found.count >= 2:
        tracks = [association.crop_track(found, cam, len(f.images))
                  for cam, f in zip(views.cameras, frames, strict=True)]
        ctx.warn(f"{found.count} people are in the capture (seen by two or more cameras); "
                 "the most central one, nearest the point the cameras look at, is "
                 "reconstructed")
    # the synchronization's detections of these frames, when it had them all (one person:
    # it followed the most prominent, as `detect` does without a track)
    reuse = state.window_detections if found.count < 2 and state.window_detections \
        else [None] * C
    pers: list[Perception] = []
    for c, f in enumerate(frames):
        r = reuse[c]
        pers.append(r if r is not None and len(r.found) == len(f.images) else
                    detect(f, ctx.settings.min_visible_landmarks,
                           lambda p, c=c: ctx.progress(0.1 + (c + p) / C * 0.8),
                           track=tracks[c], smooth=False))
    seen = np.stack([p.found for p in pers])  # (C, N)
    fitted = np.flatnonzero(seen[fit].sum(0) >= 2)
    ctx.metrics["perception"] = {
        "views": {n: {"frames_with_person": int(p.found.sum()),
                      "detection_rate": p.detection_rate} for n, p in zip(names, pers,
                                                                         strict=True)},
        "frames": int(seen.shape[1]),
        "detection_rate": float(seen.mean()),
        "frames_fitted": int(len(fitted)),
        "views_from_synchronization": [n for n, r in zip(names, reuse, strict=True)
                                       if r is not None],
        "people": {"count": found.count, "per_probe_frame": found.counts.tolist(),
                   "probe_frames": found.probes.tolist(),
                   "reconstructed": "the most central" if found.count >= 2 else
                   "the most prominent in each view",
                   "doc": "people seen by two or more views on the probe frames, matched "
                          "across views by epipolar consistency"},
    }
    if len(fitted) == 0:
        raise DoppelError(ErrorCode.no_person,
                          "no frame shows the person in two or more of the fit views",
                          "make sure the whole body is in view of at least two cameras")
    det = Detections(per_view=pers, fitted=fitted.astype(np.int64),
                     images=np.stack([np.stack([f.images[i] for i in fitted])
                                      for f in frames]),
                     masks=np.stack([p.masks[fitted] > 0 for p in pers]))
    ctx.publish_json("keypoints.json", {
        "format": "multiview: one mediapipe-pose-33 record per view",
        "views": {n: keypoints_doc(f, p) for n, f, p in zip(names, frames, pers,
                                                               strict=True)}})
    rows = [contact_sheet(f, p, count=4, side=256) for f, p in zip(frames, pers, strict=True)]
    w = max(r.shape[1] for r in rows)
    sheet = np.concatenate([cv2.copyMakeBorder(r, 0, 0, 0, w - r.shape[1], cv2.BORDER_CONSTANT)
                            for r in rows])
    ctx.publish("preview.png", write_png(ctx.workdir / "preview.png", sheet), "image/png")
    ctx.progress(1.0)
    return replace(state, detections=det, window_detections=None)
