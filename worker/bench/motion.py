"""Pose sequences for anny's default rig, as `pose_parameters` (T, J, 4, 4) float32.

anny's "local-ref" convention: per bone a rigid transform about its head with rotation axes
aligned to the world at rest (Z up, front -Y, model's left +X); the root's translation is
`[:, 0, :3, 3]` in metres. Identity everywhere is anny's zero pose, an A-pose.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation


def _rot(axis: str, degrees: float | np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about a world axis 'x', 'y' or 'z'."""
    d = np.asarray(degrees, dtype=np.float64)
    flat = Rotation.from_euler(axis, d.reshape(-1, 1), degrees=True).as_matrix()
    return flat.reshape(d.shape + (3, 3)) if d.ndim else flat


class Rig:
    """Bone names and indices of a loaded anny model; builds pose sequences.

    bone_labels: list of J names; rest_heads: (J, 3) metres, rest bone heads.
    """

    def __init__(self, bone_labels: Sequence[str], rest_heads: np.ndarray) -> None:
        self.labels = list(bone_labels)
        self.index = {n: i for i, n in enumerate(self.labels)}
        self.rest_heads = np.asarray(rest_heads, dtype=np.float64)

    @property
    def num_bones(self) -> int:
        return len(self.labels)

    def identity(self, frames: int) -> np.ndarray:
        """(T, J, 4, 4) identity poses (the A-pose)."""
        return np.tile(np.eye(4), (frames, self.num_bones, 1, 1))

    def set_rotation(self, poses: np.ndarray, bone: str, R: np.ndarray) -> None:
        """Left-multiply bone's rotation in every frame by R (T, 3, 3) or (3, 3)."""
        i = self.index[bone]
        poses[:, i, :3, :3] = np.asarray(R) @ poses[:, i, :3, :3]

    def arm_raise_angle(self, side: str) -> float:
        """Degrees between the rest upper arm and the horizontal (A-pose drop), per side."""
        s = self.rest_heads[self.index[f"upperarm01.{side}"]]
        e = self.rest_heads[self.index[f"lowerarm01.{side}"]]
        d = e - s
        return float(np.degrees(np.arctan2(-d[2], np.hypot(d[0], d[1]))))


def self_rotation(rig: Rig, frames: int, turns: float = 1.0,
                  start_deg: float = 0.0) -> np.ndarray:
    """A-pose body turning about the vertical axis through the root: (T, J, 4, 4).

    The root yaw goes from start_deg through start_deg + 360 * turns (exclusive end, so
    a looped clip has no duplicate frame); positive is counter-clockwise seen from above.
    """
    poses = rig.identity(frames)
    yaw = start_deg + 360.0 * turns * np.arange(frames) / frames
    poses[:, 0, :3, :3] = _rot("z", yaw)
    return poses


def walking(rig: Rig, frames: int, cycles: float = 1.0, stride_m: float = 0.6,
            heading_deg: float = 0.0, start: Sequence[float] = (0.0, 0.0, 0.0),
            arm_swing_deg: float = 25.0, hip_deg: float = 22.0,
            knee_deg: float = 40.0) -> np.ndarray:
    """Walking with arm swing, moving along the body's facing direction: (T, J, 4, 4).

    heading_deg: root yaw (0 faces -Y, the model's front). start: (3,) root position in
    metres at frame 0. One cycle is two steps and advances 2 * stride_m.
    """
    T = frames
    phase = 2.0 * np.pi * cycles * np.arange(T) / T
    poses = rig.identity(T)
    yaw = _rot("z", np.full(T, heading_deg))
    poses[:, 0, :3, :3] = yaw
    forward = yaw @ np.array([0.0, -1.0, 0.0])
    dist = 2.0 * stride_m * cycles * np.arange(T) / T
    bob = 0.015 * (np.cos(2.0 * phase) - 1.0)
    poses[:, 0, :3, 3] = np.asarray(start, dtype=np.float64) + forward * dist[:, None]
    poses[:, 0, 2, 3] += bob
    for side, sgn in (("L", 1.0), ("R", -1.0)):
        s = np.sin(phase) * sgn
        # rotation about +X moves a downward limb backwards (+Y): forward swing is negative
        rig.set_rotation(poses, f"upperleg01.{side}", _rot("x", -hip_deg * s))
        # the knee bends while the leg swings forward (hip angle increasing)
        knee = knee_deg * (0.12 + 0.88 * np.clip(np.cos(phase) * sgn, 0.0, None))
        rig.set_rotation(poses, f"lowerleg01.{side}", _rot("x", knee))
        rig.set_rotation(poses, f"upperarm01.{side}", _rot("x", arm_swing_deg * s))
        rig.set_rotation(poses, f"lowerarm01.{side}", _rot("x", -10.0 - 8.0 * np.abs(s)))
    return poses


def static_pose(rig: Rig, name: str) -> np.ndarray:
    """One named static pose (1, J, 4, 4): 'a_pose', 't_pose', 'arms_forward',
    'one_arm_up', 'contrapposto'."""
    poses = rig.identity(1)
    if name == "a_pose":
        return poses
    if name == "t_pose":
        for side, sgn in (("L", -1.0), ("R", 1.0)):
            rig.set_rotation(poses, f"upperarm01.{side}",
                             _rot("y", sgn * rig.arm_raise_angle(side)))
        return poses
    if name == "arms_forward":
        for side, sgn in (("L", -1.0), ("R", 1.0)):
            up = _rot("y", sgn * rig.arm_raise_angle(side))
            fwd = _rot("z", sgn * -80.0)
            rig.set_rotation(poses, f"upperarm01.{side}", fwd @ up)
        return poses
    if name == "one_arm_up":
        rig.set_rotation(poses, "upperarm01.R", _rot("y", rig.arm_raise_angle("R") + 60.0))
        rig.set_rotation(poses, "lowerarm01.L", _rot("x", -60.0))
        return poses
    if name == "contrapposto":
        rig.set_rotation(poses, "upperleg01.L", _rot("x", -12.0))
        rig.set_rotation(poses, "lowerleg01.L", _rot("x", 20.0))
        rig.set_rotation(poses, "spine02", _rot("y", 5.0))
        rig.set_rotation(poses, "neck01", _rot("z", 15.0))
        return poses
    raise ValueError(f"unknown static pose {name!r}")


STATIC_POSES = ("a_pose", "t_pose", "arms_forward", "one_arm_up", "contrapposto")


def hand_motion(rig: Rig, frames: int, side: str = "R") -> np.ndarray:
    """Arm held forward, the hand turning and waving: (T, J, 4, 4) for hand close-ups."""
    sgn = -1.0 if side == "L" else 1.0
    poses = rig.identity(frames)
    ph = 2.0 * np.pi * np.arange(frames) / frames
    up = _rot("y", sgn * rig.arm_raise_angle(side))
    fwd = _rot("z", sgn * -70.0)
    rig.set_rotation(poses, f"upperarm01.{side}", np.broadcast_to(fwd @ up, (frames, 3, 3)))
    rig.set_rotation(poses, f"lowerarm01.{side}", _rot("z", sgn * -20.0 * np.ones(frames)))
    rig.set_rotation(poses, f"wrist.{side}", _rot("y", 60.0 * np.sin(ph)) @ _rot(
        "x", 20.0 * np.sin(2 * ph)))
    return poses


def with_root(poses: np.ndarray, translation: Sequence[float] = (0.0, 0.0, 0.0),
              yaw_deg: float = 0.0) -> np.ndarray:
    """Copy of poses with the root yawed by yaw_deg and translated by (3,) metres."""
    out = np.array(poses, dtype=np.float64, copy=True)
    R = _rot("z", yaw_deg)[0]
    out[:, 0, :3, :3] = R @ out[:, 0, :3, :3]
    out[:, 0, :3, 3] = out[:, 0, :3, 3] @ R.T + np.asarray(translation, dtype=np.float64)
    return out
