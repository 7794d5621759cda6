"""The multi-view body fit: the root from a triangulated skeleton, the views' weights."""

from __future__ import annotations

import numpy as np
import roma
import torch

from worker.body import model as body
from worker.fitting.multiview import init_root, segment_lengths


def test_root_from_a_turned_skeleton():
    m = body.model()
    with torch.no_grad():
        kp = body.keypoint_regressor()(m(pose_parameters=torch.eye(4).repeat(
            1, len(m.bone_labels), 1, 1)))[0].double().numpy()
    yaw = np.radians(70.0)
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    shift = np.array([0.5, -1.0, 0.9])
    sk = (kp @ R.T + shift)[None]
    sk[0, 3] = np.nan  # a missing joint does not matter
    hip = (kp[11] + kp[12]) / 2
    rv, tr = init_root(sk, hip)
    Rf = roma.rotvec_to_rotmat(torch.tensor(rv[0])).numpy()
    # rest shoulders and hips are not exactly level: a few degrees off at most
    angle = np.degrees(np.arccos(np.clip((np.trace(Rf.T @ R) - 1) / 2, -1, 1)))
    assert angle < 8.0
    np.testing.assert_allclose(Rf @ hip + tr[0], (sk[0, 11] + sk[0, 12]) / 2, atol=1e-9)
    L = segment_lengths(torch.tensor(sk)).numpy()
    np.testing.assert_allclose(L, segment_lengths(torch.tensor(kp[None])).numpy(), atol=1e-9)


def test_a_view_that_disagrees_with_the_skeleton_weighs_less():
    from tests.helpers.rigs import ring
    from worker.fitting.multiview import view_reliability

    cams = list(ring(4).values())
    X = np.random.default_rng(0).normal([0, 0, 1.0], [0.2, 0.2, 0.5], (3, 23, 3))
    xy = np.stack([c.project(X)[0] for c in cams])
    xy[2] += 20.0  # view 2 is 28 px off everywhere (a calibration that is off)
    w = view_reliability(cams, xy, np.ones(xy.shape[:-1]), X, 6.4)
    assert np.isclose(w.mean(), 1.0)
    assert w[2] < 0.1 * w[0] and np.allclose(w[[0, 1, 3]], w[0])


def test_keyframe_poses_are_interpolated_to_every_frame():
    from worker.fitting.model import BodyModel
    from worker.fitting.motion import keyframe_indices
    from worker.fitting.multiview import interpolated

    keys = keyframe_indices(9, 3)
    assert keys.tolist() == [0, 4, 8]
    rng = np.random.default_rng(1)
    km = BodyModel(3, rng.normal(0, 0.3, (3, 3)), rng.normal(0, 1, (3, 3)))
    with torch.no_grad():
        km.rv.copy_(torch.tensor(rng.normal(0, 0.3, km.rv.shape), dtype=torch.float32))
        km.pheno.copy_(torch.arange(6.0))
    full = interpolated(km, keys, 9)
    R = roma.rotvec_to_rotmat
    for k, t in enumerate(keys):  # the keyframes themselves unchanged
        torch.testing.assert_close(R(full.rv[t]), R(km.rv[k]), atol=1e-5, rtol=0)
        torch.testing.assert_close(full.transl[t], km.transl[k])
    torch.testing.assert_close(full.transl[2], (km.transl[0] + km.transl[1]) / 2)
    # halfway between two keyframes: the rotation halfway along the arc between them
    mid = R(full.root[6])
    a, b = R(km.root[1]), R(km.root[2])
    d_a = roma.rotmat_geodesic_distance(mid, a)
    d_b = roma.rotmat_geodesic_distance(mid, b)
    torch.testing.assert_close(d_a, d_b, atol=1e-4, rtol=0)
    torch.testing.assert_close(full.pheno, km.pheno)
