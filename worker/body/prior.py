"""A pose prior for anny, built from what anny ships: per-bone rotation limits and a pull
toward the rest (A-) pose, weighted per bone.

No prior trained on captured poses exists for anny (SMPL's are trained on SMPL), so the
prior is hand-set: each fitted bone gets the largest rotation a person plausibly makes
about it (the limit, a hinge penalty beyond it) and a weight for how strongly it is pulled
back toward the rest pose (spine and clavicles strongly: monocular fits like to twist them;
limbs weakly: they move a lot).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

# bone-name prefix -> (limit in degrees, pull weight)
_RULES: tuple[tuple[str, float, float], ...] = (
    ("root", 180.0, 0.0),
    ("pelvis", 15.0, 4.0),
    ("upperleg01", 110.0, 0.3),
    ("upperleg02", 30.0, 2.0),
    ("lowerleg01", 140.0, 0.2),
    ("lowerleg02", 25.0, 2.0),
    ("foot", 45.0, 1.0),
    ("spine", 25.0, 3.0),
    ("clavicle", 20.0, 4.0),
    ("shoulder01", 30.0, 2.0),
    ("upperarm01", 150.0, 0.2),
    ("upperarm02", 60.0, 1.0),
    ("lowerarm01", 150.0, 0.2),
    ("lowerarm02", 90.0, 1.0),
    ("wrist", 70.0, 0.5),
    ("neck", 35.0, 2.0),
    ("head", 50.0, 1.0),
)


def bone_rules(bones: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(limits in radians (N,), pull weights (N,)) for the given bone names."""
    lim, pull = [], []
    for b in bones:
        for prefix, deg, w in _RULES:
            if b.startswith(prefix):
                lim.append(np.radians(deg))
                pull.append(w)
                break
        else:
            raise KeyError(f"no prior rule for bone {b!r}")
    return np.array(lim, np.float32), np.array(pull, np.float32)


def pose_prior(rotvecs: torch.Tensor, limits: torch.Tensor, pull: torch.Tensor) -> torch.Tensor:
    """Prior energy of rotation vectors (T, N, 3) (radians): weighted squared angle plus a
    steep hinge beyond each bone's limit. Returns a scalar (mean over frames)."""
    angle2 = (rotvecs**2).sum(-1) + 1e-12
    angle = angle2.sqrt()
    over = torch.relu(angle - limits)
    return (pull * angle2).sum(-1).mean() + 50.0 * (over**2).sum(-1).mean()


LEARNED_SCALE = 5.0
"""The learned prior's energy (`worker.body.motion_prior.gmm.LearnedPrior`) times this, so
that the fits' one prior weight serves both. On 40 frames of the real self-rotation GIF
(rest start, 220 steps) 5 gave naked-body IoU 0.832 / keypoint error 5.4 px, 20 gave
0.831 / 6.1 px (classical 0.837 / 5.0 px)."""


def pose_energy(solver: str) -> Callable[[torch.Tensor], torch.Tensor]:
    """The pose prior of a fit: rotation vectors of `worker.body.model.FIT_BONES[1:]`
    (T, N, 3) radians -> scalar. solver "learned": the GMM trained on CMU motion;
    "classical": `pose_prior` with `bone_rules`."""
    from worker.body import model as body

    if solver == "learned":
        from worker.body.motion_prior.gmm import LearnedPrior

        learned = LearnedPrior()
        return lambda rv: LEARNED_SCALE * learned(rv)
    if solver != "classical":
        raise ValueError(f"unknown solver {solver!r}")
    limits, pull = (torch.tensor(a) for a in bone_rules(list(body.FIT_BONES[1:])))
    return lambda rv: pose_prior(rv, limits, pull)
