"""A face's expressions in avatar.glb: one morph target per facial action, named as anny
names them, its sparse POSITION deltas equal to the actions' own (axes changed, per
glTF vertex), the mesh's default weights zero, and the "expressions" animation replaying
each frame's weights on the mesh node; the validator finds no error."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from tests.helpers.avatars import synthetic_avatar
from tests.helpers.glb import accessor, load
from worker.body.expressions import Expressions
from worker.export import gltf, validate


def test_morph_targets_and_their_animation(tmp_path):
    av = synthetic_avatar(frames=2)
    V = len(av.rest_vertices)
    rng = np.random.default_rng(0)
    deltas = np.zeros((2, V, 3), np.float32)
    deltas[0, :50] = rng.normal(0, 0.01, (50, 3))  # touches a few vertices only
    deltas[1, 100:120, 2] = 0.02
    weights = np.array([[0.0, 1.0], [0.5, 0.25], [1.0, 0.0]], np.float32)
    av = replace(av, expressions=Expressions(("jawOpen", "eyeBlinkLeft"), deltas, weights,
                                             10.0))
    path = gltf.write_avatar_glb(av, tmp_path / "a.glb")
    if validate.available():
        rep = validate.summary(validate.validate(path))
        assert rep["errors"] == 0 and rep["warnings"] == 0, rep
    g, blob = load(path)
    mesh = g.meshes[0]
    assert mesh.extras.targetNames == ["jawOpen", "eyeBlinkLeft"]
    assert mesh.weights == [0.0, 0.0]
    split = gltf.split_seams(av.faces, av.face_uv, av.uv)
    for k, t in enumerate(mesh.primitives[0].targets):
        got = accessor(g, blob, t["POSITION"])
        want = gltf.points_to_gltf(deltas[k][split.source])
        assert np.allclose(got, want, atol=1e-7)
        assert g.accessors[t["POSITION"]].sparse.count == int((np.abs(want).max(1) > 0).sum())
    anim = next(a for a in g.animations if a.name == "expressions")
    (ch,) = anim.channels
    assert ch.target.path == "weights" and g.nodes[ch.target.node].mesh == 0
    smp = anim.samplers[ch.sampler]
    assert np.allclose(accessor(g, blob, smp.input).ravel(), [0.0, 0.1, 0.2])
    assert np.allclose(accessor(g, blob, smp.output).reshape(3, 2), weights)
    assert [a.name for a in g.animations] == ["capture", "expressions"]


def test_the_vrm_carries_the_face_as_vrm_expressions(tmp_path):
    """avatar.vrm of an avatar with facial actions: VRM's presets made of them (aa from
    jawOpen, blink from both eyes' blinks), the other actions as custom expressions, every
    bind on the mesh node's morph target of that name; the validator finds no error."""
    from worker.export import vrm

    av = synthetic_avatar(frames=2)
    V = len(av.rest_vertices)
    names = ("jawOpen", "eyeBlinkLeft", "eyeBlinkRight", "tongueOut")
    deltas = np.zeros((len(names), V, 3), np.float32)
    for k in range(len(names)):
        deltas[k, 10 * k:10 * k + 10, 2] = 0.01
    weights = np.zeros((2, len(names)), np.float32)
    av = replace(av, expressions=Expressions(names, deltas, weights, 10.0))
    path = vrm.write_vrm(av, tmp_path / "a.vrm")
    g, _ = load(path)
    ext = g.extensions["VRMC_vrm"]["expressions"]
    mesh_node = next(i for i, n in enumerate(g.nodes) if n.mesh == 0)
    targets = g.meshes[0].extras.targetNames

    def binds(e: dict) -> dict[str, float]:
        assert all(b["node"] == mesh_node for b in e["morphTargetBinds"])
        return {targets[b["index"]]: b["weight"] for b in e["morphTargetBinds"]}

    assert binds(ext["preset"]["aa"]) == {"jawOpen": 1.0}
    assert binds(ext["preset"]["blink"]) == {"eyeBlinkLeft": 1.0, "eyeBlinkRight": 1.0}
    assert binds(ext["preset"]["blinkLeft"]) == {"eyeBlinkLeft": 1.0}
    assert "happy" not in ext["preset"]  # no smile among these actions
    assert set(ext["custom"]) == set(names)  # each action on its own too
    assert binds(ext["custom"]["tongueOut"]) == {"tongueOut": 1.0}
    if validate.available():
        rep = validate.summary(validate.validate(path))
        assert rep["errors"] == 0, rep
