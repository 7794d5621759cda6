"""glTF 2.0 binary (.glb) export of an `Avatar`.

`avatar.glb`: the clothed body in its rest pose (rest vertices + D) as one skinned,
textured mesh; anny's skeleton as a glTF skin (one node per bone, local rest transforms
from `rest_bone_poses` and `bone_parents`, inverse bind matrices = inverse world rest
poses); every influence of anny's skinning kept (JOINTS_n/WEIGHTS_n, n = 0, 1, ... as
many sets of four as the densest vertex needs, largest weights first, so JOINTS_0 alone
is the best top-4); one animation "capture" replaying the per-frame bone poses at the
avatar's fps with translation and rotation keys (scale keys too when a pose has scale)
for every joint, root translation included. A face with expressions (a parts job's
`Avatar.expressions`) adds one morph target per facial action (POSITION deltas as sparse
accessors, named in the mesh's ``extras.targetNames`` as anny names them, e.g. "jawOpen")
and a second animation "expressions" playing their weights from the head video.

`frames.glb`: the refined surface of every used frame (`Avatar.posed(t)`) as one mesh
per frame sharing indices and UVs, all textured; one animation "frames" shows frame t
alone from time t / fps by STEP-interpolated node scales (1 for the frame shown, 0 for
the others). It also holds the video camera as a glTF perspective camera.

Axes: anny is Z up, glTF Y up: everything goes through `ANNY_TO_GLTF`
((x, y, z) -> (x, z, -y)); the body then faces +Z with its left at +X. Units: metres.
Vertices are split along UV seams (a glTF vertex carries one UV): anny's 13718 vertices
become ~14.9k. TEXCOORD_0 = (u, 1 - v_anny), the texture image as baked (row 0 is v = 1).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from worker.body.avatar import Avatar
from worker.body.model import ANNY_TO_GLTF
from worker.render.raster import vertex_normals

FLOAT, UBYTE, USHORT, UINT = 5126, 5121, 5123, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
_NUM_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
_DTYPE = {FLOAT: np.float32, UBYTE: np.uint8, USHORT: np.uint16, UINT: np.uint32}

_A4 = np.eye(4)
_A4[:3, :3] = ANNY_TO_GLTF


def points_to_gltf(points: np.ndarray) -> np.ndarray:
    """(..., 3) anny-world points or directions -> glTF frame (..., 3), same units."""
    return np.asarray(points, np.float64) @ ANNY_TO_GLTF.T


def matrices_to_gltf(m: np.ndarray) -> np.ndarray:
    """(..., 4, 4) anny-world rigid transforms -> the same transforms in the glTF frame
    (A @ M @ A^-1 with A the axis change; A is a rotation, so A^-1 = A^T)."""
    return _A4 @ np.asarray(m, np.float64) @ _A4.T


# --- geometry ------------------------------------------------------------------------


@dataclass(frozen=True)
class SeamSplit:
    """anny's mesh with one UV per vertex.

    source: (W,) int64 anny vertex index of each glTF vertex; uv: (W, 2) float32 anny UVs
    (v up) of each glTF vertex; faces: (F, 3) int64 triangles into the W vertices (same
    order and winding as anny's faces).
    """

    source: np.ndarray
    uv: np.ndarray
    faces: np.ndarray


def split_seams(faces: np.ndarray, face_uv: np.ndarray, uv: np.ndarray) -> SeamSplit:
    """One vertex per distinct (vertex, UV) pair of the face corners.

    faces, face_uv: (F, 3) int; uv: (U, 2). Vertices come out ordered by anny index.
    """
    f = np.asarray(faces, np.int64)
    fu = np.asarray(face_uv, np.int64)
    key = f.ravel() * (int(fu.max()) + 1) + fu.ravel()
    uniq, inv = np.unique(key, return_inverse=True)
    nu = int(fu.max()) + 1
    return SeamSplit(uniq // nu, np.asarray(uv, np.float32)[uniq % nu],
                     inv.reshape(f.shape).astype(np.int64))


def gltf_uv(uv: np.ndarray) -> np.ndarray:
    """anny UVs (N, 2) (v up) -> glTF TEXCOORD_0 (N, 2) float32 (v down): (u, 1 - v)."""
    uv = np.asarray(uv, np.float32)
    return np.stack([uv[:, 0], 1.0 - uv[:, 1]], 1).astype(np.float32)


def skin_sets(indices: np.ndarray, weights: np.ndarray,
              num_bones: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """anny's influences (V, K) as glTF JOINTS_n / WEIGHTS_n pairs of four.

    indices: (V, K) int bone ids; weights: (V, K) float. Influences are sorted by weight
    (largest first), zero weights get joint 0 (as the spec asks), the same bone listed
    twice is merged, and the weights are normalised in float64 with the float32 rounding
    left on the largest one. Returns [(joints (V, 4) uint8 or uint16, weights (V, 4)
    float32), ...], as many sets as the vertex with most non-zero influences needs.
    """
    idx = np.asarray(indices, np.int64)
    w = np.asarray(weights, np.float64).clip(0.0, None)
    V, K = idx.shape
    dense = np.zeros((V, max(num_bones, 4 * -(-K // 4))))  # room for whole sets of four
    np.add.at(dense, (np.repeat(np.arange(V), K), idx.ravel()), w.ravel())
    nnz = int((dense > 0).sum(1).max())
    n_sets = max(1, -(-nnz // 4))
    order = np.argsort(-dense, axis=1, kind="stable")[:, : 4 * n_sets]
    ww = np.take_along_axis(dense, order, 1)
    ww /= ww.sum(1, keepdims=True)
    jj = np.where(ww > 0, order, 0)
    w32 = ww.astype(np.float32)
    # put the float32 rounding residue on the largest weight so the sum is 1 in float32
    w32[:, 0] += (1.0 - w32.astype(np.float64).sum(1)).astype(np.float32)
    jt = np.uint8 if num_bones <= 256 else np.uint16
    return [(jj[:, 4 * s: 4 * s + 4].astype(jt), w32[:, 4 * s: 4 * s + 4])
            for s in range(n_sets)]


# --- transforms ----------------------------------------------------------------------


def local_transforms(world: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """World bone transforms (..., B, 4, 4) -> local ones (..., B, 4, 4):
    local = inv(parent_world) @ world; roots (parent -1) keep their world transform."""
    world = np.asarray(world, np.float64)
    parents = np.asarray(parents, np.int64)
    out = world.copy()
    has = parents >= 0
    out[..., has, :, :] = np.linalg.inv(world[..., parents[has], :, :]) @ world[..., has, :, :]
    return out


def decompose(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Affine transforms (N, 4, 4) (rotation * scale + translation, no shear) -> glTF TRS:
    translation (N, 3), unit quaternions (N, 4) as x, y, z, w with w >= 0, scale (N, 3)."""
    m = np.asarray(m, np.float64)
    t = m[:, :3, 3].copy()
    L = m[:, :3, :3]
    s = np.linalg.norm(L, axis=1)  # column norms
    R = L / s[:, None, :]
    # nearest rotation (removes float noise), then matrix -> quaternion
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    q = _mat_to_quat(R)
    return t, q, s


def _mat_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) -> unit quaternions (N, 4) x, y, z, w, w >= 0."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R).as_quat()  # x, y, z, w
    q *= np.where(q[:, 3:4] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _continuous(q: np.ndarray) -> np.ndarray:
    """Quaternion keys (T, 4) with signs flipped so neighbours are on the same hemisphere
    (linear interpolation then takes the short way)."""
    q = q.copy()
    for i in range(1, len(q)):
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    return q


# --- the container -------------------------------------------------------------------


class GlbBuilder:
    """Collects buffer views, accessors and JSON objects; writes one .glb.

    (pygltflib was tried in its place: it models the same JSON objects but not the numpy
    packing done here, so it would have saved only the GLB framing in `to_bytes`, at a
    JSON 11% larger (it writes every default) and a container step 2x slower for a 44 MB
    frames.glb and 20x for avatar.glb.)
    """

    def __init__(self) -> None:
        self.bin = bytearray()
        self.doc: dict = {"asset": {"version": "2.0", "generator": "doppel"},
                          "buffers": [], "bufferViews": [], "accessors": []}

    def view(self, data: bytes, target: int | None = None) -> int:
        """Append bytes (4-byte aligned) as a buffer view; returns its index."""
        while len(self.bin) % 4:
            self.bin.append(0)
        bv = {"buffer": 0, "byteOffset": len(self.bin), "byteLength": len(data)}
        if target is not None:
            bv["target"] = target
        self.bin += data
        self.doc["bufferViews"].append(bv)
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, array: np.ndarray, kind: str, component: int,
                 target: int | None = None, minmax: bool = False,
                 normalized: bool = False) -> int:
        """Store array (N, C) (or (N,) / (N, 4, 4) column-major for MAT4) as an accessor."""
        a = np.ascontiguousarray(array, dtype=_DTYPE[component])
        n = a.shape[0]
        flat = a.reshape(n, -1)
        if flat.shape[1] != _NUM_COMPONENTS[kind]:
            raise ValueError(f"{kind} needs {_NUM_COMPONENTS[kind]} components, got "
                             f"{flat.shape[1]}")
        acc = {"bufferView": self.view(flat.tobytes(), target), "componentType": component,
               "count": int(n), "type": kind}
        if normalized:
            acc["normalized"] = True
        if minmax:
            acc["min"] = [_num(x) for x in flat.min(0)]
            acc["max"] = [_num(x) for x in flat.max(0)]
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def sparse_accessor(self, array: np.ndarray) -> int:
        """Store a FLOAT VEC3 array (N, 3) that is mostly zero as a sparse accessor (no
        base buffer view: the rest reads as zeros), with min/max over all N rows."""
        a = np.ascontiguousarray(array, dtype=np.float32).reshape(-1, 3)
        rows = np.flatnonzero(np.abs(a).max(1) > 0)
        acc = {"componentType": FLOAT, "count": int(len(a)), "type": "VEC3",
               "min": [_num(x) for x in a.min(0)], "max": [_num(x) for x in a.max(0)]}
        if len(rows):
            itype = USHORT if len(a) < 65536 else UINT
            idx = rows.astype(_DTYPE[itype])
            acc["sparse"] = {"count": int(len(rows)),
                             "indices": {"bufferView": self.view(idx.tobytes()),
                                         "componentType": itype},
                             "values": {"bufferView": self.view(a[rows].tobytes())}}
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def add(self, key: str, obj: dict) -> int:
        self.doc.setdefault(key, []).append(obj)
        return len(self.doc[key]) - 1

    def to_bytes(self) -> bytes:
        while len(self.bin) % 4:
            self.bin.append(0)
        self.doc["buffers"] = [{"byteLength": len(self.bin)}]
        js = json.dumps(self.doc, separators=(",", ":")).encode("utf-8")
        js += b" " * (-len(js) % 4)
        total = 12 + 8 + len(js) + 8 + len(self.bin)
        return b"".join([struct.pack("<III", 0x46546C67, 2, total),
                         struct.pack("<II", len(js), 0x4E4F534A), js,
                         struct.pack("<II", len(self.bin), 0x004E4942), bytes(self.bin)])


def _num(x) -> float | int:
    return int(x) if np.issubdtype(type(x), np.integer) else float(x)


def read_glb(path: str | Path) -> tuple[dict, bytes]:
    """Split a .glb into (JSON document, binary chunk bytes)."""
    data = Path(path).read_bytes()
    magic, version, total = struct.unpack_from("<III", data, 0)
    if magic != 0x46546C67 or version != 2:
        raise ValueError(f"{path} is not a glTF 2 binary")
    n, kind = struct.unpack_from("<II", data, 12)
    doc = json.loads(data[20:20 + n])
    off = 20 + n
    binary = b""
    if off < total:
        m, _ = struct.unpack_from("<II", data, off)
        binary = data[off + 8: off + 8 + m]
    return doc, binary


def read_accessor(doc: dict, binary: bytes, index: int) -> np.ndarray:
    """An accessor's data (count, components) (MAT4: (count, 4, 4) row-major) as numpy."""
    acc = doc["accessors"][index]
    bv = doc["bufferViews"][acc["bufferView"]]
    dt = _DTYPE[acc["componentType"]]
    nc = _NUM_COMPONENTS[acc["type"]]
    start = bv.get("byteOffset", 0) + acc.get("byteOffset", 0)
    a = np.frombuffer(binary, dtype=dt, count=acc["count"] * nc, offset=start)
    a = a.reshape(acc["count"], nc)
    if acc["type"] == "MAT4":
        return a.reshape(-1, 4, 4).transpose(0, 2, 1).copy()
    return a.copy()


def _png(texture: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(np.asarray(texture, np.uint8),
                                                cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def _material(b: GlbBuilder, texture: np.ndarray | None) -> int:
    """A PBR material (metallic 0, roughness 0.9), textured when a texture is given."""
    pbr: dict = {"metallicFactor": 0.0, "roughnessFactor": 0.9}
    if texture is not None:
        img = b.add("images", {"bufferView": b.view(_png(texture)), "mimeType": "image/png"})
        smp = b.add("samplers", {"magFilter": 9729, "minFilter": 9987, "wrapS": 33071,
                                 "wrapT": 33071})
        tex = b.add("textures", {"source": img, "sampler": smp})
        pbr["baseColorTexture"] = {"index": tex, "texCoord": 0}
    else:
        pbr["baseColorFactor"] = [0.7, 0.7, 0.7, 1.0]
    return b.add("materials", {"name": "skin", "pbrMetallicRoughness": pbr,
                               "doubleSided": False})


def _trs(node: dict, m: np.ndarray) -> dict:
    t, q, s = decompose(m[None])
    if np.abs(t[0]).max() > 0:
        node["translation"] = [float(x) for x in t[0]]
    if np.abs(q[0] - [0, 0, 0, 1]).max() > 0:
        node["rotation"] = [float(x) for x in q[0]]
    if np.abs(s[0] - 1.0).max() > 1e-6:
        node["scale"] = [float(x) for x in s[0]]
    return node


def avatar_glb(avatar: Avatar, name: str = "avatar",
               extend: Callable[[GlbBuilder, list[int]], None] | None = None,
               animate: bool = True) -> bytes:
    """The rigged, textured, animated avatar as .glb bytes (see the module docstring).

    extend: called with the builder and the joints' node indices (one per bone, in
    `avatar.bone_labels` order) before the file is written, to add extensions (VRM).
    animate: False leaves the "capture" animation out (photos around a person are no
    sequence): the avatar stands in its rest pose."""
    b = GlbBuilder()
    T = avatar.num_frames
    times = np.arange(T) / float(avatar.fps) if animate else None
    roots, samplers, channels = add_avatar(b, avatar, name, times)
    b.doc["scenes"] = [{"name": name, "nodes": roots}]
    b.doc["scene"] = 0
    if animate:
        b.add("animations", {"name": "capture", "samplers": samplers, "channels": channels})
    if avatar.expressions is not None:
        _add_expression_track(b, avatar.expressions, roots[0])
    b.doc["extras"] = {"units": "metres", "up": "+Y", "fps": float(avatar.fps),
                       "frames": T, "source_axes": "anny Z up, converted (x, y, z) -> "
                                                  "(x, z, -y)"}
    if extend is not None:
        extend(b, list(range(roots[0] + 1, roots[0] + 1 + len(avatar.bone_labels))))
    return b.to_bytes()


def scene_glb(avatars: Sequence[Avatar], name: str = "scene") -> bytes:
    """Several avatars of one video in its one world as .glb bytes: each rigged, textured
    mesh (node ``person_<k>``) with its own skeleton, one animation ``capture`` moving
    everybody, each person's keys at their own sampled frames (sample index / fps, so
    people seen in different frames stay in step), and the video's camera."""
    b = GlbBuilder()
    nodes, samplers, channels = [], [], []
    for k, av in enumerate(avatars):
        times = np.asarray(av.sample_indices, np.float64) / float(av.fps)
        roots, s, c = add_avatar(b, av, f"person_{k}", times, len(samplers))
        nodes += roots
        samplers += s
        channels += c
    cam_node = _gltf_camera(b, avatars[0])
    b.doc["scenes"] = [{"name": name, "nodes": [*nodes, cam_node]}]
    b.doc["scene"] = 0
    b.add("animations", {"name": "capture", "samplers": samplers, "channels": channels})
    b.doc["extras"] = {"units": "metres", "up": "+Y", "fps": float(avatars[0].fps),
                       "people": len(avatars),
                       "source_axes": "anny Z up, converted (x, y, z) -> (x, z, -y)"}
    return b.to_bytes()


def add_avatar(b: GlbBuilder, avatar: Avatar, name: str, times: np.ndarray | None,
                first_sampler: int = 0) -> tuple[list[int], list[dict], list[dict]]:
    """Add one avatar's mesh, material, skin and joints to `b`; returns (its scene root
    nodes, the samplers and channels of its animation, keyed at `times` (T,) seconds;
    sampler indices start at `first_sampler`; none when `times` is None)."""
    split = split_seams(avatar.faces, avatar.face_uv, avatar.uv)
    rest = avatar.clothed_rest.astype(np.float64)
    normals = vertex_normals(rest, avatar.faces)[split.source]  # smooth across seams
    pos = points_to_gltf(rest[split.source]).astype(np.float32)
    nrm = points_to_gltf(normals).astype(np.float32)
    W = len(pos)
    itype = USHORT if W < 65535 else UINT
    attrs = {"POSITION": b.accessor(pos, "VEC3", FLOAT, ARRAY_BUFFER, minmax=True),
             "NORMAL": b.accessor(nrm, "VEC3", FLOAT, ARRAY_BUFFER),
             "TEXCOORD_0": b.accessor(gltf_uv(split.uv), "VEC2", FLOAT, ARRAY_BUFFER)}
    B = len(avatar.bone_labels)
    sets = skin_sets(np.asarray(avatar.skin_indices)[split.source],
                     np.asarray(avatar.skin_weights)[split.source], B)
    jtype = UBYTE if sets[0][0].dtype == np.uint8 else USHORT
    for s, (jj, ww) in enumerate(sets):
        attrs[f"JOINTS_{s}"] = b.accessor(jj, "VEC4", jtype, ARRAY_BUFFER)
        attrs[f"WEIGHTS_{s}"] = b.accessor(ww, "VEC4", FLOAT, ARRAY_BUFFER)
    ind = b.accessor(split.faces.reshape(-1, 1), "SCALAR", itype, ELEMENT_ARRAY_BUFFER)
    mat = _material(b, avatar.texture)
    prim = {"attributes": attrs, "indices": ind, "material": mat, "mode": 4}
    mesh_doc: dict = {"name": name, "primitives": [prim]}
    if avatar.expressions is not None:
        ex = avatar.expressions
        prim["targets"] = [{"POSITION": b.sparse_accessor(points_to_gltf(
            ex.deltas[k][split.source]))} for k in range(len(ex.names))]
        mesh_doc["weights"] = [0.0] * len(ex.names)
        mesh_doc["extras"] = {"targetNames": list(ex.names)}
    mesh = b.add("meshes", mesh_doc)

    parents = np.asarray(avatar.bone_parents, np.int64)
    rest_world = matrices_to_gltf(avatar.rest_bone_poses)
    rest_local = local_transforms(rest_world, parents)
    base = len(b.doc.get("nodes", [])) + 1  # the mesh node comes first, then the joints
    joints = []
    for j in range(B):
        node = _trs({"name": avatar.bone_labels[j]}, rest_local[j])
        kids = [base + int(c) for c in np.flatnonzero(parents == j)]
        if kids:
            node["children"] = kids
        joints.append(node)
    ibm = np.linalg.inv(rest_world).transpose(0, 2, 1)  # column-major storage
    skin = b.add("skins", {"name": "anny", "joints": list(range(base, base + B)),
                           "inverseBindMatrices": b.accessor(ibm, "MAT4", FLOAT),
                           "skeleton": base + int(np.flatnonzero(parents < 0)[0])})
    mesh_node = b.add("nodes", {"name": name, "mesh": mesh, "skin": skin})
    for node in joints:
        b.add("nodes", node)
    roots = [mesh_node, *(base + int(r) for r in np.flatnonzero(parents < 0))]
    if times is None:
        return roots, [], []

    # the capture: per-joint local TRS keys at `times`
    tin = b.accessor(np.asarray(times, np.float32).reshape(-1, 1), "SCALAR", FLOAT,
                     minmax=True)
    local = local_transforms(matrices_to_gltf(avatar.bone_poses), parents)  # (T, B, 4, 4)
    samplers, channels = [], []
    for j in range(B):
        t, q, s = decompose(local[:, j])
        keys = [("translation", t, "VEC3"), ("rotation", _continuous(q), "VEC4")]
        if np.abs(s - 1.0).max() > 1e-5:
            keys.append(("scale", s, "VEC3"))
        for path, val, kind in keys:
            out = b.accessor(val.astype(np.float32), kind, FLOAT)
            samplers.append({"input": tin, "output": out, "interpolation": "LINEAR"})
            channels.append({"sampler": first_sampler + len(samplers) - 1,
                             "target": {"node": base + j, "path": path}})
    return roots, samplers, channels


def _add_expression_track(b: GlbBuilder, ex, mesh_node: int) -> None:
    """The animation "expressions": the morph weights of `ex` (an `Expressions`) on the
    mesh node, one key per head-video frame at its fps (LINEAR)."""
    times = (np.arange(ex.num_frames) / float(ex.fps)).astype(np.float32)
    tin = b.accessor(times.reshape(-1, 1), "SCALAR", FLOAT, minmax=True)
    out = b.accessor(np.asarray(ex.weights, np.float32).reshape(-1, 1), "SCALAR", FLOAT)
    b.add("animations", {"name": "expressions", "samplers": [
        {"input": tin, "output": out, "interpolation": "LINEAR"}],
        "channels": [{"sampler": 0, "target": {"node": mesh_node, "path": "weights"}}]})


def _gltf_camera(b: GlbBuilder, avatar: Avatar) -> int:
    """Add the video camera as a perspective camera node; returns the node index.

    glTF cameras look down their -Z with +Y up; OpenCV's look down +Z with y down, so the
    node's rotation is the camera-to-world rotation times diag(1, -1, -1)."""
    cam = avatar.camera
    fy = float(cam.K[1, 1])
    c2w = np.eye(4)
    c2w[:3, :3] = cam.R.T @ np.diag([1.0, -1.0, -1.0])
    c2w[:3, 3] = cam.center
    ci = b.add("cameras", {"name": "video", "type": "perspective", "perspective": {
        "yfov": float(2.0 * np.arctan(0.5 * cam.height / fy)),
        "aspectRatio": float(cam.width / cam.height), "znear": 0.05, "zfar": 100.0}})
    # the camera's own axes keep their meaning: only the world changes axes (A @ c2w)
    return b.add("nodes", _trs({"name": "video_camera", "camera": ci}, _A4 @ c2w))


def frames_glb(avatar: Avatar, name: str = "frames") -> bytes:
    """Every used frame's refined surface, shown one at a time (see the module docstring)."""
    b = GlbBuilder()
    split = split_seams(avatar.faces, avatar.face_uv, avatar.uv)
    W = len(split.source)
    itype = USHORT if W < 65535 else UINT
    ind = b.accessor(split.faces.reshape(-1, 1), "SCALAR", itype, ELEMENT_ARRAY_BUFFER)
    uv = b.accessor(gltf_uv(split.uv), "VEC2", FLOAT, ARRAY_BUFFER)
    mat = _material(b, avatar.texture)
    T = avatar.num_frames
    nodes = []
    for t in range(T):
        v = avatar.posed(t).astype(np.float64)
        # np.take: several times faster than indexing rows with an index array
        n = np.take(vertex_normals(v, avatar.faces), split.source, axis=0)
        pos = points_to_gltf(np.take(v, split.source, axis=0)).astype(np.float32)
        attrs = {"POSITION": b.accessor(pos, "VEC3", FLOAT, ARRAY_BUFFER, minmax=True),
                 "NORMAL": b.accessor(points_to_gltf(n).astype(np.float32), "VEC3", FLOAT,
                                      ARRAY_BUFFER),
                 "TEXCOORD_0": uv}
        mesh = b.add("meshes", {"name": f"frame_{t:04d}", "primitives": [
            {"attributes": attrs, "indices": ind, "material": mat, "mode": 4}]})
        node = {"name": f"frame_{t:04d}", "mesh": mesh}
        if t > 0:
            node["scale"] = [0.0, 0.0, 0.0]
        nodes.append(b.add("nodes", node))
    cam_node = _gltf_camera(b, avatar)
    b.doc["scenes"] = [{"name": name, "nodes": [*nodes, cam_node]}]
    b.doc["scene"] = 0
    times = (np.arange(T) / float(avatar.fps)).astype(np.float32)
    tin = b.accessor(times.reshape(-1, 1), "SCALAR", FLOAT, minmax=True)
    samplers, channels = [], []
    for t in range(T):
        s = np.zeros((T, 3), np.float32)
        s[t] = 1.0
        samplers.append({"input": tin, "output": b.accessor(s, "VEC3", FLOAT),
                         "interpolation": "STEP"})
        channels.append({"sampler": t, "target": {"node": nodes[t], "path": "scale"}})
    b.add("animations", {"name": "frames", "samplers": samplers, "channels": channels})
    b.doc["extras"] = {"units": "metres", "up": "+Y", "fps": float(avatar.fps), "frames": T,
                       "frame_indices": [int(i) for i in avatar.frame_indices],
                       "scheme": "one mesh per frame; STEP scale animation shows frame t "
                                 "alone from t / fps"}
    return b.to_bytes()


def write_avatar_glb(avatar: Avatar, path: str | Path, animate: bool = True) -> Path:
    """Write `avatar_glb` to path; returns the path."""
    path = Path(path)
    path.write_bytes(avatar_glb(avatar, animate=animate))
    return path


def write_frames_glb(avatar: Avatar, path: str | Path) -> Path:
    """Write `frames_glb` to path; returns the path."""
    path = Path(path)
    path.write_bytes(frames_glb(avatar))
    return path


def write_scene_glb(avatars: Sequence[Avatar], path: str | Path) -> Path:
    """Write `scene_glb` to path; returns the path."""
    path = Path(path)
    path.write_bytes(scene_glb(avatars))
    return path
