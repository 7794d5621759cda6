"""Multi-view perception: MediaPipe Pose per view (`worker.stages.perception.detect`).

A frame is fitted when the person is found in at least two fit views. Leaves
``ctx.data["view_perception"]`` (C `Perception`, on the undistorted frames),
``["fitted_frames"]`` ((T,) int64 sample indices), ``["view_images"]`` ((C, T, H, W, 3)
uint8), ``["view_masks"]`` ((C, T, H, W) bool) and ``["perception"]`` (the first fit
view's, for the texture and export stages); writes ``keypoints.json`` (one entry per view)
and ``preview.png`` (one contact sheet row per view).
"""

from __future__ import annotations

import cv2
import numpy as np

from api_schemas.errors import DoppelError, ErrorCode
from doppel.media import Frames
from worker.context import JobContext
from worker.export.preview import write_png
from worker.stages.perception import Perception, contact_sheet, detect, keypoints_doc


def run(ctx: JobContext) -> None:
    frames: list[Frames] = ctx.data["view_frames"]
    fit = ctx.data["fit_views"]
    names = ctx.data["view_names"]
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
    ctx.data["view_perception"] = pers
    ctx.data["fitted_frames"] = fitted.astype(np.int64)
    ctx.data["view_images"] = np.stack([np.stack([f.images[i] for i in fitted])
                                        for f in frames])
    ctx.data["view_masks"] = np.stack([p.masks[fitted] > 0 for p in pers])
    ctx.data["perception"] = pers[int(np.flatnonzero(fit)[0])]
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
