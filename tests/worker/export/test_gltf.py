"""glTF export: validated by Khronos' validator, read back with pygltflib and skinned on the
CPU with the standard glTF rules, compared with the avatar's own skinning."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pygltflib
import pytest
from scipy.spatial.transform import Rotation

from tests.worker.test_texture import baked
from worker.body.model import ANNY_TO_GLTF
from worker.export import validate
from worker.export.gltf import (
    frames_glb,
    gltf_uv,
    read_glb,
    skin_sets,
    split_seams,
    write_avatar_glb,
    write_frames_glb,
    write_scene_glb,
)
from worker.render.raster import sample_bilinear

_DT = {5126: np.float32, 5121: np.uint8, 5123: np.uint16, 5125: np.uint32}
_NC = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}

needs_validator = pytest.mark.skipif(not validate.available(),
                                     reason="run `npm install --prefix tools/gltf`")


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> tuple:
    """(avatar with its baked texture, avatar.glb path, frames.glb path)."""
    av, tex, images, masks, bake = baked()
    av = dataclasses.replace(av, texture=bake.texture)  # the cached avatar stays as it was
    d = tmp_path_factory.mktemp("gltf")
    return av, write_avatar_glb(av, d / "avatar.glb"), write_frames_glb(av, d / "frames.glb")


def load(path: Path) -> tuple[pygltflib.GLTF2, bytes]:
    g = pygltflib.GLTF2().load(str(path))
    return g, g.binary_blob()


def accessor(g: pygltflib.GLTF2, blob: bytes, i: int) -> np.ndarray:
    """pygltflib accessor -> (count, C) array (MAT4: (count, 4, 4) row-major)."""
    a = g.accessors[i]
    bv = g.bufferViews[a.bufferView]
    nc = _NC[a.type]
    out = np.frombuffer(blob, _DT[a.componentType], a.count * nc,
                        (bv.byteOffset or 0) + (a.byteOffset or 0)).reshape(a.count, nc)
    return out.reshape(-1, 4, 4).transpose(0, 2, 1) if a.type == "MAT4" else out


def trs(t, r, s) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(r).as_matrix() * np.asarray(s)[None, :]
    m[:3, 3] = t
    return m


def node_local(node: pygltflib.Node) -> np.ndarray:
    if node.matrix:
        return np.asarray(node.matrix, np.float64).reshape(4, 4).T
    return trs(node.translation or [0, 0, 0], node.rotation or [0, 0, 0, 1],
               node.scale or [1, 1, 1])


def world_matrices(g: pygltflib.GLTF2, local: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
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
    attrs = prim.attributes.__dict__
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


@needs_validator
def test_the_validator_finds_no_issue_and_rejects_a_broken_skin(exported, tmp_path):
    av, glb, fglb = exported
    for path in (glb, fglb):
        rep = validate.validate(path)
        assert rep["issues"]["numErrors"] == 0, rep["issues"]["messages"][:5]
        assert rep["issues"]["numWarnings"] == 0, rep["issues"]["messages"][:5]
    assert rep["info"]["animationCount"] == 1
    # the same file with un-normalised weights must be refused: the check is real
    doc, blob = read_glb(glb)
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["WEIGHTS_0"]]
    bv = doc["bufferViews"][acc["bufferView"]]
    w = np.frombuffer(blob, np.float32, acc["count"] * 4, bv["byteOffset"]).copy() * 1.5
    data = bytearray(glb.read_bytes())
    start = 20 + int.from_bytes(data[12:16], "little") + 8 + bv["byteOffset"]
    data[start:start + w.nbytes] = w.tobytes()
    bad = tmp_path / "bad.glb"
    bad.write_bytes(bytes(data))
    rep = validate.validate(bad)
    assert rep["issues"]["numErrors"] > 0
    assert "ACCESSOR_WEIGHTS_NON_NORMALIZED" in validate.summary(rep)["codes"]


def test_rest_mesh_skin_and_uvs(exported):
    av, glb, _ = exported
    g, blob = load(glb)
    prim = g.meshes[0].primitives[0]
    attrs = prim.attributes.__dict__
    pos = accessor(g, blob, attrs["POSITION"])
    pairs = set(zip(av.faces.ravel().tolist(), av.face_uv.ravel().tolist(), strict=True))
    assert len(pos) == len(pairs) == 14898  # anny's 13718 vertices split along UV seams
    split = split_seams(av.faces, av.face_uv, av.uv)
    np.testing.assert_allclose(pos, av.clothed_rest[split.source] @ ANNY_TO_GLTF.T,
                               atol=1e-6)
    # every face corner keeps its own vertex position and UV
    idx = accessor(g, blob, prim.indices).reshape(-1, 3)
    uv = accessor(g, blob, attrs["TEXCOORD_0"])
    np.testing.assert_allclose(pos[idx], (av.clothed_rest @ ANNY_TO_GLTF.T)[av.faces],
                               atol=1e-6)
    np.testing.assert_allclose(uv[idx], gltf_uv(av.uv.reshape(-1, 2)).reshape(-1, 2)[
        av.face_uv.ravel()].reshape(-1, 3, 2), atol=1e-7)
    # glTF v runs down: the same texel is read either way
    np.testing.assert_allclose(sample_bilinear(av.texture, uv, v_up=False),
                               sample_bilinear(av.texture, split.uv, v_up=True), atol=1e-3)
    n = accessor(g, blob, attrs["NORMAL"])
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    # the texture is an embedded PNG equal to the avatar's
    img = g.images[g.textures[g.materials[prim.material].pbrMetallicRoughness
                              .baseColorTexture.index].source]
    assert img.mimeType == "image/png"
    bv = g.bufferViews[img.bufferView]
    png = np.frombuffer(blob, np.uint8, bv.byteLength, bv.byteOffset)
    dec = cv2.cvtColor(cv2.imdecode(png, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(dec, av.texture)
    mat = g.materials[prim.material].pbrMetallicRoughness
    assert mat.metallicFactor == 0.0 and mat.roughnessFactor == pytest.approx(0.9)
    # one node per bone; joint rest world @ inverse bind = identity; all influences kept
    sk = g.skins[0]
    assert len(sk.joints) == len(av.bone_labels) == 104
    assert [g.nodes[j].name for j in sk.joints] == av.bone_labels
    world = world_matrices(g, {i: node_local(nd) for i, nd in enumerate(g.nodes)})
    ibm = accessor(g, blob, sk.inverseBindMatrices)
    rest = np.stack([world[j] for j in sk.joints]) @ ibm
    np.testing.assert_allclose(rest, np.broadcast_to(np.eye(4), rest.shape), atol=2e-6)
    wsum = sum(accessor(g, blob, attrs[f"WEIGHTS_{s}"]).astype(np.float64).sum(1)
               for s in range(3))
    np.testing.assert_allclose(wsum, 1.0, atol=1e-6)
    assert attrs.get("JOINTS_3") is None
    np.testing.assert_allclose(skin_cpu(g, blob, prim, 0, world), pos, atol=1e-5)


def test_animation_replays_the_capture(exported):
    av, glb, _ = exported
    g, blob = load(glb)
    assert len(g.animations) == 1
    a = g.animations[0]
    t = accessor(g, blob, a.samplers[0].input)[:, 0]
    assert len(t) == av.num_frames
    np.testing.assert_allclose(np.diff(t), 1.0 / av.fps, rtol=1e-6)
    assert t[0] == 0.0
    sk = g.skins[0]
    targets = {(c.target.node, c.target.path) for c in a.channels}
    for j in sk.joints:  # every joint, root included, has translation and rotation keys
        assert (j, "translation") in targets and (j, "rotation") in targets
    split = split_seams(av.faces, av.face_uv, av.uv)
    prim = g.meshes[0].primitives[0]
    worst = 0.0
    for k in range(av.num_frames):
        world = world_matrices(g, animated_locals(g, blob, 0, k))
        got = skin_cpu(g, blob, prim, 0, world)
        want = av.posed(k, refined=False)[split.source] @ ANNY_TO_GLTF.T
        worst = max(worst, float(np.abs(got - want).max()))
    assert worst < 1e-4, worst


def test_frames_glb_shows_each_refined_frame_once(exported):
    av, _, fglb = exported
    g, blob = load(fglb)
    T = av.num_frames
    split = split_seams(av.faces, av.face_uv, av.uv)
    frame_nodes = [i for i, n in enumerate(g.nodes) if n.mesh is not None]
    assert len(frame_nodes) == T == len(g.meshes)
    idx0 = g.meshes[0].primitives[0].indices
    for t, ni in enumerate(frame_nodes):
        prim = g.meshes[g.nodes[ni].mesh].primitives[0]
        assert prim.indices == idx0  # shared topology
        pos = accessor(g, blob, prim.attributes.POSITION)
        np.testing.assert_allclose(pos, av.posed(t)[split.source] @ ANNY_TO_GLTF.T, atol=1e-6)
    # the refinement is there: frames differ from the unrefined pose
    assert np.abs(av.posed(1) - av.posed(1, refined=False)).max() > 1e-3
    a = g.animations[0]
    times = accessor(g, blob, a.samplers[0].input)[:, 0]
    np.testing.assert_allclose(times, np.arange(T) / av.fps, atol=1e-6)
    for k in range(T):
        local = animated_locals(g, blob, 0, k)
        shown = [ni for ni in frame_nodes if np.abs(local[ni][:3, :3]).max() > 0]
        assert shown == [frame_nodes[k]]
    assert all(s.interpolation == "STEP" for s in a.samplers)
    # the glTF camera sees the vertices where the video camera does
    cn = next(i for i, n in enumerate(g.nodes) if n.camera is not None)
    cam = g.cameras[g.nodes[cn].camera].perspective
    c2w = world_matrices(g, {i: node_local(n) for i, n in enumerate(g.nodes)})[cn]
    p = av.posed(0) @ ANNY_TO_GLTF.T
    pc = (np.concatenate([p, np.ones((len(p), 1))], 1) @ np.linalg.inv(c2w).T)[:, :3]
    h, w = av.camera.height, av.camera.width
    ndc_y = pc[:, 1] / (-pc[:, 2]) / np.tan(cam.yfov / 2)
    ndc_x = pc[:, 0] / (-pc[:, 2]) / (np.tan(cam.yfov / 2) * cam.aspectRatio)
    pix = np.stack([(ndc_x + 1) / 2 * w - 0.5, (1 - ndc_y) / 2 * h - 0.5], 1)
    want, _ = av.camera.project(av.posed(0))
    np.testing.assert_allclose(pix, want, atol=1e-3)
    assert json.loads(json.dumps(g.extras))["frames"] == T


def test_skin_sets_keep_every_influence_sorted():
    idx = np.array([[3, 1, 2, 0, 5, 6, 7, 8, 9], [2, 2, 0, 0, 0, 0, 0, 0, 0]])
    w = np.array([[0.05, 0.3, 0.1, 0.2, 0.05, 0.1, 0.05, 0.1, 0.05],
                  [0.5, 0.25, 0.25, 0, 0, 0, 0, 0, 0]])
    sets = skin_sets(idx, w, 10)
    assert len(sets) == 3 and sets[0][0].dtype == np.uint8
    j = np.concatenate([s[0] for s in sets], 1)
    ww = np.concatenate([s[1] for s in sets], 1)
    assert list(j[0, :4]) == [1, 0, 2, 6] or list(j[0, :4]) == [1, 0, 2, 8]
    assert np.all(np.diff(ww, axis=1) <= 1e-7)
    np.testing.assert_allclose(ww.astype(np.float64).sum(1), 1.0, atol=1e-7)
    # bone 2 listed twice is merged; unused slots get joint 0 and weight 0
    assert list(j[1, :2]) == [2, 0] and ww[1, 0] == pytest.approx(0.75)
    assert np.all(j[1, 2:] == 0) and np.all(ww[1, 2:] == 0)
    dense = np.zeros((2, 10))
    for s in sets:
        np.add.at(dense, (np.arange(2)[:, None].repeat(4, 1), s[0].astype(int)), s[1])
    want = np.zeros((2, 10))
    np.add.at(want, (np.arange(2)[:, None].repeat(9, 1), idx), w)
    np.testing.assert_allclose(dense, want / want.sum(1, keepdims=True), atol=1e-7)


def test_export_is_deterministic_and_compact(exported):
    av, glb, fglb = exported
    assert frames_glb(av) == fglb.read_bytes()
    # float32 positions/normals/uvs + 3 x (4 uint8 joints + 4 float32 weights) per vertex,
    # uint16 indices, the PNG and the animation: well under 3 MB for a 256 texture
    assert glb.stat().st_size < 3e6
    doc, _ = read_glb(glb)
    prim = doc["meshes"][0]["primitives"][0]
    assert doc["accessors"][prim["indices"]]["componentType"] == 5123
    assert doc["accessors"][prim["attributes"]["JOINTS_0"]]["componentType"] == 5121


def test_scene_glb_holds_everyone_in_one_world(exported, tmp_path):
    av, _, _ = exported
    other = dataclasses.replace(av.with_root_shifts(np.tile([0.8, 0.5, 0.0], (av.num_frames, 1))),
                                sample_indices=np.asarray(av.sample_indices) + 3)
    path = write_scene_glb([av, other], tmp_path / "scene.glb")
    g, blob = load(path)
    assert [m.name for m in g.meshes] == ["person_0", "person_1"]
    assert len(g.skins) == 2 and len(g.animations) == 1 and len(g.cameras) == 1
    assert not set(g.skins[0].joints) & set(g.skins[1].joints)
    a = g.animations[0]
    # each person's keys at their own sampled frames: person 1 starts 3 samples later
    first = {g.skins[k].joints[0]: k for k in range(2)}
    starts = {first[c.target.node]: accessor(g, blob, a.samplers[c.sampler].input)[0, 0]
              for c in a.channels if c.target.node in first}
    assert starts[0] == pytest.approx(av.sample_indices[0] / av.fps)
    assert starts[1] - starts[0] == pytest.approx(3 / av.fps)
    split = split_seams(av.faces, av.face_uv, av.uv)
    mesh_node = {n.mesh: i for i, n in enumerate(g.nodes) if n.mesh is not None}
    for k, person in enumerate((av, other)):
        prim = g.meshes[k].primitives[0]
        assert g.nodes[mesh_node[k]].skin == k
        for key in (0, av.num_frames - 1):
            world = world_matrices(g, animated_locals(g, blob, 0, key))
            got = skin_cpu(g, blob, prim, k, world)
            want = person.posed(key, refined=False)[split.source] @ ANNY_TO_GLTF.T
            assert np.abs(got - want).max() < 1e-4, (k, key)
    if validate.available():
        assert validate.summary(validate.validate(path))["errors"] == 0
