"""Several fitted people in one camera's world (seed 003): a shared ground plane and the
depth order it implies
(`worker.perception.instances`).

One camera cannot tell a small near person from a large far one; each person's own fit
settles its size from anny's phenotype and its distance from that. People standing on one
floor tie those distances together: `ground_people` takes the floor's normal from the
people's upright bodies and its height from their soles, and slides each person along
the camera ray through their root (which keeps their image where it is) until their soles
lie on it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import torch

from worker.body import model as body
from worker.body.avatar import Avatar
from worker.perception.instances import InFront

MAX_SLIDE = 0.25  # a person's distance changes by at most this share
MAX_TILT_DEG = 30.0  # people leaning further from anny's up do not give the floor


@dataclass(frozen=True)
class Ground:
    """normal: (3,) unit, the floor's up in anny's world; height: the floor's offset
    (normal . x = height, metres); slide: (P,) each person's distance factor;
    sole_gap_mm_before / after: (P,) each person's median sole distance from the floor."""

    normal: np.ndarray
    height: float
    slide: np.ndarray
    sole_gap_mm_before: np.ndarray
    sole_gap_mm_after: np.ndarray


def soles(av: Avatar) -> np.ndarray:
    """(T, 3) metres: the lowest vertex (anny Z) of the naked body in each frame."""
    v = av.posed(refined=False, with_offsets=False)
    return v[np.arange(len(v)), v[..., 2].argmin(1)]


def body_up(avatars: list[Avatar]) -> np.ndarray:
    """(3,) unit: the people's median up (anny's up at rest, turned by the root) over all
    frames: people stand upright on the floor, so this is its normal; a camera tilted
    down shows everyone leaning the same way in the camera's world."""
    ups = np.concatenate([a.bone_poses[:, 0, :3, :3] @ np.linalg.inv(
        a.rest_bone_poses[0, :3, :3]) @ np.array([0.0, 0.0, 1.0]) for a in avatars])
    n = np.median(ups, axis=0)
    n = n / (np.linalg.norm(n) + 1e-12)
    if np.degrees(np.arccos(np.clip(n[2], -1.0, 1.0))) > MAX_TILT_DEG:
        return np.array([0.0, 0.0, 1.0])
    return n


def ground_people(avatars: list[Avatar]) -> tuple[list[Avatar], Ground]:
    """The avatars moved along their camera rays (through each frame's root) so that
    everyone's soles lie on one floor: its normal the people's up (`body_up`), its height
    the median of everyone's soles; each person's factor is one for the whole clip, within
    1 -/+ `MAX_SLIDE`. One person: the floor is measured, nobody moves."""
    n = body_up(avatars)
    sole = [soles(a) @ n for a in avatars]  # (T,) sole heights along the normal
    rays = [(a.bone_poses[:, 0, :3, 3] - a.camera.center) @ n for a in avatars]
    h = float(np.median(np.concatenate(sole)))
    slide = np.ones(len(avatars))
    if len(avatars) > 1:
        for k, (f, r) in enumerate(zip(sole, rays, strict=True)):
            ds = -((f - h) * r).sum() / max(float((r**2).sum()), 1e-9)
            slide[k] = np.clip(1 + ds, 1 - MAX_SLIDE, 1 + MAX_SLIDE)
        h = float(np.median(np.concatenate([f + (s - 1) * r for f, r, s in
                                            zip(sole, rays, slide, strict=True)])))
    before = np.array([np.median(f - h) * 1000 for f in sole])
    after = np.array([np.median(f + (s - 1) * r - h) * 1000
                      for f, r, s in zip(sole, rays, slide, strict=True)])
    moved = [a.with_root_shifts((s - 1) * (a.bone_poses[:, 0, :3, 3] - a.camera.center))
             if s != 1 else a for a, s in zip(avatars, slide, strict=True)]
    return moved, Ground(n, h, slide, before, after)


def fill_gaps(av: Avatar, frame_indices: np.ndarray, max_gap: int) -> Avatar:
    """The avatar with the sampled frames missing between two of its fitted frames, at
    most `max_gap` in a row (a person hidden behind somebody, or missed), filled in: each
    bone's world transform interpolated between the fitted frames on either side (slerp
    of the rotation, linear translation). frame_indices: (N,) source index of every
    sampled frame. Frame offsets are dropped (the naked fit has none)."""
    from scipy.spatial.transform import Rotation, Slerp

    have = np.asarray(av.sample_indices, np.int64)
    want = [int(i) for i in have]
    for a, b in zip(have[:-1], have[1:], strict=True):
        if 1 < b - a <= max_gap + 1:
            want += range(int(a) + 1, int(b))
    want = np.array(sorted(set(want)), np.int64)
    if len(want) == len(have):
        return av
    T, B = av.bone_poses.shape[:2]
    poses = np.zeros((len(want), B, 4, 4))
    poses[:, :, 3, 3] = 1.0
    for j in range(B):
        M = av.bone_poses[:, j, :3, :3]
        rot = Rotation.from_matrix(M)
        stretch = np.einsum("tji,tjk->tik", rot.as_matrix(), M)  # R^T M: scale, if any
        R = Slerp(have.astype(float), rot)(want.astype(float)).as_matrix()
        S = np.stack([[np.interp(want, have, stretch[:, a, b]) for b in range(3)]
                      for a in range(3)]).transpose(2, 0, 1)
        poses[:, j, :3, :3] = R @ S
        for c in range(3):
            poses[:, j, c, 3] = np.interp(want, have, av.bone_poses[:, j, c, 3])
    poses[np.searchsorted(want, have)] = av.bone_poses  # the fitted frames as they were
    return replace(av, bone_poses=poses, sample_indices=want,
                   frame_indices=np.asarray(frame_indices, np.int64)[want],
                   frame_offsets=None)


@dataclass(frozen=True)
class JointWeights:
    """Weights of the terms between people in their joint fit (`fit_jointly`)."""

    interpenetration: float = 0.02
    """Per frame, the squared depth (in `interpenetration.MARGIN_M`) of one person's
    vertices inside the other's capsules, summed over vertices (both ways)."""
    depth_order: float = 1.0
    """Per frame where the masks say who is in front, the squared amount (in
    `DEPTH_MARGIN_M`) by which the one behind is not `DEPTH_MARGIN_M` farther where the two
    overlap."""


DEPTH_MARGIN_M = 0.05  # the one behind is at least this much farther where they overlap


def fit_jointly(problems: list, stages: tuple[int, ...], used: list[np.ndarray], cam,
                weights: JointWeights = JointWeights(), in_front: list[InFront] = (),
                steps: tuple[int, ...] | None = None,
                progress: Callable[[float], None] | None = None) -> list[dict[str, float]]:
    """Several people's monocular fits (`worker.fitting.monocular.fit_problem`, one
    `FitProblem` each) run as one optimisation: the sum of their energies, plus from stage
    1 on the interpenetration term between every two people (`interpenetration`) on the
    frames both are fitted in, and the depth order the masks show (`in_front`). The
    problems' models are updated in place.

    stages: which of the problems' stages run (e.g. (0, 1) for the first fit, (2,) for the
    refit against the instance masks); steps: Adam steps per stage run (default the
    problems' own); used: per person (T_k,) the sampled frames of their model's frames.
    Returns each stage's last energy terms (per person suffixed _k, and the shared ones)."""
    from worker.fitting.interpenetration import capsule_radii
    from worker.fitting.optimise import run_adam

    P = len(problems)
    slot = [{int(i): t for t, i in enumerate(u)} for u in used]
    pairs = []
    for a in range(P):
        for b in range(a + 1, P):
            common = sorted(set(slot[a]) & set(slot[b]))
            if common:
                pairs.append((a, b, [slot[a][i] for i in common], [slot[b][i] for i in common]))
    radii = []
    for p in problems:
        m = p.model.m
        with torch.no_grad():
            rest = m(pose_parameters=torch.eye(4).repeat(1, len(m.bone_labels), 1, 1),
                     phenotype_kwargs=p.model.phenotype()[None])
            kp = body.keypoint_regressor()(rest)
        radii.append(torch.tensor(capsule_radii(rest["vertices"][0].numpy(), kp[0].numpy()),
                                  dtype=torch.float32))
    order = [(o, slot[o.front][o.frame], slot[o.back][o.frame],
              torch.as_tensor(o.overlap)) for o in in_front
             if o.frame in slot[o.front] and o.frame in slot[o.back]]
    n_pair_frames = max(1, sum(len(ta) for _, _, ta, _ in pairs))

    def energy(stage: int) -> tuple[torch.Tensor, dict]:
        total = torch.zeros(())
        terms: dict[str, torch.Tensor] = {}
        for k, p in enumerate(problems):
            e, t = p.energy(stage)
            total = total + e
            terms |= {f"{name}_{k}": v for name, v in t.items()}
        if stage == 0:
            return total, terms
        verts = [p.posed["vertices"] for p in problems]
        kps = [p.subset.keypoints(v) for p, v in zip(problems, verts, strict=True)]
        surf = [v[:, p.subset.surface] for p, v in zip(problems, verts, strict=True)]
        if pairs:  # measured always, acted on with its weight
            pen = sum(_penetration(surf[a][ta], kps[b][tb], surf[b][tb], radii[b])
                      + _penetration(surf[b][tb], kps[a][ta], surf[a][ta], radii[a])
                      for a, b, ta, tb in pairs) / n_pair_frames
            terms["interpenetration"] = pen
            total = total + weights.interpenetration * pen
        if order:
            eo = torch.zeros(())
            for o, tf, tb, mask in order:
                zf = _overlap_depth(surf[o.front][tf], cam, mask)
                zb = _overlap_depth(surf[o.back][tb], cam, mask)
                if zf is not None and zb is not None:
                    eo = eo + (torch.relu(zf - zb + DEPTH_MARGIN_M) / DEPTH_MARGIN_M) ** 2
            eo = eo / len(order)
            terms["depth_order"] = eo
            total = total + weights.depth_order * eo
        return total, terms

    plan = []
    for j, s in enumerate(stages):
        st = problems[0].plan[s]
        n = st[1] if steps is None else steps[j]
        plan.append((s, n, [q for p in problems for q in p.plan[s][2]], st[3]))
    return run_adam(plan, energy, progress)


def _penetration(vertices: torch.Tensor, keypoints: torch.Tensor, other: torch.Tensor,
                 radii: torch.Tensor) -> torch.Tensor:
    """`interpenetration.penetration` of one person's vertices (T, N, 3) in the other's
    capsules (keypoints (T, 23, 3), radii (C,)), summed over the frames, computed only on
    the frames where some vertex lies in the box round the other's vertices (T, M, 3)
    widened by the largest radius: a capsule lies in that box (its keypoints are averages
    of the other's vertices), so the other frames add nothing. The same value and
    gradient, without the capsule distances of people apart (they were most of the cost
    of a joint step)."""
    from worker.fitting.interpenetration import penetration

    with torch.no_grad():
        r = radii.max()
        lo, hi = other.amin(1, keepdim=True) - r, other.amax(1, keepdim=True) + r
        near = ((vertices >= lo) & (vertices <= hi)).all(-1).any(-1)  # (T,)
    if not near.any():
        return vertices.sum() * 0
    return penetration(vertices[near], keypoints[near], radii).sum()


def _overlap_depth(vertices: torch.Tensor, cam, overlap: torch.Tensor) -> torch.Tensor | None:
    """Mean camera depth (metres) of the vertices (S, 3) that project into the overlap
    pixels (H, W) bool, or None when none does."""
    pix, z = cam.project_torch(vertices)
    h, w = overlap.shape
    with torch.no_grad():
        x = pix[:, 0].round().long().clamp(0, w - 1)
        y = pix[:, 1].round().long().clamp(0, h - 1)
        inside = overlap[y, x]
    if not inside.any():
        return None
    return z[inside].mean()

