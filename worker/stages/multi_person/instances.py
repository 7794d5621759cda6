"""Instance masks stage: every fitted body rendered into every frame with depth, so each
pixel of the people seen belongs to the nearest (`worker.perception.instances`); the
later stages use each person's own pixels and ignore where somebody is in front.

Returns the state with ``instances``; adds ``metrics["instance_masks"]`` (the depth order
where people overlap, and how far the instance masks moved from MediaPipe's).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from worker.context import JobContext
from worker.fitting.silhouette import iou
from worker.perception.instances import instance_masks
from worker.stages.multi_person.state import MultiPersonState
from worker.stages.state import need


def run(ctx: JobContext, state: MultiPersonState) -> MultiPersonState:
    people = need(state.people, "people")
    avatars = list(need(state.avatars, "fitted bodies"))
    observed = [p.masks for p in people.persons]
    inst = instance_masks(avatars, observed, foreground=people.foreground)
    ctx.progress(0.9)
    agree = []
    for k, p in enumerate(people.persons):
        idx = np.flatnonzero(p.found)
        agree.append(float(np.mean([iou(inst.visible[k, i], p.masks[i]) for i in idx])))
    hidden = [float(inst.hidden[k].sum() / max(1, (inst.visible[k] | inst.hidden[k]).sum()))
              for k in range(len(avatars))]
    ctx.metrics["instance_masks"] = {
        "depth_order": inst.order,
        "iou_with_mediapipe_per_person": [round(x, 4) for x in agree],
        "hidden_share_per_person": [round(x, 4) for x in hidden],
    }
    ctx.progress(1.0)
    return replace(state, instances=inst)
