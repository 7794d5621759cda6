"""The export stage with every format on the Mixamo skeleton, on a synthetic bending body
with a texture: the files it publishes, and the FBX and .glb read back by Blender (bones,
weights, frames, the embedded texture, the surface at each frame)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from api_schemas.jobs import MonocularOptions
from doppel.media import Frames
from doppel.settings import Settings
from tests.helpers.avatars import bending_avatar
from tests.helpers.glb import accessor, animated_locals, load, skin_cpu, world_matrices
from tests.helpers.reporters import Recorder
from tests.helpers.textures import known_texture
from tests.servers import ROOT
from worker.context import JobContext
from worker.export import blender
from worker.stages import export
from worker.stages.monocular import MonocularState

READBACK = ROOT / "tests" / "helpers" / "blender_readback.py"
ALL = ["glb", "fbx", "bvh", "vrm"]


def run_export(tmp_path, options: MonocularOptions, settings: Settings | None = None):
    av = dataclasses.replace(bending_avatar(), texture=known_texture(256))
    n = av.num_frames
    frames = Frames(list(np.zeros((n, 384, 256, 3), np.uint8)), av.frame_indices, av.fps, 30.0,
                    (256, 384), 1.0, 3 * n)
    rec = Recorder()
    ctx = JobContext("job", options, [], tmp_path, settings or Settings(), rec,
                     plan=[("export", 1.0)])
    ctx.begin_stage(0)
    export.run(ctx, MonocularState(options, frames=frames, avatar=av))
    return av, rec, ctx


@pytest.mark.skipif(not blender.available(), reason="Blender missing (scripts/setup.sh)")
def test_every_format_on_the_mixamo_skeleton(tmp_path):
    av, rec, ctx = run_export(tmp_path, MonocularOptions(formats=ALL, skeleton="mixamo"))
    e = ctx.metrics["export"]
    assert e["formats"] == ALL and e["skeleton"] == "mixamo" and e["joints"] == 52
    media = {n: m for n, (_, m) in rec.artifacts.items()}
    assert media["avatar.fbx"] == "application/octet-stream"
    assert media["motion.bvh"] == "text/plain" and media["avatar.vrm"] == "model/gltf-binary"
    assert rec.warnings == []
    if e["validation"]:
        assert e["validation"]["avatar.vrm"]["errors"] == 0
    files = {n: p for n, (p, _) in rec.artifacts.items()}
    assert files["motion.bvh"].read_text().count("JOINT mixamorig:") == 51
    g, blob = load(files["avatar.glb"])
    labels = [g.nodes[j].name for j in g.skins[0].joints]
    assert labels[0] == "mixamorig:Hips" and len(labels) == 52

    # one Blender run reads both the FBX and the .glb back
    T = av.num_frames
    out = tmp_path / "readback.npz"
    blender.run_script(READBACK, [out, av.fps, T, ",".join(map(str, range(T))),
                                  files["avatar.fbx"], files["avatar.glb"]])
    rb = np.load(out)
    fg, fblob = load(files["frames.glb"])
    frame_meshes = [n.mesh for n in fg.nodes if n.mesh is not None]
    ours = accessor(g, blob, g.meshes[0].primitives[0].attributes.POSITION)
    for i in (0, 1):  # FBX, glb
        assert list(rb[f"{i}_bones"]) == labels
        assert set(rb[f"{i}_groups"]) <= set(labels) and len(rb[f"{i}_groups"]) >= 50
        np.testing.assert_allclose(rb[f"{i}_weights"].sum(1), 1.0, atol=1e-4)
        assert list(rb[f"{i}_modifiers"]) == ["ARMATURE"]
        assert [256, 256] in rb[f"{i}_image_sizes"].tolist()  # embedded in the FBX too
        assert rb[f"{i}_fps"] == pytest.approx(av.fps, rel=1e-6)
        # Blender keeps our vertices (same count and order, rest pose to float precision)
        assert np.abs(rb[f"{i}_rest"] - ours).max() < 1e-5
        for t in range(T):
            world = world_matrices(g, animated_locals(g, blob, 0, t))
            want = skin_cpu(g, blob, g.meshes[0].primitives[0], 0, world)
            # the file holds the glTF's motion exactly (every bone free to move)
            gap = np.linalg.norm(rb[f"{i}_free_posed"][t] - want, axis=1)
            assert gap.max() < 1e-4, (i, t, gap.max())
            ref = accessor(fg, fblob, fg.meshes[frame_meshes[t]].primitives[0].attributes
                           .POSITION)
            gap = np.linalg.norm(rb[f"{i}_free_posed"][t] - ref, axis=1) * 1e3
            assert gap.mean() < 4.0, (i, t, gap.mean())  # mixamo skin + refinement: 3.1 mm
            # as Blender imports it, with its default options, both exactly: no bone is
            # joined to its parent (a joined bone ignores its location keys, and the
            # re-solved joints' stretch was lost, up to 22 mm, before glb_to_fbx tilted
            # the bones)
            gap = np.linalg.norm(rb[f"{i}_posed"][t] - want, axis=1)
            assert gap.max() < 1e-4, (i, t, gap.max())
    assert not rb["1_connected"].any() and not rb["0_connected"].any()


def test_fbx_without_blender_is_a_warning(tmp_path):
    _, rec, ctx = run_export(tmp_path, MonocularOptions(formats=["glb", "fbx"]),
                             Settings(blender="no-such-blender"))
    assert "avatar.fbx" not in rec.artifacts and "avatar.glb" in rec.artifacts
    assert ctx.metrics["export"]["formats"] == ["glb"]
    assert any("Blender is not installed" in w for w in rec.warnings)
    json.dumps(ctx.metrics)  # the metrics stay JSON


def test_multi_person_files_of_every_format(tmp_path):
    """A multi_person job's export: each person's person_<k>.fbx, .bvh and .vrm (on
    Mixamo's skeleton, as person_<k>.glb), scene.glb on anny's."""
    from api_schemas.jobs import MultiPersonOptions
    from worker.stages.multi_person import export as people_export
    from worker.stages.multi_person.state import MultiPersonState

    av = dataclasses.replace(bending_avatar(), texture=known_texture(256))
    two = (av, dataclasses.replace(av, bone_poses=av.bone_poses.copy()))
    n = av.num_frames
    frames = Frames(list(np.zeros((n, 384, 256, 3), np.uint8)), av.frame_indices, av.fps, 30.0,
                    (256, 384), 1.0, 3 * n)
    options = MultiPersonOptions(formats=["glb", "bvh", "vrm"], skeleton="mixamo")
    rec = Recorder()
    ctx = JobContext("job", options, [], tmp_path, Settings(), rec, plan=[("export", 1.0)])
    ctx.begin_stage(0)
    people_export.run(ctx, MultiPersonState(options, frames=frames, avatars=two))
    names = {f"person_{k}.{f}" for k in (0, 1) for f in ("glb", "bvh", "vrm")}
    assert names | {"scene.glb", "people.json"} <= set(rec.artifacts), sorted(rec.artifacts)
    assert "person_0.fbx" not in rec.artifacts  # not asked for
    e = ctx.metrics["export"]
    assert e["formats"] == ["glb", "bvh", "vrm"] and e["skeleton"] == "mixamo"
    files = {n: p for n, (p, _) in rec.artifacts.items()}
    assert files["person_1.bvh"].read_text().count("JOINT mixamorig:") == 51
    g, _ = load(files["person_0.vrm"])
    assert g.nodes[g.skins[0].joints[0]].name == "mixamorig:Hips"
    scene, _ = load(files["scene.glb"])
    assert scene.nodes[scene.skins[0].joints[0]].name == "root"
    if e["validation"]:
        assert all(v["errors"] == 0 for v in e["validation"].values()), e["validation"]
