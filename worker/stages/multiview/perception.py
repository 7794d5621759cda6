"""Multi-view perception stage: MediaPipe Pose per view (`worker.perception.pose.detect`).

A frame is fitted when the person is found in at least two fit views. Returns the state
with ``detections`` (`Detections`, on the undistorted frames); writes ``keypoints.json``
(one entry per view) and ``preview.png`` (one contact sheet row per view).
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from api_schemas.errors import DoppelError, ErrorCode
from worker.context import JobContext
from worker.export.preview import write_png
from worker.perception.pose import Perception, detect
from worker.perception.preview import contact_sheet, keypoints_doc
from worker.stages.multiview.state import Detections, MultiviewState
from worker.stages.state import need


def run(ctx: JobContext, state: MultiviewState) -> MultiviewState:
    views = need(state.views, "views")
    frames, fit, names = views.frames, views.fit, views.names
    C = len(frames)
    pers: list[Perception] = []
    for c, f in enumerate(frames):
        pers.append(detect(f, ctx.settings.min_visible_landmarks,
                           lambda p, c=c: ctx.progress((c + p) / C * 0.9)))
    found = np.stack([p.found for p in pers])  # (C, N)
    fitted = np.flatnonzero(found[fit].sum(0) >= 2)
    ctx.metrics["perception"] = {
        "views": {n: {"frames_with_person": int(p.found.sum()),
                      "detection_rate": p.detection_rate} for n, p in zip(names, pers,
                                                                         strict=True)},
        "frames": int(found.shape[1]),
        "detection_rate": float(found.mean()),
        "frames_fitted": int(len(fitted)),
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
    return replace(state, detections=det)
