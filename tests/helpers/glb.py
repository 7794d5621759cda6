"""Reading a GLB back (our `read_glb` splits the chunks; accessors are decoded here, not by
the exporter's code) and skinning it on the CPU with the standard glTF rules,
independently of our exporter."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from worker.export.gltf import read_glb

_DT = {5126: np.float32, 5121: np.uint8, 5123: np.uint16, 5125: np.uint32}
_NC = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


class Obj(dict):
    """A glTF JSON object whose keys also read as attributes (None when absent)."""

    def __getattr__(self, key: str):
        return self.get(key)


def load(path: Path) -> tuple[Obj, bytes]:
    """A .glb's JSON document (every object an `Obj`) and its binary chunk."""
    doc, blob = read_glb(path)
    return json.loads(json.dumps(doc), object_hook=Obj), blob


def accessor(g: Obj, blob: bytes, i: int) -> np.ndarray:
    """Accessor i -> (count, C) array (MAT4: (count, 4, 4) row-major); a sparse accessor's
    rows are written over its base view, or over zeros without one."""
    a = g.accessors[i]
    nc = _NC[a.type]
    if a.bufferView is None:
        out = np.zeros((a.count, nc), _DT[a.componentType])
    else:
        bv = g.bufferViews[a.bufferView]
        out = np.frombuffer(blob, _DT[a.componentType], a.count * nc,
                            (bv.byteOffset or 0) + (a.byteOffset or 0)).reshape(a.count, nc)
    if a.sparse:
        sp, out = a.sparse, out.copy()
        iv, vv = g.bufferViews[sp.indices.bufferView], g.bufferViews[sp["values"].bufferView]
        rows = np.frombuffer(blob, _DT[sp.indices.componentType], sp.count,
                             (iv.byteOffset or 0) + (sp.indices.byteOffset or 0))
        out[rows] = np.frombuffer(blob, _DT[a.componentType], sp.count * nc,
                                  (vv.byteOffset or 0) + (sp["values"].byteOffset or 0)
                                  ).reshape(sp.count, nc)
    return out.reshape(-1, 4, 4).transpose(0, 2, 1) if a.type == "MAT4" else out


def trs(t, r, s) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(r).as_matrix() * np.asarray(s)[None, :]
    m[:3, 3] = t
    return m


def node_local(node: Obj) -> np.ndarray:
    if node.matrix:
        return np.asarray(node.matrix, np.float64).reshape(4, 4).T
    return trs(node.translation or [0, 0, 0], node.rotation or [0, 0, 0, 1],
               node.scale or [1, 1, 1])


def world_matrices(g: Obj, local: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
    """Every node's world matrix from the scene's roots down."""
    out: dict[int, np.ndarray] = {}

    def walk(i: int, parent: np.ndarray) -> None:
        out[i] = parent @ local[i]
        for c in g.nodes[i].children or []:
            walk(c, out[i])

    for r in g.scenes[g.scene].nodes:
        walk(r, np.eye(4))
    return out


def animated_locals(g, blob, anim: int, key: int) -> dict[int, np.ndarray]:
    """Node local matrices with the animation's key `key` applied (keys, not time)."""
    trsd = {i: [n.translation or [0, 0, 0], n.rotation or [0, 0, 0, 1], n.scale or [1, 1, 1]]
            for i, n in enumerate(g.nodes)}
    a = g.animations[anim]
    for ch in a.channels:
        val = accessor(g, blob, a.samplers[ch.sampler].output)[key]
        slot = {"translation": 0, "rotation": 1, "scale": 2}[ch.target.path]
        trsd[ch.target.node][slot] = val
    return {i: trs(*v) for i, v in trsd.items()}


def skin_cpu(g, blob, prim, skin, world) -> np.ndarray:
    """Standard glTF skinning of a primitive: sum_k w_k (world[joint_k] @ ibm_k) p."""
    sk = g.skins[skin]
    ibm = accessor(g, blob, sk.inverseBindMatrices).astype(np.float64)
    jm = np.stack([world[j] for j in sk.joints]) @ ibm  # (B, 4, 4)
    attrs = prim.attributes
    pos = accessor(g, blob, attrs["POSITION"]).astype(np.float64)
    hom = np.concatenate([pos, np.ones((len(pos), 1))], 1)
    out = np.zeros_like(pos)
    n = 0
    while attrs.get(f"JOINTS_{n}") is not None:
        j = accessor(g, blob, attrs[f"JOINTS_{n}"]).astype(np.int64)
        w = accessor(g, blob, attrs[f"WEIGHTS_{n}"]).astype(np.float64)
        for k in range(4):
            out += w[:, k:k + 1] * np.einsum("vij,vj->vi", jm[j[:, k], :3], hom)
        n += 1
    return out


def avatar_from_export(glb_path: Path, body_json_path: Path):
    """An `Avatar` rebuilt from a job's avatar.glb (its seam-split mesh, clothed rest
    surface and every skin influence, back in anny's axes) and body.json (bones, rest and
    per-frame bone poses, phenotype, fps); offsets zero (they are in the rest surface),
    no camera or texture. For checks that re-rig or re-export what a job made."""
    from worker.body.avatar import Avatar
    from worker.body.model import ANNY_TO_GLTF
    from worker.export.body_json import PHENOTYPE_LABELS

    g, blob = load(glb_path)
    body = json.loads(Path(body_json_path).read_text())
    prim = g.meshes[0].primitives[0]
    attrs = prim.attributes
    rest = (accessor(g, blob, attrs.POSITION).astype(np.float64) @ ANNY_TO_GLTF).astype(
        np.float32)  # p_anny = A^T p_gltf, row vectors: p @ A
    joints, weights, n = [], [], 0
    while attrs.get(f"JOINTS_{n}") is not None:
        joints.append(accessor(g, blob, attrs[f"JOINTS_{n}"]).astype(np.int64))
        weights.append(accessor(g, blob, attrs[f"WEIGHTS_{n}"]).astype(np.float32))
        n += 1
    faces = accessor(g, blob, prim.indices).astype(np.int64).reshape(-1, 3)
    return Avatar(
        rest_vertices=rest, offsets=np.zeros_like(rest), faces=faces,
        uv=accessor(g, blob, attrs.TEXCOORD_0).astype(np.float32), face_uv=faces,
        skin_indices=np.concatenate(joints, 1), skin_weights=np.concatenate(weights, 1),
        bone_labels=list(body["bones"]["labels"]),
        bone_parents=np.asarray(body["bones"]["parents"], np.int64),
        rest_bone_poses=np.asarray(body["rest_bone_poses"]["value"], np.float64),
        bone_poses=np.asarray(body["bone_poses"]["value"], np.float64), camera=None,
        frame_indices=np.asarray(body["frame_indices"]["value"], np.int64),
        sample_indices=np.asarray(body["sample_indices"]["value"], np.int64),
        fps=float(body["fps"]),
        phenotype=np.array([body["phenotype"][k] for k in PHENOTYPE_LABELS], np.float32))
