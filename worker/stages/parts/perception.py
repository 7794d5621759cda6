"""Perception: the body video's landmarks and masks as the monocular job finds them
(`worker.stages.monocular.perception`), and the head video's face: FaceDetection then
FaceMesh on a 2x crop (`worker.perception.face`); refuses a head video with no face
(``no_face``); each hand close-up's MediaPipe Hands landmarks (`worker.perception.hands`,
the side its role says; ``no_hand`` when no frame shows it).

With both videos the body video's face is looked for too (``body_face``), for the identity
check of the head fit. Returns the state with ``body.perception``, ``face`` and
``body_face``, each hand's ``detection``; adds ``metrics["perception"]`` (the body's),
``metrics["face_perception"]`` and ``metrics["hand_perception"]``.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from api_schemas.errors import DoppelError, ErrorCode
from worker.context import JobContext
from worker.perception.face import detect_faces
from worker.perception.hands import detect_hand
from worker.stages.monocular import perception as body_perception
from worker.stages.parts.state import PartsState, Share, share

MIN_FOUND_RATE = 0.5  # warn below this share of frames with the face or the hand


def run(ctx: JobContext, state: PartsState) -> PartsState:
    body = state.body
    both = body is not None and state.head_frames is not None
    split = 0.6 if both else 1.0
    if body is not None:
        body = body_perception.run(Share(ctx, 0.0, split), body)
    face = body_face = None
    if both:
        body_face = detect_faces(body.frames.images, share(ctx, split, 0.7))
        split = 0.7
    if state.head_frames is not None:
        frames = state.head_frames
        t0 = time.perf_counter()
        face = detect_faces(frames.images, share(ctx, split, 1.0))
        wall = time.perf_counter() - t0
        n, hits = len(face.found), int(face.found.sum())
        ctx.metrics["face_perception"] = {
            "frames": n,
            "frames_with_face": hits,
            "detection_rate": face.detection_rate,
            "face_height_px_median": float(np.nanmedian(face.face_height_px())) if hits
            else None,
            "frame_size": list(frames.size),
            "ms_per_frame": round(1000 * wall / max(n, 1), 2),
        }
        if hits == 0:
            raise DoppelError(ErrorCode.no_face,
                              f"no face found in any of the {n} frames of the head video "
                              f"{state.roles.head if state.roles else ''}".rstrip(),
                              "film the head close up, face towards the camera for part of "
                              "the video, in good light")
        if face.detection_rate < MIN_FOUND_RATE:
            ctx.warn(f"a face was found in only {hits} of {n} head frames; the others are "
                     "dropped")
    hands = {}
    for side, hand in state.hands.items():
        frames = hand["frames"]
        det = detect_hand(frames.images, side=side[0].upper(), static=hand["photo"])
        ctx.metrics.setdefault("hand_perception", {})[side] = {
            "file": hand["file"], "frames": len(det.found),
            "frames_with_hand": int(det.found.sum()), "detection_rate": det.detection_rate}
        if det.detection_rate < MIN_FOUND_RATE:
            ctx.warn(f"the {side} hand was found in only {int(det.found.sum())} of "
                     f"{len(det.found)} frames of {hand['file']}")
        hands[side] = hand | {"detection": det}
    ctx.progress(1.0)
    return replace(state, body=body, face=face, body_face=body_face, hands=hands or state.hands)
