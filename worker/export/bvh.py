"""BVH (Biovision hierarchy) export of an `Avatar`'s captured motion: ``motion.bvh``.

The hierarchy is the avatar's skeleton (anny's 104 bones, or whichever rig the avatar
carries), one BVH joint per bone with its name. The rest pose is anny's rest pose of this
person: each joint's OFFSET is its bone head's rest position minus its parent's, and every
joint's rest orientation is the identity (BVH has no rest rotations), so a frame's
rotation of joint j is its world rotation relative to rest, rot(P_j) rot(Q_j)^T with P_j
the posed and Q_j the rest bone transform, expressed in the parent's frame. The root also
gets its head's position per frame, as does any joint whose head leaves its rest offset
(the re-solved mixamo skeleton's): its position channels give its head in the parent's
frame and take the OFFSET's place, as Blender's and MotionBuilder's readers take them.
Leaves get an ``End Site`` along their rest bone axis.

Axes and units: anny is Z up with the body facing -Y; BVH tools (Blender, MotionBuilder,
the CMU files) take Y up, so everything goes through `ANNY_TO_GLTF` ((x, y, z) -> (x, z,
-y)): Y up, the body facing +Z, its left at +X, as in our .glb. Lengths in centimetres
(`BVH_UNITS_PER_METRE`), the unit of Mixamo's and MotionBuilder's BVH files. Channels:
the root (and the joints that move) ``Xposition Yposition Zposition Zrotation Xrotation
Yrotation``, the others ``Zrotation Xrotation Yrotation``, angles in degrees with
R = Rz @ Rx @ Ry (the usual BVH reading: v_parent = R v_child + offset). ``Frame Time``
is 1 / the avatar's fps (the sampled frames' rate), one MOTION line per used frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from worker.body.avatar import Avatar
from worker.export.gltf import matrices_to_gltf

BVH_UNITS_PER_METRE = 100.0  # centimetres
EULER = "ZXY"  # scipy's intrinsic order: R = Rz @ Rx @ Ry, the channels' order
END_SITE_FRACTION = 0.5  # a leaf's End Site: half its own offset from its parent, at least
END_SITE_MIN_M = 0.02  # 2 cm, along its rest bone axis (anny's bones point along local Y)
STRETCH_M = 1e-4  # a joint whose head leaves its rest offset by more gets position channels


def _rotations(m: np.ndarray) -> np.ndarray:
    """(..., 4, 4) transforms -> (..., 3, 3) nearest rotations (drops scale and noise)."""
    u, _, vt = np.linalg.svd(np.asarray(m, np.float64)[..., :3, :3])
    u[..., :, 2] *= np.sign(np.linalg.det(u @ vt))[..., None]  # a rotation, never a mirror
    return u @ vt


def bvh_motion(avatar: Avatar) -> dict[str, np.ndarray]:
    """The BVH's numbers, Y up, metres (see the module docstring).

    Returns "offsets" (B, 3) rest head minus parent head (root: its rest head), "root"
    (T, 3) the root head per frame, "local" (T, B, 3, 3) each joint's rotation in its
    parent's frame, "euler_deg" (T, B, 3) those as Z, X, Y angles in degrees, "end" (B, 3)
    End Site offsets (used for leaves), "translation" (T, B, 3) each head in its parent's
    (rest-aligned, rotated) frame, "moves" (B,) bool: the joints whose translation leaves
    their offset (the root, and the bones of a re-solved skeleton such as the mixamo one)."""
    parents = np.asarray(avatar.bone_parents, np.int64)
    rest = matrices_to_gltf(avatar.rest_bone_poses)  # (B, 4, 4)
    posed = matrices_to_gltf(avatar.bone_poses)  # (T, B, 4, 4)
    heads = rest[:, :3, 3]
    offsets = heads.copy()
    has = parents >= 0
    offsets[has] = heads[has] - heads[parents[has]]
    world = _rotations(posed) @ _rotations(rest).swapaxes(-1, -2)[None]  # (T, B, 3, 3)
    local = world.copy()
    local[:, has] = world[:, parents[has]].swapaxes(-1, -2) @ world[:, has]
    T, B = local.shape[:2]
    euler = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_euler(EULER, degrees=True)
    length = np.maximum(END_SITE_FRACTION * np.linalg.norm(offsets, axis=1), END_SITE_MIN_M)
    end = _rotations(rest)[:, :, 1] * length[:, None]
    # each joint's head in its parent's frame per frame (T, B, 3); root: its world position
    heads_t = posed[..., :3, 3]
    moved = heads_t.copy()
    moved[:, has] = np.einsum("tbji,tbj->tbi", world[:, parents[has]],
                              heads_t[:, has] - heads_t[:, parents[has]])
    stretch = np.linalg.norm(moved - offsets[None], axis=2).max(0)  # (B,)
    stretch[~has] = np.inf  # the root always has its position channels
    return {"offsets": offsets, "root": posed[:, parents < 0][:, 0, :3, 3],
            "local": local, "euler_deg": euler.reshape(T, B, 3), "end": end,
            "translation": moved, "moves": stretch > STRETCH_M}


def bvh_text(avatar: Avatar) -> str:
    """The whole .bvh file as text."""
    mo = bvh_motion(avatar)
    parents = np.asarray(avatar.bone_parents, np.int64)
    names = [n.replace(" ", "_") for n in avatar.bone_labels]
    u = BVH_UNITS_PER_METRE
    children = {j: [int(c) for c in np.flatnonzero(parents == j)] for j in range(len(names))}
    order: list[int] = []  # joints in the order their channels appear
    lines = ["HIERARCHY"]

    def vec(v: np.ndarray) -> str:
        return " ".join(f"{x:.6f}" for x in v)

    def emit(j: int, depth: int) -> None:
        pad = "\t" * depth
        root = parents[j] < 0
        lines.append(f"{pad}{'ROOT' if root else 'JOINT'} {names[j]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}\tOFFSET {vec((np.zeros(3) if root else mo['offsets'][j]) * u)}")
        chans = "Zrotation Xrotation Yrotation"
        lines.append(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition {chans}"
                     if mo["moves"][j] else f"{pad}\tCHANNELS 3 {chans}")
        order.append(j)
        for c in children[j]:
            emit(c, depth + 1)
        if not children[j]:
            lines.extend([f"{pad}\tEnd Site", f"{pad}\t{{",
                          f"{pad}\t\tOFFSET {vec(mo['end'][j] * u)}", f"{pad}\t}}"])
        lines.append(f"{pad}}}")

    roots = [int(r) for r in np.flatnonzero(parents < 0)]
    if len(roots) != 1:
        raise ValueError(f"a BVH has one root; this skeleton has {len(roots)}")
    emit(roots[0], 0)
    T = avatar.num_frames
    lines += ["MOTION", f"Frames: {T}", f"Frame Time: {1.0 / float(avatar.fps):.8f}"]
    for t in range(T):
        vals = [np.concatenate([mo["translation"][t, j] * u, mo["euler_deg"][t, j]])
                if mo["moves"][j] else mo["euler_deg"][t, j] for j in order]
        lines.append(" ".join(f"{x:.6f}" for x in np.concatenate(vals)))
    return "\n".join(lines) + "\n"


def write_bvh(avatar: Avatar, path: str | Path) -> Path:
    """Write `bvh_text` to path; returns the path."""
    path = Path(path)
    path.write_text(bvh_text(avatar))
    return path
