"""The avatar re-posed to VRM 1.0's T-pose at rest (`t_posed`), for `worker.export.vrm`.

VRM 1.0's humanoid rules (vrm-specification, ``VRMC_vrm-1.0/tpose``): the model stands
facing +Z (glTF), grounded at Y = 0, arms stretched along X parallel to the ground, hands
along X with the palms down, the four fingers along X, the thumbs halfway between X and
+Z, shoulders relaxed. anny rests in an A-pose (arms about 45 degrees down), so its rest
is turned joint by joint, in anny's world (metres, Z up, facing -Y, the model's left +X):

- each arm bone's segment (upper arm -> lower arm -> hand -> middle finger's base) and
  each of the four fingers' segments turned onto +X (left) / -X (right) by the smallest
  rotation about its head, carrying its whole subtree;
- each hand then turned about X so its index finger's base is in front of its little
  finger's (palm down); the thumb's proximal -> distal segment onto (+-1, -1, 0) / sqrt 2;
- each leg's segments (upper leg -> lower leg -> foot) turned straight down, each foot
  then about the vertical so its toes' bases are straight ahead;
- the shoulders, spine and head as anny has them; the whole body moved up or down so its
  soles (the lowest vertex the feet move) are on the ground, Z = 0 (a parts job's head
  alone has no feet and stays where it is; the captured motion keeps its own world).

The mesh is baked at that rest by the avatar's own skin (linear blend skinning of the
clothed rest, the offsets, a face's expression deltas and per-frame refinements turned by
each vertex's blended rotation), the rest bone poses become the T-pose's (so inverse bind
matrices follow) and the per-frame bone poses stay the capture's. Skinning the baked mesh
with those poses is the capture again except where a vertex's bones turned differently
at rest (the armpits, elbows and knuckles, where skins blend): blend skinning of a blend
is not the first blend; `tests/service/test_formats.py` measures how far.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from worker.body.avatar import Avatar
from worker.body.model import lbs

_FOUR = ("Index", "Middle", "Ring", "Little")
_FORWARD = np.array([0.0, -1.0, 0.0])  # anny's front (glTF +Z)
_DOWN = np.array([0.0, 0.0, -1.0])


def _rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) the smallest rotation taking direction a onto direction b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(a @ b)
    if np.linalg.norm(v) < 1e-12:
        if c > 0:
            return np.eye(3)
        raise ValueError("a segment points exactly away from its T-pose direction")
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1.0 + c)


def _subtrees(parents: np.ndarray) -> np.ndarray:
    """(B, B) bool: [b, c] when c is b or below it."""
    B = len(parents)
    out = np.eye(B, dtype=bool)
    for c in range(B):
        p = parents[c]
        while p >= 0:
            out[p, c] = True
            p = parents[p]
    return out


def t_pose_rest(rest: np.ndarray, parents: np.ndarray,
                bones: dict[str, int]) -> np.ndarray:
    """(B, 4, 4) float64 world bone transforms of the T-pose (see the module docstring).

    rest: (B, 4, 4) the rig's rest world transforms (anny's world, metres); parents: (B,);
    bones: VRM humanoid bone name -> bone index (`worker.export.vrm.human_bones`)."""
    poses = np.array(rest, np.float64)
    below = _subtrees(np.asarray(parents, np.int64))

    def head(name: str) -> np.ndarray:
        return poses[bones[name], :3, 3]

    def turn(name: str, r: np.ndarray) -> None:
        m = np.eye(4)
        m[:3, :3] = r
        m[:3, 3] = head(name) - r @ head(name)
        sub = below[bones[name]]
        poses[sub] = m @ poses[sub]

    def align(name: str, nxt: str, target: np.ndarray) -> None:
        if name in bones and nxt in bones:
            turn(name, _rotation(head(nxt) - head(name), target))

    for side, sign in (("left", 1.0), ("right", -1.0)):
        along = np.array([sign, 0.0, 0.0])
        align(f"{side}UpperArm", f"{side}LowerArm", along)
        align(f"{side}LowerArm", f"{side}Hand", along)
        align(f"{side}Hand", f"{side}MiddleProximal", along)
        index, little = f"{side}IndexProximal", f"{side}LittleProximal"
        if f"{side}Hand" in bones and index in bones and little in bones:
            across = head(index) - head(little)
            across[0] = 0.0  # about X only
            turn(f"{side}Hand", _rotation(across, _FORWARD))
        for finger in _FOUR:
            align(f"{side}{finger}Proximal", f"{side}{finger}Intermediate", along)
            align(f"{side}{finger}Intermediate", f"{side}{finger}Distal", along)
        align(f"{side}ThumbProximal", f"{side}ThumbDistal",
              (along + _FORWARD) / np.sqrt(2.0))
        align(f"{side}UpperLeg", f"{side}LowerLeg", _DOWN)
        align(f"{side}LowerLeg", f"{side}Foot", _DOWN)
        foot = bones.get(f"{side}Foot")
        toes = np.flatnonzero(np.asarray(parents) == foot) if foot is not None else []
        if len(toes):
            ahead = poses[toes, :3, 3].mean(0) - head(f"{side}Foot")
            ahead[2] = 0.0  # about the vertical only
            turn(f"{side}Foot", _rotation(ahead, _FORWARD))
    return poses


def _ground(clothed: np.ndarray, avatar: Avatar, bones: dict[str, int]) -> float:
    """Height (anny Z, metres) of the soles: the lowest of the vertices the feet (and the
    toes) move most; 0 (no shift) for a mesh without feet (a parts job's head alone)."""
    below = _subtrees(np.asarray(avatar.bone_parents, np.int64))
    feet = np.zeros(len(below), bool)
    for side in ("left", "right"):
        if f"{side}Foot" in bones:
            feet |= below[bones[f"{side}Foot"]]
    top = np.asarray(avatar.skin_indices)[
        np.arange(len(clothed)), np.argmax(np.asarray(avatar.skin_weights), 1)]
    on_feet = feet[top]
    return float(clothed[on_feet, 2].min()) if on_feet.any() else 0.0


def t_posed(avatar: Avatar, bones: dict[str, int]) -> Avatar:
    """The avatar with the T-pose as its rest (mesh baked there, rest bone poses the
    T-pose's, grounded); bone_poses unchanged. bones: VRM humanoid bone -> bone index."""
    rest = np.asarray(avatar.rest_bone_poses, np.float64)
    tpose = t_pose_rest(rest, avatar.bone_parents, bones)
    # each vertex's blended turn (rotation and shift), for points and directions alike
    rel = tpose @ np.linalg.inv(rest)  # (B, 4, 4)
    idx, w = np.asarray(avatar.skin_indices), np.asarray(avatar.skin_weights, np.float64)
    blend = np.einsum("vk,vkij->vij", w, rel[idx])  # (V, 4, 4)
    lin = blend[:, :3, :3]

    def turned(d: np.ndarray) -> np.ndarray:  # (..., V, 3) rest-pose deltas
        return np.einsum("vij,...vj->...vi", lin, d).astype(np.float32)

    verts = lbs(np.asarray(avatar.rest_vertices, np.float64), idx, w, tpose, rest)
    offsets = turned(np.asarray(avatar.offsets, np.float64))
    ground = _ground(verts + offsets, avatar, bones)
    verts = verts - np.float32([0.0, 0.0, ground])
    tpose[:, 2, 3] -= ground
    ex = avatar.expressions
    if ex is not None:
        ex = replace(ex, deltas=turned(ex.deltas))
    frame_offsets = (None if avatar.frame_offsets is None
                     else turned(np.asarray(avatar.frame_offsets, np.float64)))
    return replace(avatar, rest_vertices=verts.astype(np.float32), offsets=offsets,
                   rest_bone_poses=tpose, frame_offsets=frame_offsets, expressions=ex)
