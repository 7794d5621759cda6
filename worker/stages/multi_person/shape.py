"""Consensus shape stage: each person's clothed offsets D from their own key frames
(`worker.clothing.consensus`), aimed at their visible pixels plus those hidden behind
somebody else (so an occluded arm is not shaved off); the other frames where they were
seen are held out and
scored on the pixels nobody else covers in front (`worker.perception.instances.masked_iou`
on the bodies as `instance_masks` drew them, naked before and clothed after).

Returns the state with the clothed ``avatars`` and the ``instances`` rendered again from
them; adds ``metrics["consensus_shape"]``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from worker.clothing.consensus import consensus, split_frames
from worker.context import JobContext
from worker.perception.instances import Instances, instance_masks, masked_iou
from worker.stages.multi_person.state import MultiPersonState
from worker.stages.state import need

ROUNDS = 4
"""Correspondence-and-solve rounds per person (the monocular job's `consensus.ROUNDS` is
6): on the couple clip 4 gave the same held-out IoU (0.910 / 0.924 vs 0.910 / 0.924) in
two thirds of the time; 3 lost 0.0015."""
POLISH_AFTER = (1, 3)  # rounds after which every frame's translation is refit


def held_out_iou(rendered: np.ndarray, inst: Instances, k: int, frames: np.ndarray
                 ) -> list[float]:
    """Person k's silhouette IoU in sampled frames `frames`, on pixels where nobody else is
    in front: their body as drawn in `rendered` ((P, N, H, W), `Instances.rendered`)
    against their instance masks `inst`."""
    return [masked_iou(rendered[k, i], inst.visible[k, i], inst.hidden[k, i])
            for i in frames]


def run(ctx: JobContext, state: MultiPersonState) -> MultiPersonState:
    avatars = need(state.avatars, "fitted bodies")
    inst = need(state.instances, "instance masks")
    people = need(state.people, "people")
    targets = inst.fit_masks()
    P = len(avatars)
    out, splits = [], []
    for k, naked in enumerate(avatars):
        seen = np.flatnonzero(people.persons[k].found[naked.sample_indices])
        keys, held = (seen[f] for f in split_frames(len(seen)))  # no interpolated frames
        out.append(consensus(naked, targets[k], keys, rounds=ROUNDS, polish_after=POLISH_AFTER,
                             progress=lambda f, k=k: ctx.progress(0.9 * (k + f) / P)))
        splits.append((keys, held))
    # the clothed bodies follow the silhouettes better: the instance masks again from them
    # (seed 003's progressive instance segmentation), for the texture and the scores; the
    # held-out IoUs read both renders (the naked bodies' in `inst`)
    people_masks = [p.masks for p in people.persons]
    clothed = instance_masks(out, people_masks, with_offsets=True,
                             foreground=people.foreground)
    per_person = []
    for k, (av, (keys, held)) in enumerate(zip(out, splits, strict=True)):
        frames = av.sample_indices[held]
        before = held_out_iou(inst.rendered, inst, k, frames)
        after = held_out_iou(clothed.rendered, inst, k, frames)
        mag = np.linalg.norm(av.offsets, axis=1)
        per_person.append({
            "key_frames": keys.tolist(),
            "held_out_frames": held.tolist(),
            "iou_held_out_naked": float(np.mean(before)) if len(held) else None,
            "iou_held_out": float(np.mean(after)) if len(held) else None,
            "iou_held_out_per_frame": [round(x, 4) for x in after],
            "offset_mm_mean": float(mag.mean() * 1000),
            "offset_mm_max": float(mag.max() * 1000),
        })
    inst = clothed
    ctx.progress(1.0)
    scored = [p["iou_held_out"] for p in per_person if p["iou_held_out"] is not None]
    ctx.metrics["consensus_shape"] = {
        "per_person": per_person,
        # the headline's (`worker.runner.headline`): the worst-reconstructed person's
        "iou_held_out": float(min(scored)) if scored else None,
        "scored_on": "pixels where nobody else is in front (instance masks)",
    }
    return replace(state, avatars=tuple(out), instances=inst)
