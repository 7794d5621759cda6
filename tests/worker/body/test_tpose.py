"""VRM 1.0's T-pose rest (`worker.body.tpose`) on a synthetic turning, bending body, on
anny's skeleton and on the Mixamo re-rig: the limbs where VRM's rules put them, the mesh
grounded, the bones rigid, and the captured motion still playing the captured surface."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tests.helpers.avatars import bending_avatar
from worker.body.mixamo import to_mixamo
from worker.body.tpose import t_posed
from worker.export.vrm import human_bones


@pytest.fixture(scope="module")
def rigs():
    av = bending_avatar()
    return {"anny": av, "mixamo": to_mixamo(av)}


def _direction(poses: np.ndarray, bones: dict[str, int], a: str, b: str) -> np.ndarray:
    d = poses[bones[b], :3, 3] - poses[bones[a], :3, 3]
    return d / np.linalg.norm(d)


@pytest.mark.parametrize("skeleton", ["anny", "mixamo"])
def test_t_pose_rest(rigs, skeleton):
    av = rigs[skeleton]
    bones = human_bones(list(av.bone_labels))
    tp = t_posed(av, bones)
    rest, new = av.rest_bone_poses, tp.rest_bone_poses
    # anny's rest is an A-pose: the upper arms 48 degrees below the horizontal
    up = _direction(rest, bones, "leftUpperArm", "leftLowerArm")
    assert np.degrees(np.arcsin(-up[2])) > 30
    for side, sign in (("left", 1.0), ("right", -1.0)):
        for a, b in (("UpperArm", "LowerArm"), ("LowerArm", "Hand"),
                     ("Hand", "MiddleProximal"), ("IndexProximal", "IndexIntermediate")):
            d = _direction(new, bones, side + a, side + b)
            assert d @ [sign, 0, 0] > np.cos(np.radians(0.01)), (side, a, d)
        across = _direction(new, bones, side + "LittleProximal", side + "IndexProximal")
        assert across[1] < -0.9  # the index in front (anny's -Y): palm down
        for a, b in (("UpperLeg", "LowerLeg"), ("LowerLeg", "Foot")):
            d = _direction(new, bones, side + a, side + b)
            assert d[2] < -np.cos(np.radians(0.01)), (side, a, d)
    # still rigid transforms, the spine and head as they were (up to the grounding shift)
    r = new[:, :3, :3]
    np.testing.assert_allclose(r @ r.transpose(0, 2, 1), np.broadcast_to(np.eye(3), r.shape),
                               atol=1e-6)  # anny rests in float32
    shift = new[bones["hips"], :3, 3] - rest[bones["hips"], :3, 3]
    assert shift[:2] == pytest.approx([0, 0], abs=1e-9)
    for b in ("spine", "chest", "neck", "head"):
        np.testing.assert_allclose(new[bones[b]][:3, 3], rest[bones[b]][:3, 3] + shift,
                                   atol=1e-6)  # anny rests in float32
    assert abs(tp.clothed_rest[:, 2].min()) < 1e-6  # soles on the ground
    np.testing.assert_array_equal(tp.bone_poses, av.bone_poses)

    # the capture on the baked mesh: the same surface but where skins blend over bones
    # that turned differently at rest (measured, mm: anny 0.38 mean, p95 2.2, worst 19;
    # Mixamo's softer skin 1.05, p95 6.1, worst 23)
    gap = np.linalg.norm(tp.posed() - av.posed(), axis=-1) * 1e3
    mean, p95 = gap.mean(), np.percentile(gap, 95)
    most = {"anny": (0.8, 4.0), "mixamo": (2.0, 10.0)}[skeleton]
    assert mean < most[0] and p95 < most[1], (mean, p95, gap.max())
    # exactly the same where all of a vertex's bones turned alike (66 % of the body on
    # anny's skeleton, 42 % on Mixamo's)
    turn = new @ np.linalg.inv(rest)
    idx, w = av.skin_indices, av.skin_weights
    alike = ((np.abs(turn[idx] - turn[idx[:, :1]]).max((2, 3)) < 1e-9) | (w == 0)).all(1)
    assert alike.mean() > 0.35 and gap[:, alike].max() < 1e-3, (alike.mean(), gap.max())


def test_a_head_alone_is_not_grounded(rigs):
    """A mesh without feet (a parts job's head alone: only the head's vertices) keeps its
    height: the soles it lacks cannot be put on the ground."""
    av = rigs["anny"]
    bones = human_bones(list(av.bone_labels))
    head = np.flatnonzero(av.skin_indices[:, 0] == bones["head"])
    alone = dataclasses.replace(
        av, rest_vertices=av.rest_vertices[head], offsets=av.offsets[head],
        skin_indices=av.skin_indices[head], skin_weights=av.skin_weights[head],
        frame_offsets=None, faces=np.zeros((0, 3), np.int64))
    tp = t_posed(alone, bones)
    np.testing.assert_allclose(tp.clothed_rest, alone.clothed_rest, atol=1e-6)
