"""The extra export formats on a synthetic body whose every pose is known (anny's own
forward pass of a turning, bending body): motion.bvh read back by a BVH parser from PyPI,
the Mixamo skeleton's names, hierarchy and surface, avatar.vrm's VRMC_vrm and the Khronos
validator."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.helpers.avatars import bending_avatar
from tests.helpers.glb import load
from tests.helpers.mixamo import MIXAMO_PARENTS, mixamo_parents
from worker.body.mixamo import to_mixamo
from worker.export import validate, vrm
from worker.export.bvh import BVH_UNITS_PER_METRE, bvh_text
from worker.export.gltf import points_to_gltf

bvh = pytest.importorskip("bvh", reason="the BVH parser (pip install bvh; scripts/setup.sh)")


def bvh_joint_positions(mocap, frame: int) -> dict[str, np.ndarray]:
    """Forward kinematics of a parsed BVH, by the format's rules alone: p = p_parent +
    R_parent @ t, t the joint's position channels where it has them, else its offset;
    R = R_parent @ the rotations in the channels' order; units as in the file."""
    pos: dict[str, np.ndarray] = {}
    rot: dict[str, np.ndarray] = {}
    for name in mocap.get_joints_names():
        chans = mocap.joint_channels(name)
        vals = dict(zip(chans, mocap.frame_joint_channels(frame, name, chans), strict=True))
        order = "".join(c[0] for c in chans if c.endswith("rotation"))
        r = Rotation.from_euler(order, [vals[f"{a}rotation"] for a in order],
                                degrees=True).as_matrix()
        parent = mocap.joint_parent(name)
        if "Xposition" in vals:
            t = np.array([vals["Xposition"], vals["Yposition"], vals["Zposition"]])
        else:
            t = np.asarray(mocap.joint_offset(name), np.float64)
        if parent is None:
            pos[name], rot[name] = t, r
        else:
            pos[name] = pos[parent.name] + rot[parent.name] @ t
            rot[name] = rot[parent.name] @ r
    return pos


@pytest.fixture(scope="module")
def bending():
    return bending_avatar()


@pytest.fixture(scope="module")
def rigs(bending):
    return {"anny": bending, "mixamo": to_mixamo(bending)}


@pytest.mark.parametrize("skeleton", ["anny", "mixamo"])
def test_bvh_replays_the_bone_heads(rigs, skeleton):
    av = rigs[skeleton]
    text = bvh_text(av)
    # anny's joints only turn (the root also moves); the re-solved mixamo joints move too
    assert text.count("CHANNELS 6") == 1 if skeleton == "anny" else text.count(
        "CHANNELS 6") > 1
    mocap = bvh.Bvh(text)
    assert mocap.get_joints_names() == av.bone_labels  # anny's order is depth first
    assert mocap.nframes == av.num_frames
    assert mocap.frame_time == pytest.approx(1.0 / av.fps, abs=1e-7)
    parents = [mocap.joint_parent_index(n) for n in av.bone_labels]
    assert parents == av.bone_parents.tolist()
    worst = 0.0
    for t in range(av.num_frames):
        pos = bvh_joint_positions(mocap, t)
        got = np.array([pos[n] for n in av.bone_labels]) / BVH_UNITS_PER_METRE
        want = points_to_gltf(av.bone_poses[t, :, :3, 3])  # Y up, as the BVH
        worst = max(worst, float(np.linalg.norm(got - want, axis=1).max()))
    assert worst < 1e-3, worst  # measured 0.0002 mm (anny)


def test_mixamo_skeleton_names_hierarchy_and_surface(rigs):
    av, mx = rigs["anny"], rigs["mixamo"]
    assert mixamo_parents(mx.bone_labels, mx.bone_parents.tolist()) == MIXAMO_PARENTS
    assert all(n.startswith("mixamorig:") for n in mx.bone_labels)
    np.testing.assert_allclose(mx.skin_weights.sum(1), 1.0, atol=1e-5)
    # the captured motion replayed on the mixamo skin lands on the default rig's surface
    gap = np.linalg.norm(mx.posed(refined=False) - av.posed(refined=False), axis=-1) * 1e3
    # measured on these bends of up to 60 degrees: 1.41 mm mean, p95 6.7 mm
    assert gap.mean() < 2.0 and np.percentile(gap, 95) < 8.0, (gap.mean(),
                                                              np.percentile(gap, 95))
    # the rest pose is the same surface
    np.testing.assert_array_equal(mx.clothed_rest, av.clothed_rest)


@pytest.mark.parametrize("skeleton", ["anny", "mixamo"])
def test_vrm_humanoid_and_validator(rigs, skeleton, tmp_path):
    av = rigs[skeleton]
    path = vrm.write_vrm(av, tmp_path / "avatar.vrm")
    g, _ = load(path)
    assert "VRMC_vrm" in g.extensionsUsed
    ext = g.extensions["VRMC_vrm"]
    assert ext["specVersion"] == "1.0"
    meta = ext["meta"]
    assert meta["licenseUrl"] == vrm.LICENSE_URL and meta["authors"]
    bones = ext["humanoid"]["humanBones"]
    assert set(vrm.REQUIRED) <= set(bones)
    names = {k: g.nodes[v["node"]]["name"] for k, v in bones.items()}
    if skeleton == "anny":
        assert names["leftUpperArm"] == "upperarm01.L" and names["head"] == "head"
        assert ext["lookAt"]["type"] == "bone" and "leftEye" in bones
    else:
        assert names["leftUpperArm"] == "mixamorig:LeftArm"
        assert names["rightIndexDistal"] == "mixamorig:RightHandIndex3"
    # the humanoid's chains are chains of the skeleton: each bone below its VRM parent
    parent_of = {c: i for i, n in enumerate(g.nodes) for c in n.children or []}

    def below(node: int, ancestor: int) -> bool:
        while node in parent_of:
            node = parent_of[node]
            if node == ancestor:
                return True
        return False

    for child, parent in [("spine", "hips"), ("head", "spine"), ("leftHand", "leftUpperArm"),
                          ("rightFoot", "rightUpperLeg")]:
        assert below(bones[child]["node"], bones[parent]["node"]), (child, parent)
    off = np.asarray(ext["lookAt"]["offsetFromHeadBone"])
    assert 0.03 < off[1] < 0.15 and off[2] > 0.03  # above the head joint, in front (+Z)
    assert ext["expressions"]["preset"] == {}
    if validate.available():
        s = validate.summary(validate.validate(path))
        assert s["errors"] == 0, s
