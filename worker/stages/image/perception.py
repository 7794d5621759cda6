"""Perception stage: MediaPipe landmarks, world landmarks and the person mask in the photo
(`worker.perception.pose`); refuses a photo with nobody, or nobody whole, in it, and warns
when somebody else is in it too (the most prominent person is kept).

Returns the state with ``perception``; writes ``keypoints.json`` and ``preview.png``.
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from api_schemas.errors import DoppelError, ErrorCode
from worker.context import JobContext
from worker.perception.pose import VISIBLE, detect, detect_static, fully_in_view, other_people
from worker.perception.preview import contact_sheet, keypoints_doc
from worker.stages.image.state import ImageState
from worker.stages.state import need

HINT = "take the photo so the whole body, head to feet, is in the picture"


def run(ctx: JobContext, state: ImageState) -> ImageState:
    frames = need(state.frames, "frames")
    per = detect(frames, ctx.settings.min_visible_landmarks, lambda f: ctx.progress(0.6 * f))
    if not per.found[0]:
        # nobody, or a person too little of whom is seen to pass the gates
        got = detect_static(frames.images[0])
        if got is None or (got[0][:, 3] > VISIBLE).mean() < 0.25:
            raise DoppelError(ErrorCode.no_person, "no person was found in the photo",
                              "check the lighting; the person should face the camera")
        raise DoppelError(ErrorCode.person_not_in_view,
                          "a person is in the photo but too little of the body is seen", HINT)
    if not fully_in_view(per.landmarks, frames.size)[0] or _cut_by_border(per.masks[0]):
        raise DoppelError(ErrorCode.person_not_in_view,
                          "the person is cut by the photo's border (head, hands or feet)", HINT)
    ctx.progress(0.7)
    crowd = other_people(frames, per, probes=1)
    if crowd:
        ctx.warn("several people are in the photo; the most prominent one is reconstructed")
    ctx.metrics["perception"] = {
        "frames": 1,
        "detection_rate": 1.0,
        "visible_landmarks": int((per.landmarks[0, :, 3] > VISIBLE).sum()),
        "mask_area": float(per.masks[0].mean()),
        "another_person": bool(crowd),
    }
    ctx.publish_json("keypoints.json", keypoints_doc(frames, per))
    preview = ctx.workdir / "preview.png"
    cv2.imwrite(str(preview), cv2.cvtColor(contact_sheet(frames, per), cv2.COLOR_RGB2BGR))
    ctx.publish(preview.name, preview, "image/png")
    ctx.progress(1.0)
    return replace(state, perception=per)


BORDER_SHARE = 0.15  # a mask touching the border over this share of the body's width is cut


def _cut_by_border(mask: np.ndarray) -> bool:
    """Whether the person mask (H, W) runs into the top or bottom border over a stretch
    wider than `BORDER_SHARE` of the person's width (a body cut at the head or the feet;
    a hand at a side border is left to the landmarks)."""
    cols = np.flatnonzero(mask.any(0))
    if len(cols) == 0:
        return False
    width = cols[-1] - cols[0] + 1
    return bool(max(mask[0].sum(), mask[-1].sum()) > BORDER_SHARE * width)
