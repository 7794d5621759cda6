"""The avatar on Mixamo's standard skeleton: anny's ``mixamo`` rig (52 bones named
``mixamorig:Hips`` ... ``mixamorig:RightHandThumb3``, Mixamo's hierarchy without its
``_End`` leaves), so Mixamo animations and retargeting tools apply as they are.

- Rest pose: anny's mixamo rig at the avatar's phenotype (its bones' rest transforms).
- Weights, transferred: every bone of anny's default rig shares its weight out among the
  mixamo bones in proportion to how their skins overlap on anny's template (`bone_map`),
  so the mixamo skin is the avatar's own (whatever its mesh: anny's or the image job's
  marching-cubes surface), coarser where one mixamo bone takes several anny bones (twist
  bones, the spine, the face), and every mixamo bone gets skin where anny's mixamo rig
  gives it some (a hard map, each anny bone to one mixamo bone, left Spine1 and both
  shoulders without any).
- Motion, re-solved: per frame, the rigid bone transforms that best carry the clothed rest
  surface onto the default rig's posed clothed surface. Each bone starts from its own
  weighted Kabsch fit (its skin weights); then all bones together by linear least squares
  over the blended skin (`REFINE_PULL` towards the start), rotations projected onto the
  nearest rotation and translations solved again. The bone's world pose = that transform @
  its rest pose, so bone heads move with their skin, not exactly with the fit's joints
  (anny moves joints with bones Mixamo lacks: its pelvis, clavicle and 5 spine bones), and
  the local transforms hold translations (stretch) besides rotations. BVH then gets
  position channels on those joints. Blender's FBX importer joins a bone to a parent
  that points at it and ignores a joined bone's location keys, so in Blender the FBX on
  this skeleton replays the capture off by 13 mm on average, up to 12 cm (27 frames of
  the self-rotation clip), though the file holds it exactly (0.003 mm once the bones are
  disconnected); the .glb and .vrm are exact in Blender. A rotations-only re-solve would
  need an optimisation over the whole chain (a top-down one per bone was tried: 14 mm).
  On a real capture (self-rotation GIF, 4 frames) the surface is 1.16 mm from the default
  rig's on average (p95 4.6 mm, worst 18.8 mm); each bone's Kabsch fit alone with a hard
  bone map gave 2.16 mm (p95 8.7, worst 47 mm).

Everything stays in anny's world (metres, Z up), as every `Avatar`.
"""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import torch

from worker.body.avatar import Avatar
from worker.body.model import lbs, model

PREFIX = "mixamorig:"
MIN_WEIGHT = 1e-3  # shares under this are dropped (the soft bone map leaves many tiny ones)
MAX_INFLUENCES = 8  # kept per vertex, largest first (two glTF JOINTS/WEIGHTS sets)
REFINE_PULL = 1e-2  # weight of the Kabsch start in the joint solve (its result is the same
# within 0.02 mm from 1e-4 to 1e-1: the solve is well posed; the pull guards bones with
# little skin)


@functools.lru_cache(maxsize=1)
def mixamo_model():
    """anny's ``mixamo`` rig on the default topology, float32, linear blend skinning
    (its first load builds a cache of its own, ~50 s; later 0.4 s)."""
    import anny

    return anny.Anny(rig="mixamo", skinning_method="lbs").to(dtype=torch.float32)


def _dense(indices: np.ndarray, weights: np.ndarray, bones: int) -> np.ndarray:
    """(V, K) influences -> (V, bones) dense weights (repeated bones summed)."""
    idx = np.asarray(indices, np.int64)
    out = np.zeros((len(idx), bones))
    np.add.at(out, (np.repeat(np.arange(len(idx)), idx.shape[1]), idx.ravel()),
              np.asarray(weights, np.float64).ravel())
    return out


@functools.lru_cache(maxsize=1)
def bone_map() -> np.ndarray:
    """(B_default, B_mixamo) float64, rows summing to 1: how each bone of anny's default rig
    shares out among the mixamo bones, in proportion to how their skins overlap on anny's
    template (sum over vertices of the two rigs' weights multiplied). Bones with no skin
    take their parent's row (the root: the mixamo root's)."""
    d, m = model(), mixamo_model()
    wd = _dense(d.vertex_bone_indices.numpy(), d.vertex_bone_weights.numpy(),
                len(d.bone_labels))
    wm = _dense(m.vertex_bone_indices.numpy(), m.vertex_bone_weights.numpy(),
                len(m.bone_labels))
    overlap = wd.T @ wm  # (B_default, B_mixamo)
    parents = np.asarray(d.bone_parents, np.int64)
    root = int(np.flatnonzero(np.asarray(m.bone_parents) < 0)[0])
    for j in range(len(overlap)):  # parents come first in anny's order
        if overlap[j].sum() <= 0:
            if parents[j] >= 0:
                overlap[j] = overlap[parents[j]]
            else:
                overlap[j, root] = 1.0
    return overlap / overlap.sum(1, keepdims=True)


def _kabsch(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted rigid fits. src: (S, 3); dst: (T, S, 3); w: (S,) >= 0. Returns (T, 4, 4)
    world transforms X with dst ~ R src + t."""
    w = w / w.sum()
    cs = w @ src  # (3,)
    cd = np.einsum("s,tsi->ti", w, dst)  # (T, 3)
    h = np.einsum("s,si,tsj->tij", w, src - cs, dst - cd[:, None])  # (T, 3, 3)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.swapaxes(-1, -2) @ u.swapaxes(-1, -2)))
    vt[:, 2] *= d[:, None]
    r = vt.swapaxes(-1, -2) @ u.swapaxes(-1, -2)
    x = np.tile(np.eye(4), (len(dst), 1, 1))
    x[:, :3, :3] = r
    x[:, :3, 3] = cd - np.einsum("tij,j->ti", r, cs)
    return x


def _joint_solve(src: np.ndarray, dst: np.ndarray, w: np.ndarray,
                 start: np.ndarray) -> np.ndarray:
    """All bones' rigid transforms at once. src: (V, 3) rest points; dst: (T, V, 3) posed;
    w: (V, B) dense skin weights; start: (T, B, 4, 4). Minimises, per frame, the blended
    skin's distance sum_v |sum_b w_vb X_b [src_v, 1] - dst_v|^2 (+ REFINE_PULL |X - start|^2)
    over affine X_b, projects each onto the nearest rotation, then solves the translations
    again with the rotations fixed. Returns (T, B, 4, 4)."""
    V, B = w.shape
    hom = np.concatenate([src, np.ones((V, 1))], 1)
    a = (w[:, :, None] * hom[:, None, :]).reshape(V, 4 * B)
    lam = REFINE_PULL
    ata = a.T @ a + lam * np.eye(4 * B)
    wtw = w.T @ w + lam * np.eye(B)
    out = start.copy()
    for f, y in enumerate(dst):
        seed = start[f, :, :3, :].transpose(0, 2, 1).reshape(4 * B, 3)
        g = np.linalg.solve(ata, a.T @ y + lam * seed).reshape(B, 4, 3).transpose(0, 2, 1)
        u, _, vt = np.linalg.svd(g[:, :, :3])
        u[:, :, 2] *= np.sign(np.linalg.det(u @ vt))[:, None]
        r = u @ vt
        rotated = np.einsum("vb,bij,vj->vi", w, r, src)
        t = np.linalg.solve(wtw, w.T @ (y - rotated) + lam * start[f, :, :3, 3])
        out[f, :, :3, :3] = r
        out[f, :, :3, 3] = t
    return out


def to_mixamo(avatar: Avatar) -> Avatar:
    """The avatar re-rigged on anny's mixamo skeleton (see the module docstring): new
    bone_labels (52), bone_parents, rest_bone_poses, bone_poses (T, 52, 4, 4) and skin
    (up to 9 influences, rows summing to 1); mesh, offsets, texture and frames unchanged."""
    m = mixamo_model()
    B = len(m.bone_labels)
    with torch.no_grad():
        ph = torch.as_tensor(np.asarray(avatar.phenotype, np.float32))[None]
        out = m(pose_parameters=torch.eye(4).repeat(1, B, 1, 1), phenotype_kwargs=ph)
    rest_poses = out["rest_bone_poses"][0].double().numpy()
    dense = _dense(avatar.skin_indices, avatar.skin_weights,
                   len(avatar.bone_labels)) @ bone_map()
    dense[dense < MIN_WEIGHT] = 0.0
    dense /= dense.sum(1, keepdims=True)
    K = min(MAX_INFLUENCES, int((dense > 0).sum(1).max()))
    order = np.argsort(-dense, axis=1, kind="stable")[:, :K]
    weights = np.take_along_axis(dense, order, 1)
    weights /= weights.sum(1, keepdims=True)
    dense = _dense(order, weights, B)  # the kept influences, for the motion's solve

    src = avatar.clothed_rest.astype(np.float64)
    dst = lbs(src, avatar.skin_indices, avatar.skin_weights, avatar.bone_poses,
              avatar.rest_bone_poses).astype(np.float64)
    if dst.ndim == 2:
        dst = dst[None]
    rel = np.empty((len(dst), B, 4, 4))  # each bone's rest -> posed transform
    parents = np.asarray(m.bone_parents, np.int64)
    for b in range(B):
        w = dense[:, b]
        if w.sum() > 1e-6:
            rel[:, b] = _kabsch(src, dst, w)
        else:  # no skin of its own (none in anny's mixamo rig): follow the parent
            rel[:, b] = rel[:, parents[b]]
    poses = _joint_solve(src, dst, dense, rel) @ rest_poses[None]
    return replace(avatar, skin_indices=order.astype(np.int64),
                   skin_weights=weights.astype(np.float32),
                   bone_labels=list(m.bone_labels), bone_parents=parents,
                   rest_bone_poses=rest_poses, bone_poses=poses)
