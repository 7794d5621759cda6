"""glTF export: validated by Khronos' validator, read back (`read_glb` splits the chunks, the
accessors are decoded here on their own) and skinned on the CPU with the standard glTF
rules, compared with the avatar's own skinning."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest

from tests.helpers.glb import (
    accessor,
    animated_locals,
    load,
    node_local,
    skin_cpu,
    world_matrices,
)
from tests.helpers.textures import baked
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

needs_validator = pytest.mark.skipif(not validate.available(),
                                     reason="run `npm install --prefix tools/gltf`")


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> tuple:
    """(avatar with its baked texture, avatar.glb path, frames.glb path)."""
    av, tex, images, masks, bake = baked()
    av = dataclasses.replace(av, texture=bake.texture)  # the cached avatar stays as it was
    d = tmp_path_factory.mktemp("gltf")
    return av, write_avatar_glb(av, d / "avatar.glb"), write_frames_glb(av, d / "frames.glb")


@needs_validator
def test_the_validator_finds_no_issue_and_rejects_a_broken_skin(exported, tmp_path):
    av, glb, fglb = exported
    info = {}
    for path in (glb, fglb):
        rep = validate.validate(path)
        counts = validate.summary(rep)
        assert counts["errors"] == counts["warnings"] == 0, rep["issues"]["messages"][:5]
        assert counts["infos"] == counts["hints"] == 0, rep["issues"]["messages"][:5]
        info[path.name] = rep["info"]
    # what the validator saw: a skin with 12 influence slots (3 sets), one animation each,
    # textures, no morph targets; frames.glb one draw call per frame
    a, f = info["avatar.glb"], info["frames.glb"]
    assert a["hasSkins"] and a["maxInfluences"] == 12 and a["animationCount"] == 1
    assert a["hasTextures"] and not a["hasMorphTargets"] and a["drawCallCount"] == 1
    assert f["drawCallCount"] == av.num_frames and f["animationCount"] == 1
    assert f["totalTriangleCount"] == av.num_frames * len(av.faces)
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
    attrs = prim.attributes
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
    # every one of anny's influences is in the file (some vertices have more than 8, so
    # the third set is needed): the file's (vertex, bone) weights are anny's, normalised
    W, B = len(pos), len(av.bone_labels)
    rows = np.repeat(np.arange(W), 4)
    got = np.zeros((W, B))
    for s in range(3):
        np.add.at(got, (rows, accessor(g, blob, attrs[f"JOINTS_{s}"]).ravel().astype(int)),
                  accessor(g, blob, attrs[f"WEIGHTS_{s}"]).ravel())
    want = np.zeros((W, B))
    k = av.skin_indices.shape[1]
    np.add.at(want, (np.repeat(np.arange(W), k), av.skin_indices[split.source].ravel()),
              av.skin_weights[split.source].ravel().astype(np.float64))
    want /= want.sum(1, keepdims=True)
    assert (want > 0).sum(1).max() > 8
    np.testing.assert_allclose(got, want, atol=1e-6)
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
    # one channel per (joint, path), nothing else animated; every sampler keys all frames
    assert len(targets) == len(a.channels) and {n for n, _ in targets} == set(sk.joints)
    assert {p for _, p in targets} <= {"translation", "rotation", "scale"}
    for smp in a.samplers:
        assert smp.input == a.samplers[0].input and smp.interpolation == "LINEAR"
        assert g.accessors[smp.output].count == av.num_frames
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
