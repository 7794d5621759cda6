"""Blender script for the tests (run by `worker.export.blender.run_script`): imports each
file given (.glb, .vrm, .fbx; a .bvh: see `read_bvh`) into an empty scene whose frame rate
is FPS and writes what Blender made of it to OUT.npz, prefixed "<i>_" for the i-th file.

Usage: blender -b --python blender_readback.py -- OUT.npz FPS COUNT FRAMES FILE...
FRAMES: comma-separated capture frame indices k (of COUNT, keyed uniformly) to pose the
mesh at: Blender frame first + k (last - first) / (COUNT - 1) of the action's range, so
whatever frame rate an importer keys at (glTF: t * the scene's integer fps; FBX: its own).

Per file: "bones" (names), "parents" (index, -1 root), "groups" (vertex group names),
"weights" (V, G) dense, "modifiers" (types), "image_sizes" (N, 2), "frame_range" (2,),
"connected" (bones, bool: a connected bone ignores its location keys),
"rest" (V, 3) and "posed" (len(FRAMES), V, 3) the mesh's world vertices in glTF's axes
(Y up: Blender's (x, y, z) -> (x, z, -y)), metres, as imported, and "free_rest",
"free_posed" the same with every bone disconnected (every location key acting), "fps"
the scene's after the import.
"""

import builtins
import sys

import numpy

if not hasattr(numpy, "bool"):  # Blender 3.4's glTF importer uses numpy.bool
    numpy.bool = bool

import bpy  # noqa: E402

np = numpy


def to_gltf(v):
    v = np.asarray(v, np.float64).reshape(-1, 3)
    return np.stack([v[:, 0], v[:, 2], -v[:, 1]], 1)


def world_vertices(obj, depsgraph):
    ev = obj.evaluated_get(depsgraph)
    me = ev.to_mesh()
    co = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    m = np.array(ev.matrix_world)
    co = co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
    ev.to_mesh_clear()
    return to_gltf(co)


def read_bvh(path, frames, out, prefix):
    """A .bvh by Blender's BVH importer (default options: frames from 1, Y up): bone
    names, "connected", and "heads" (len(FRAMES), B, 3) every bone's head at capture frame
    k (Blender frame 1 + k) in glTF's axes, the file's units."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    # Debian's Blender 3.4 runs Python 3.11, and its BVH importer opens the file with mode
    # "rU" (gone in 3.11): open it as "r", the same for a text file
    real_open = builtins.open
    builtins.open = lambda f, mode="r", *a, **k: real_open(f, mode.replace("U", ""), *a, **k)
    try:
        bpy.ops.import_anim.bvh(filepath=path)
    finally:
        builtins.open = real_open
    arm = next(o for o in scene.objects if o.type == "ARMATURE")
    names = [b.name for b in arm.data.bones]
    out[prefix + "bones"] = np.array(names)
    out[prefix + "connected"] = np.array([b.use_connect for b in arm.data.bones])
    m = np.array(arm.matrix_world)
    heads = []
    for k in frames:
        scene.frame_set(1 + int(k))
        h = np.array([arm.pose.bones[n].head for n in names])
        heads.append(to_gltf(h @ m[:3, :3].T + m[:3, 3]))
    out[prefix + "heads"] = np.stack(heads)


def read(path, fps, count, frames, out, prefix):
    if path.endswith(".bvh"):
        return read_bvh(path, frames, out, prefix)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = max(1, round(fps))
    scene.render.fps_base = scene.render.fps / fps
    if path.endswith(".fbx"):
        bpy.ops.import_scene.fbx(filepath=path)
    else:
        bpy.ops.import_scene.gltf(filepath=path)
    arm = next(o for o in scene.objects if o.type == "ARMATURE")
    mesh = next(o for o in scene.objects if o.type == "MESH")
    bones = list(arm.data.bones)
    names = [b.name for b in bones]
    out[prefix + "bones"] = np.array(names)
    out[prefix + "parents"] = np.array([names.index(b.parent.name) if b.parent else -1
                                        for b in bones])
    out[prefix + "connected"] = np.array([b.use_connect for b in bones])
    groups = [g.name for g in mesh.vertex_groups]
    out[prefix + "groups"] = np.array(groups)
    w = np.zeros((len(mesh.data.vertices), len(groups)), np.float32)
    for v in mesh.data.vertices:
        for g in v.groups:
            w[v.index, g.group] = g.weight
    out[prefix + "weights"] = w
    out[prefix + "modifiers"] = np.array([m.type for m in mesh.modifiers])
    sizes = [tuple(n.image.size) for m in mesh.data.materials if m and m.node_tree
             for n in m.node_tree.nodes if n.type == "TEX_IMAGE" and n.image]
    out[prefix + "image_sizes"] = np.array(sizes, np.int64).reshape(-1, 2)
    action = arm.animation_data.action if arm.animation_data else None
    out[prefix + "frame_range"] = np.array(action.frame_range if action else (0, 0))
    out[prefix + "fps"] = np.array(scene.render.fps / scene.render.fps_base)
    pose(scene, mesh, count, frames, out, prefix)
    # as the file has it: Blender's FBX importer connects a bone whose parent points at its
    # head, and a connected bone ignores its location keys; free them and pose again
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    for eb in arm.data.edit_bones:
        eb.use_connect = False
    bpy.ops.object.mode_set(mode="OBJECT")
    pose(scene, mesh, count, frames, out, prefix + "free_")


def pose(scene, mesh, count, frames, out, prefix):
    """The mesh's rest and posed world vertices (glTF axes) into out[prefix + ...]."""
    co = np.empty(len(mesh.data.vertices) * 3)
    mesh.data.vertices.foreach_get("co", co)
    m = np.array(mesh.matrix_world)
    out[prefix + "rest"] = to_gltf(co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3])
    posed = []
    first, last = out[prefix.replace("free_", "") + "frame_range"]
    step = (last - first) / max(count - 1, 1)
    for k in frames:
        f = first + k * step
        scene.frame_set(int(np.floor(f)), subframe=float(f - np.floor(f)))
        posed.append(world_vertices(mesh, bpy.context.evaluated_depsgraph_get()))
    out[prefix + "posed"] = np.stack(posed)


def main():
    args = sys.argv[sys.argv.index("--") + 1:]
    dst, fps, count, frames, files = args[0], float(args[1]), int(args[2]), args[3], args[4:]
    frames = [float(f) for f in frames.split(",")]
    out = {}
    for i, path in enumerate(files):
        read(path, fps, count, frames, out, f"{i}_")
    np.savez(dst, **out)


main()
