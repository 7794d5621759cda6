"""Body fit stage: every person's monocular energy (`worker.fitting.monocular`) in one
joint optimisation with the terms between people (`worker.fitting.people.fit_jointly`:
interpenetration, the depth order the masks show), all in the one camera, on one floor
(`worker.fitting.people.ground_people`); then seed 003's progressive instance
segmentation: the fitted bodies rendered together give occlusion-aware instance masks
(`worker.perception.instances`), and everyone's last fitting stage runs again against
those (their silhouette terms count the pixels where they are the one seen and those
where they are hidden behind somebody, never somebody else's), warm-started from the
first fit, `REFITS` times.

Frames where a person was hidden (or missed) between two fitted frames are interpolated
(`worker.fitting.people.fill_gaps`). Returns the state with ``avatars`` (the naked fitted
bodies); adds ``metrics["body_fit"]`` (per person, the floor, the refits).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from worker.body.avatar import Avatar
from worker.context import JobContext
from worker.fitting.model import to_avatar
from worker.fitting.monocular import (
    DEFAULT_FOV_DEG,
    camera_for,
    config_for,
    fit_problem,
    frame_metrics,
)
from worker.fitting.motion import jitter_mm
from worker.fitting.people import Ground, fill_gaps, fit_jointly, ground_people
from worker.perception.instances import instance_masks
from worker.perception.people import MAX_GAP_S
from worker.stages.multi_person.state import MultiPersonState
from worker.stages.state import need

REFITS = 1  # rounds of instance masks -> refit against them
FIRST_SHARE = 0.6  # of the stage's progress: the first fit; the rest the refits


def _placed(problems, frames, used, cam, gap: int
            ) -> tuple[list[Avatar], list[Avatar], list[Avatar], Ground]:
    """The problems' bodies as avatars: (as fitted, moved onto one floor, the same with the
    hidden frames filled in, the floor)."""
    fitted = [to_avatar(p.model, frames, u, cam) for p, u in zip(problems, used, strict=True)]
    grounded, ground = ground_people(fitted)
    return fitted, grounded, [fill_gaps(av, frames.indices, gap) for av in grounded], ground


def run(ctx: JobContext, state: MultiPersonState) -> MultiPersonState:
    frames = need(state.frames, "frames")
    people = need(state.people, "people")
    focal = state.options.focal_length_px
    cam = camera_for(frames, focal)
    config = config_for(state.options.solver)
    P = len(people.persons)
    used = [np.flatnonzero(per.found) for per in people.persons]
    gap = int(MAX_GAP_S * frames.fps)
    observed = [p.masks for p in people.persons]

    problems = [fit_problem(frames, per, u, cam, config)
                for per, u in zip(people.persons, used, strict=True)]
    history = fit_jointly(problems, (0, 1), used, cam,
                          progress=lambda f: ctx.progress(FIRST_SHARE * f))
    fitted, grounded, filled, ground = _placed(problems, frames, used, cam, gap)
    refits = [{"round": 0, "interpenetration": _term(history, "interpenetration")}]
    for r in range(REFITS):
        # the instance masks of the bodies so far, and the last stage again against them
        inst = instance_masks(filled, observed, foreground=people.foreground)
        targets = inst.fit_masks()
        again = [fit_problem(frames, replace(per, masks=targets[k]), used[k], cam, config)
                 for k, per in enumerate(people.persons)]
        for k, (old, new) in enumerate(zip(problems, again, strict=True)):
            new.model.load_state_dict(old.model.state_dict())
            with torch.no_grad():  # where the floor put them
                new.model.transl += torch.tensor(grounded[k].bone_poses[:, 0, :3, 3]
                                                 - fitted[k].bone_poses[:, 0, :3, 3],
                                                 dtype=torch.float32)
        base = FIRST_SHARE + (1 - FIRST_SHARE) * r / REFITS
        h = fit_jointly(again, (2,), used, cam, in_front=inst.in_front,
                        progress=lambda f, b=base: ctx.progress(
                            b + (1 - FIRST_SHARE) * f / REFITS))
        refits[-1] |= {"depth_order": inst.order}
        refits.append({"round": r + 1, "interpenetration": _term(h, "interpenetration"),
                       "depth_order_terms": _term(h, "depth_order"),
                       "ordered_frames": len(inst.in_front)})
        problems = again
        fitted, grounded, filled, ground = _placed(problems, frames, used, cam, gap)

    per_person = []
    for k, per in enumerate(people.persons):
        prob, av = problems[k], filled[k]
        fm = frame_metrics(fitted[k], per, prob.model, cam, *prob.info["targets"])
        err = np.array(fm["keypoint_error_px"])
        per_person.append({
            "frames_used": int(len(used[k])),
            "frames_turned_back": int(prob.info["flips"].sum()),
            "keypoint_error_px_mean": float(np.nanmean(err)),
            "keypoint_error_px_p90": float(np.nanpercentile(err, 90)),
            "naked_mask_iou_mean": float(np.mean(fm["mask_iou"])),
            "phenotype": dict(zip(("gender", "age", "muscle", "weight", "height",
                                   "proportions"), av.phenotype.round(3).tolist(),
                                  strict=True)),
            "joint_jitter_mm_per_frame": jitter_mm(fitted[k], frames.times_s[used[k]],
                                                    frames.source_fps),
            "frames_interpolated": int(av.num_frames - len(used[k])),
            "distance_factor": round(float(ground.slide[k]), 4),
            "sole_to_floor_mm_before": round(float(ground.sole_gap_mm_before[k]), 1),
            "sole_to_floor_mm_after": round(float(ground.sole_gap_mm_after[k]), 1),
            "distance_m_median": round(float(np.median(np.linalg.norm(
                av.bone_poses[:, 0, :3, 3], axis=1))), 3),
        })
    ctx.progress(1.0)
    ctx.metrics["body_fit"] = {
        "people": P,
        "keypoint_error_px_mean": float(np.mean([p["keypoint_error_px_mean"]
                                                 for p in per_person])),
        "focal_px": float(cam.K[0, 0]),
        "focal_source": "options" if focal
        else f"assumed {DEFAULT_FOV_DEG:.0f} deg field of view",
        "floor_normal": np.round(ground.normal, 4).tolist(),
        "floor_tilt_deg": round(float(np.degrees(np.arccos(min(1.0, ground.normal[2])))), 2),
        "refits": refits,
        "per_person": per_person,
    }
    return replace(state, avatars=tuple(filled))


def _term(history: list[dict[str, float]], name: str) -> float | None:
    """The last stage's value of a shared energy term, rounded; None if absent."""
    v = history[-1].get(name) if history else None
    return None if v is None else round(v, 4)
