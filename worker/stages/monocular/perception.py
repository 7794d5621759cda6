"""Perception stage: MediaPipe landmarks, world landmarks and the person mask per frame
(`worker.perception`), one person kept; refuses a video where nobody, or nobody whole, is
in view.

Returns the state with ``perception``; writes ``keypoints.json`` and ``preview.png``, and
stores the masks as the intermediate ``work/masks.npz``.
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from api_schemas.errors import DoppelError, ErrorCode
from worker.context import JobContext
from worker.perception.pose import VISIBLE, detect, fully_in_view, other_people
from worker.perception.preview import contact_sheet, keypoints_doc
from worker.perception.tracking import keep_one_person, recover_lost
from worker.stages.monocular.state import MonocularState
from worker.stages.state import need


def run(ctx: JobContext, state: MonocularState) -> MonocularState:
    frames = need(state.frames, "frames")
    per = detect(frames, ctx.settings.min_visible_landmarks, ctx.progress)
    per, switched = keep_one_person(per, frames.times_s)
    per, recovered = recover_lost(frames, per, ctx.settings.min_visible_landmarks)
    n, hits = len(per.found), int(per.found.sum())
    ctx.metrics["perception"] = {
        "frames": n,
        "frames_with_person": hits,
        "frames_lost": n - hits,
        "detection_rate": per.detection_rate,
        "mean_visible_landmarks": float(np.nanmean((per.landmarks[..., 3] > VISIBLE).sum(-1)))
        if hits else 0.0,
        "mean_mask_area": float(per.masks[per.found].mean()) if hits else 0.0,
        "frames_of_another_person": switched,
        "frames_recovered": recovered,
    }
    if per.detection_rate < ctx.settings.min_detection_rate:
        raise DoppelError(
            ErrorCode.no_person if hits == 0 else ErrorCode.person_not_in_view,
            f"no person found in {n - hits} of {n} frames" if hits == 0 else
            f"a person was found in only {hits} of {n} frames",
            "check lighting and framing: the whole body should be in view",
        )
    full = fully_in_view(per.landmarks[per.found], frames.size)
    ctx.metrics["perception"]["frames_fully_in_view"] = int(full.sum())
    if full.sum() == 0:
        raise DoppelError(
            ErrorCode.person_not_in_view,
            f"the person is never fully in view (head, hands and feet) in any of {hits} frames",
            "step back or zoom out so the whole body, head to feet, is in the picture",
        )
    if full.mean() < 0.5:
        ctx.warn(f"the whole body is in view in only {int(full.sum())} of {hits} frames")
    if switched:
        ctx.warn(f"the tracker followed somebody else in {switched} frames; those frames "
                 "are dropped")
    if hits < n:
        ctx.warn(f"the person was lost in {n - hits} of {n} frames; those frames are dropped")
    crowd = other_people(frames, per)
    ctx.metrics["perception"]["probes_with_another_person"] = crowd
    if crowd >= 2:
        ctx.warn("several people are in view; the most prominent tracked person is "
                 "reconstructed (a multi_person job reconstructs each of them)")
    ctx.publish_json("keypoints.json", keypoints_doc(frames, per))
    preview = ctx.workdir / "preview.png"
    cv2.imwrite(str(preview), cv2.cvtColor(contact_sheet(frames, per), cv2.COLOR_RGB2BGR))
    ctx.publish(preview.name, preview, "image/png")
    masks_path = ctx.workdir / "masks.npz"
    np.savez_compressed(masks_path, masks=per.masks, found=per.found)
    ctx.save_work(masks_path.name, masks_path, "application/octet-stream")
    return replace(state, perception=per)
