"""Ingest: which uploaded file is which part (`api_schemas.parts.assign_roles`, the API's
own rule), then each video probed, decoded and sampled as a monocular job's
(`worker.stages.monocular.ingest.read_video`); a hand may be a photo.

Returns the state with ``roles``, ``body`` (a monocular state holding the body video's
frames), ``head_frames``, each hand's ``frames``; adds ``metrics["input"]`` (the body
video's, else the head's), ``metrics["head_input"]``, ``metrics["hand_input"]`` and
``metrics["parts"]`` (the roles).
"""

from __future__ import annotations

from dataclasses import replace

from api_schemas.parts import assign_roles
from doppel import media
from worker.context import JobContext
from worker.stages.monocular.ingest import read_video
from worker.stages.monocular.state import MonocularState
from worker.stages.parts.state import PartsState, Share, body_options


def run(ctx: JobContext, state: PartsState) -> PartsState:
    opts = state.options
    by_name = {p.name: p for p in ctx.inputs}
    roles = assign_roles([p.name for p in ctx.inputs], opts.body, opts.head, opts.hands)
    ctx.metrics["parts"] = {"body": roles.body, "head": roles.head, "hands": roles.hands}
    body = head_frames = None
    if roles.body:
        frames, ctx.metrics["input"] = read_video(Share(ctx, 0.0, 0.5), by_name[roles.body],
                                                  opts.max_frames)
        body = MonocularState(options=body_options(opts), frames=frames)
    if roles.head:
        head_frames, info = read_video(Share(ctx, 0.5, 1.0), by_name[roles.head],
                                       opts.head_max_frames)
        ctx.metrics["head_input"] = info
        ctx.metrics.setdefault("input", info)
    hands: dict[str, dict] = {}
    for side, name in roles.hands.items():
        path = by_name[name]
        kind = media.probe(path)
        if kind in media.PHOTO_TYPES:
            frames = media.read_photo(path, ctx.settings.max_frame_side)
            info = {"media_type": kind, "frame_size": list(frames.size)}
        else:
            frames, info = read_video(ctx, path, opts.hand_max_frames)
        ctx.metrics.setdefault("hand_input", {})[side] = info
        hands[side] = {"file": name, "frames": frames, "photo": kind in media.PHOTO_TYPES}
    ctx.progress(1.0)
    return replace(state, roles=roles, body=body, head_frames=head_frames, hands=hands)
