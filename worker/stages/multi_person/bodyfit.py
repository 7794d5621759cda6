"""Body fit stage: the monocular fit (`worker.fitting.monocular`) for every person, all in
the one camera, then one floor for everybody (`worker.fitting.people.ground_people`).

Frames where a person was hidden (or missed) between two fitted frames are interpolated
(`worker.fitting.people.fill_gaps`). Returns the state with ``avatars`` (the naked fitted
bodies); adds ``metrics["body_fit"]``
(per person, and the floor).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from worker.context import JobContext
from worker.fitting.model import to_avatar
from worker.fitting.monocular import DEFAULT_FOV_DEG, camera_for, config_for, fit, frame_metrics
from worker.fitting.motion import jitter_mm
from worker.fitting.people import fill_gaps, ground_people
from worker.perception.people import MAX_GAP_S
from worker.stages.multi_person.state import MultiPersonState
from worker.stages.state import need


def run(ctx: JobContext, state: MultiPersonState) -> MultiPersonState:
    frames = need(state.frames, "frames")
    people = need(state.people, "people")
    focal = state.options.focal_length_px
    cam = camera_for(frames, focal)
    P = len(people.persons)
    avatars, per_person = [], []
    for k, per in enumerate(people.persons):
        used = np.flatnonzero(per.found)
        model, info = fit(frames, per, used, cam, config_for(state.options.solver),
                          progress=lambda f, k=k: ctx.progress(0.9 * (k + f) / P))
        av = to_avatar(model, frames, used, cam)
        fm = frame_metrics(av, per, model, cam, *info["targets"])
        err = np.array(fm["keypoint_error_px"])
        avatars.append(av)
        per_person.append({
            "frames_used": int(len(used)),
            "frames_turned_back": int(info["flips"].sum()),
            "keypoint_error_px_mean": float(np.nanmean(err)),
            "keypoint_error_px_p90": float(np.nanpercentile(err, 90)),
            "naked_mask_iou_mean": float(np.mean(fm["mask_iou"])),
            "phenotype": dict(zip(("gender", "age", "muscle", "weight", "height",
                                   "proportions"), av.phenotype.round(3).tolist(),
                                  strict=True)),
            "joint_jitter_mm_per_frame": jitter_mm(av, frames.times_s[used],
                                                    frames.source_fps),
        })
    avatars, ground = ground_people(avatars)
    # frames where a person was hidden or missed between two fits: interpolated, so the
    # instance masks know where they are (their own silhouette terms skip these frames)
    gap = int(MAX_GAP_S * frames.fps)
    avatars = [fill_gaps(av, frames.indices, gap) for av in avatars]
    for k, av in enumerate(avatars):
        per_person[k]["frames_interpolated"] = int(av.num_frames - per_person[k]["frames_used"])
        per_person[k]["distance_factor"] = round(float(ground.slide[k]), 4)
        per_person[k]["sole_to_floor_mm_before"] = round(float(ground.sole_gap_mm_before[k]), 1)
        per_person[k]["sole_to_floor_mm_after"] = round(float(ground.sole_gap_mm_after[k]), 1)
        per_person[k]["distance_m_median"] = round(float(np.median(np.linalg.norm(
            av.bone_poses[:, 0, :3, 3], axis=1))), 3)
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
        "per_person": per_person,
    }
    return replace(state, avatars=tuple(avatars))
