"""The capsule proxy of a body, and the joint fit of two people whose evidence puts them
inside each other: the interpenetration term pushes them apart, the masks' depth order
puts the right one in front."""

from __future__ import annotations

import cv2
import numpy as np
import torch

from doppel.media import Frames
from worker.body import keypoints
from worker.body import model as body
from worker.fitting import monocular
from worker.fitting.interpenetration import (
    CAPSULES,
    capsule_ends,
    capsule_radii,
    penetration,
    segment_distance,
)
from worker.fitting.people import JointWeights, _penetration, fit_jointly
from worker.perception.instances import InFront
from worker.perception.pose import Perception

W, H, T = 384, 384, 2


def _rest() -> tuple[torch.Tensor, torch.Tensor]:
    m = body.model()
    with torch.no_grad():
        out = m(pose_parameters=torch.eye(4).repeat(1, len(m.bone_labels), 1, 1))
        return out["vertices"], body.keypoint_regressor()(out)


def test_capsules_sit_inside_the_body():
    v, kp = _rest()
    radii = capsule_radii(v[0].numpy(), kp[0].numpy())
    assert radii.shape == (len(CAPSULES),) and (radii > 0.02).all() and (radii < 0.2).all()
    r = torch.tensor(radii, dtype=torch.float32)
    assert float(penetration(v + torch.tensor([2.5, 0.0, 0.0]), kp, r)[0]) == 0.0  # apart
    # the same body moved 10 cm into itself sinks deep
    assert float(penetration(v + torch.tensor([0.0, 0.1, 0.0]), kp, r)[0]) > 1000
    # the capsules are thinner than the body: most of its own surface lies outside them
    a, b = capsule_ends(kp)
    inside = (segment_distance(v, a, b) < r).any(-1).float().mean()
    assert float(inside) < 0.5, float(inside)


def test_the_joint_fit_measures_penetration_only_where_the_bodies_are_near():
    """The joint fit's penetration skips the frames where one body lies outside the box of
    the other (widened by its thickest capsule) and gives the full term's value and
    gradient on the others."""
    v, kp = _rest()
    r = torch.tensor(capsule_radii(v[0].numpy(), kp[0].numpy()), dtype=torch.float32)
    # frame 0: 10 cm into the other body; frame 1: 2.5 m away
    shift = torch.tensor([[[0.0, 0.1, 0.0]], [[2.5, 0.0, 0.0]]])
    a = (v.repeat(2, 1, 1) + shift).requires_grad_()
    other = v.repeat(2, 1, 1)
    full = penetration(a, kp.repeat(2, 1, 1), r)
    assert float(full[0].detach()) > 1000 and float(full[1].detach()) == 0.0
    culled = _penetration(a, kp.repeat(2, 1, 1), other, r)
    assert torch.allclose(culled, full.sum())
    g_culled, = torch.autograd.grad(culled, a)
    g_full, = torch.autograd.grad(full.sum(), a)
    assert torch.allclose(g_culled, g_full)
    apart = _penetration(a[1:], kp, other[1:], r)
    assert float(apart.detach()) == 0.0 and apart.requires_grad


def _person(offset: np.ndarray, frames: Frames, cam) -> Perception:
    """A person standing at rest at `offset` (anny world, metres), as MediaPipe would
    report them: keypoints, camera-axis world landmarks and a hull mask per frame."""
    _, kp = _rest()
    kp = kp[0].numpy() + offset
    lm = np.zeros((T, 33, 4), np.float32)
    world = np.zeros((T, 33, 3), np.float32)
    masks = np.zeros((T, H, W), np.uint8)
    ok = keypoints.MP_INDEX >= 0
    uv, _ = cam.project(kp)
    kc = kp @ body.ANNY_TO_CAMERA.T
    for t in range(T):
        lm[t, keypoints.MP_INDEX[ok], :2] = uv[ok]
        lm[t, keypoints.MP_INDEX[ok], 3] = 1.0
        world[t, keypoints.MP_INDEX[ok]] = kc[ok] - kc[[11, 12]].mean(0)
        cv2.fillConvexPoly(masks[t], cv2.convexHull(uv.astype(np.int32)), 1)
    return Perception(lm, world, masks, np.ones(T, bool))


def _joint(weights: JointWeights, in_front=()) -> list:
    frames = Frames([np.zeros((H, W, 3), np.uint8)] * T, np.arange(T), 3.0, 3.0, (W, H),
                    1.0, T)
    cam = monocular.camera_for(frames, None)
    # B 12 cm to the side of A and 8 cm behind: the two bodies overlap
    people = [_person(np.array([0.0, 4.0, 0.0]), frames, cam),
              _person(np.array([0.12, 4.08, 0.0]), frames, cam)]
    used = [np.arange(T)] * 2
    cfg = monocular.FitConfig(iters=(15, 30, 1))
    probs = [monocular.fit_problem(frames, p, u, cam, cfg) for p, u in
             zip(people, used, strict=True)]
    hist = fit_jointly(probs, (0, 1), used, cam, weights=weights, in_front=in_front)
    return probs, hist, cam


def test_the_joint_fit_pushes_two_people_apart_and_orders_them():
    _, alone, _ = _joint(JointWeights(interpenetration=0.0, depth_order=0.0))
    probs, joint, cam = _joint(JointWeights())
    # the term is measured either way; only the joint fit acts on it
    assert joint[-1]["interpenetration"] < 0.3 * alone[-1]["interpenetration"], (
        alone[-1], joint[-1])
    # told that B (1) is in front of A where they overlap, B ends nearer the camera
    overlap = np.zeros((H, W), bool)
    overlap[:, W // 2 - 40: W // 2 + 60] = True
    order = [InFront(1, 0, t, overlap) for t in range(T)]
    probs, hist, cam = _joint(JointWeights(interpenetration=0.0), order)
    depth = [cam.to_camera(p.model.transl.detach().numpy().astype(np.float64))[:, 2].mean()
             for p in probs]
    assert depth[1] < depth[0], depth
    assert hist[-1]["depth_order"] < 0.5, hist[-1]
