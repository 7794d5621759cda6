"""The hand bench's pieces: the rigid alignment before P2S and the curled-finger poses."""

import numpy as np
from scipy.spatial.transform import Rotation


def test_rigid_align_undoes_a_rotation_and_shift_but_not_a_scale():
    from worker.bench.hands import rigid_align

    rng = np.random.default_rng(0)
    gt = rng.normal(size=(50, 3))
    R = Rotation.from_rotvec([0.3, -1.0, 0.5]).as_matrix()
    moved = gt @ R.T + [0.2, -0.1, 0.4]
    assert np.abs(rigid_align(moved, gt) - gt).max() < 1e-9
    # a larger copy stays larger: alignment does not hide a size error
    big = rigid_align(1.1 * moved, gt)
    assert np.linalg.norm(big - big.mean(0), axis=1).mean() > 1.05 * np.linalg.norm(
        gt - gt.mean(0), axis=1).mean()


def test_curled_fingers_bend_alike_on_both_hands():
    """Tips come nearer the wrist, knuckles stay, and the left hand's curl mirrors the
    right's (the right one's was seen bending into the palm in a render)."""
    import torch

    from worker.bench import motion as Mo
    from worker.bench import subjects as S
    from worker.bench.hands import curl_fingers

    m = S.body_model()
    with torch.no_grad():
        heads = m()["rest_bone_poses"][0, :, :3, 3].numpy()
    rig = Mo.Rig(m.bone_labels, heads)
    tips = {}
    for side in "LR":
        poses = rig.identity(1)
        curl_fingers(poses, rig, side, 40.0)
        with torch.no_grad():
            j = m(pose_parameters=torch.tensor(poses, dtype=torch.float32))[
                "bone_poses"][0, :, :3, 3].numpy()
            j0 = m(pose_parameters=torch.tensor(rig.identity(1), dtype=torch.float32))[
                "bone_poses"][0, :, :3, 3].numpy()
        i = rig.index
        wrist, mcp = j0[i[f"wrist.{side}"]], j0[i[f"finger3-1.{side}"]]
        for f in range(2, 6):
            tip, tip0 = j[i[f"finger{f}-3.{side}"]], j0[i[f"finger{f}-3.{side}"]]
            # the finger's end comes nearer the wrist; the knuckle does not move
            assert np.linalg.norm(tip - wrist) < np.linalg.norm(tip0 - wrist) - 0.01
            assert np.allclose(j[i[f"finger{f}-1.{side}"]], j0[i[f"finger{f}-1.{side}"]],
                               atol=1e-6)
        assert np.allclose(j[i[f"finger3-1.{side}"]], mcp, atol=1e-6)
        tips[side] = np.array([j[i[f"finger{f}-3.{side}"]] for f in range(1, 6)])
    assert np.abs(tips["L"] * [-1, 1, 1] - tips["R"]).max() < 0.003
