"""Consensus shape stage: each person's clothed offsets D from their own key frames
(`worker.clothing.consensus`), aimed at their visible pixels plus those hidden behind
somebody else (so an occluded arm is not shaved off); the other frames where they were
seen are held out and
scored on the pixels nobody else covers in front (`worker.perception.instances.visible_iou`).

Returns the state with the clothed ``avatars`` and the ``instances`` rendered again from
them; adds ``metrics["consensus_shape"]``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from worker.clothing.consensus import consensus, split_frames
from worker.context import JobContext
from worker.perception.instances import instance_masks, visible_iou
from worker.stages.multi_person.state import MultiPersonState
from worker.stages.state import need


def held_out_iou(av, inst, k: int, frames: np.ndarray) -> list[float]:
    """Person k's silhouette IoU in avatar frames `frames`, on pixels where nobody else is
    in front."""
    return [visible_iou(av, int(t), inst.visible[k, av.sample_indices[t]],
                        inst.hidden[k, av.sample_indices[t]]) for t in frames]


def run(ctx: JobContext, state: MultiPersonState) -> MultiPersonState:
    avatars = need(state.avatars, "fitted bodies")
    inst = need(state.instances, "instance masks")
    people = need(state.people, "people")
    targets = inst.fit_masks()
    P = len(avatars)
    out, per_person = [], []
    for k, naked in enumerate(avatars):
        seen = np.flatnonzero(people.persons[k].found[naked.sample_indices])
        keys, held = (seen[f] for f in split_frames(len(seen)))  # no interpolated frames
        before = held_out_iou(naked, inst, k, held)
        av = consensus(naked, targets[k], keys,
                       progress=lambda f, k=k: ctx.progress(0.95 * (k + f) / P))
        after = held_out_iou(av, inst, k, held)
        mag = np.linalg.norm(av.offsets, axis=1)
        out.append(av)
        per_person.append({
            "key_frames": keys.tolist(),
            "held_out_frames": held.tolist(),
            "iou_held_out_naked": float(np.mean(before)) if len(held) else None,
            "iou_held_out": float(np.mean(after)) if len(held) else None,
            "iou_held_out_per_frame": [round(x, 4) for x in after],
            "offset_mm_mean": float(mag.mean() * 1000),
            "offset_mm_max": float(mag.max() * 1000),
        })
    # the clothed bodies follow the silhouettes better: the instance masks again from them
    # (seed 003's progressive instance segmentation), for the texture and the scores
    people_masks = [p.masks for p in people.persons]
    inst = instance_masks(out, people_masks, with_offsets=True,
                          foreground=people.foreground)
    ctx.progress(1.0)
    scored = [p["iou_held_out"] for p in per_person if p["iou_held_out"] is not None]
    ctx.metrics["consensus_shape"] = {
        "per_person": per_person,
        # the headline's (`worker.runner.headline`): the worst-reconstructed person's
        "iou_held_out": float(min(scored)) if scored else None,
        "scored_on": "pixels where nobody else is in front (instance masks)",
    }
    return replace(state, avatars=tuple(out), instances=inst)
