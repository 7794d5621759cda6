"""Perception stage: everyone in every frame by iterative masking, one track per person
(`worker.perception.people`); refuses a video with nobody in it.

Returns the state with ``people``; writes ``keypoints.json`` (one document per person)
and ``preview.png`` (each person's mask and skeleton in their own colour).
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from api_schemas.errors import DoppelError, ErrorCode
from worker.context import JobContext
from worker.export.preview import PERSON_COLORS
from worker.perception.people import appearance_switches, detect_people
from worker.perception.pose import fully_in_view
from worker.perception.preview import draw, keypoints_doc
from worker.stages.multi_person.state import MultiPersonState
from worker.stages.state import need


def run(ctx: JobContext, state: MultiPersonState) -> MultiPersonState:
    frames = need(state.frames, "frames")
    opts = state.options
    people = detect_people(frames, opts.max_people, ctx.settings.min_visible_landmarks,
                           lambda f: ctx.progress(0.9 * f))
    n = len(frames.images)
    if not people.persons:
        raise DoppelError(ErrorCode.no_person,
                          f"nobody was found in more than a glimpse of the {n} frames",
                          "check lighting and framing: the whole body should be in view")
    switches = appearance_switches(frames, people)
    ctx.metrics["perception"] = {
        "frames": n,
        "people": len(people.persons),
        # the headline's (`worker.runner.headline`): the people's mean share of frames found
        "detection_rate": float(np.mean([p.found.mean() for p in people.persons])),
        "people_per_frame": people.detections.tolist(),
        "tracks": people.tracks,
        "glimpses_dropped": people.glimpses,
        "people_left_out": people.left_out,
        "identity_switches_by_colour": switches,
        "per_person": [{
            "frames_found": int(p.found.sum()),
            "frames_fully_in_view": int(fully_in_view(p.landmarks[p.found], frames.size).sum()),
            "mean_mask_area": float(p.masks[p.found].mean()),
        } for p in people.persons],
    }
    if people.left_out:
        more = "1 more person was" if people.left_out == 1 else \
            f"{people.left_out} more people were"
        ctx.warn(f"{more} seen and left out; the {len(people.persons)} most prominent are "
                 "reconstructed (raise max_people for more)")
    if len(people.persons) == 1 and not people.left_out:
        ctx.metrics["perception"]["note"] = "one person found: one avatar"
        ctx.warn("only one person was found: one avatar is made")
    if switches:
        ctx.warn(f"the people's colours suggest {switches} identity switches between tracks")
    ctx.publish_json("keypoints.json", {"people": [keypoints_doc(frames, p)
                                                   for p in people.persons]})
    preview = ctx.workdir / "preview.png"
    cv2.imwrite(str(preview), cv2.cvtColor(contact_sheet(frames.images, people.persons),
                                           cv2.COLOR_RGB2BGR))
    ctx.publish(preview.name, preview, "image/png")
    ctx.progress(1.0)
    return replace(state, people=people)


def contact_sheet(images: list[np.ndarray], persons: list, count: int = 4, side: int = 384
                  ) -> np.ndarray:
    """Up to `count` evenly spaced frames with everyone's masks, each person tinted in
    their colour (`PERSON_COLORS`), and skeletons; (side, W, 3) uint8 RGB."""
    n = len(images)
    tiles = []
    for i in np.unique(np.linspace(0, n - 1, min(count, n)).round().astype(int)):
        tile = images[i].copy()
        for k, p in enumerate(persons):
            if p.found[i]:
                m = p.masks[i] > 0
                tint = np.array(PERSON_COLORS[k % len(PERSON_COLORS)], np.float32)
                tile[m] = (0.6 * tile[m] + 0.4 * tint).astype(np.uint8)
                tile = draw(tile, p.landmarks[i], None)
        s = side / tile.shape[0]
        tiles.append(cv2.resize(tile, (round(tile.shape[1] * s), side),
                                interpolation=cv2.INTER_AREA))
    return np.concatenate(tiles, axis=1)
