"""Blender script: our avatar .glb -> FBX (mesh, armature, skin, texture embedded, the
"capture" animation baked at the avatar's frame rate).

Usage: blender -b --factory-startup --python glb_to_fbx.py -- IN.glb OUT.fbx FPS

The scene runs at FPS and the imported keys are moved so capture frame k is Blender (and
FBX) frame k, baked once per frame. Axes: Blender's glTF importer turns glTF's Y up into
Blender's Z up; the FBX exporter writes Y up, -Z forward (the default of FBX and of
Unity's and Unreal's importers), units metres (scale 1, "apply unit scale"). Leaf bones
are not added.

Bones kept free (`free_bones`): Blender's FBX importer joins ("connects") a bone to its
parent when the child's head lies on the parent's axis at the child's distance, and a
joined bone ignores its location keys. Our bones point at their child (the glTF
importer's choice, and anny's own frames), so a skeleton whose joints move against each
other (the Mixamo re-rig's small stretches) replayed off by centimetres once read back.
Every bone with children is turned `TILT` about its own X axis at rest, and the motion is
re-keyed so every bone deforms the mesh exactly as before (pose' = pose @ rest^-1 @
rest'); read back, no bone is joined and every key acts.
"""

import sys

import numpy

if not hasattr(numpy, "bool"):  # Blender 3.4's glTF importer uses numpy.bool (gone in 1.24)
    numpy.bool = bool

import bpy  # noqa: E402
from mathutils import Matrix  # noqa: E402

TILT = 0.01  # radians (0.57 degrees): the tip misses the child's head by 1 % of the bone


def _depth(bone) -> int:
    return 0 if bone.parent is None else 1 + _depth(bone.parent)


def free_bones(scene, arm, first: int, last: int) -> None:
    """Tilt every bone of `arm` that has children by TILT at rest and key its motion again
    at frames first..last (one key a frame, linear) so the deformation is unchanged."""
    frames = range(first, last + 1)
    names = [b.name for b in sorted(arm.data.bones, key=_depth)]  # parents first
    posed = []
    for f in frames:
        scene.frame_set(f)
        posed.append({n: arm.pose.bones[n].matrix.copy() for n in names})
    old_rest = {n: arm.data.bones[n].matrix_local.copy() for n in names}

    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    tilt = Matrix.Rotation(TILT, 4, "X")
    for eb in arm.data.edit_bones:
        eb.use_connect = False
    for eb in arm.data.edit_bones:
        if eb.children:
            eb.matrix = eb.matrix @ tilt
    bpy.ops.object.mode_set(mode="OBJECT")
    rest = {n: arm.data.bones[n].matrix_local.copy() for n in names}
    parent = {n: (arm.data.bones[n].parent.name if arm.data.bones[n].parent else None)
              for n in names}
    turn = {n: old_rest[n].inverted() @ rest[n] for n in names}

    keys = {n: ([], [], []) for n in names}  # location, rotation, scale per frame
    for pose in posed:
        new = {n: pose[n] @ turn[n] for n in names}
        for n in names:
            p = parent[n]
            if p is None:
                basis = rest[n].inverted() @ new[n]
            else:
                basis = (rest[p].inverted() @ rest[n]).inverted() @ new[p].inverted() @ new[n]
            loc, rot, scl = basis.decompose()
            prev = keys[n][1][-1] if keys[n][1] else None
            if prev is not None and prev.dot(rot) < 0:
                rot.negate()
            keys[n][0].append(loc)
            keys[n][1].append(rot)
            keys[n][2].append(scl)

    old = arm.animation_data.action
    action = bpy.data.actions.new(old.name if old else "capture")
    for n in names:
        pb = arm.pose.bones[n]
        pb.rotation_mode = "QUATERNION"
        for path, values in zip(("location", "rotation_quaternion", "scale"), keys[n], strict=True):
            for i in range(len(values[0])):
                curve = action.fcurves.new(f'pose.bones["{n}"].{path}', index=i,
                                           action_group=n)
                curve.keyframe_points.add(len(values))
                co = [c for f, v in zip(frames, values, strict=True) for c in (f, v[i])]
                curve.keyframe_points.foreach_set("co", co)
                for key in curve.keyframe_points:
                    key.interpolation = "LINEAR"
                curve.update()
    arm.animation_data.action = action
    if old is not None:
        bpy.data.actions.remove(old)


def main() -> None:
    src, dst, fps = sys.argv[sys.argv.index("--") + 1:][:3]
    fps = float(fps)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = max(1, round(fps))
    scene.render.fps_base = scene.render.fps / fps
    bpy.ops.import_scene.gltf(filepath=src)
    # the importer keys time t at frame t * render.fps (fps_base left out): rescale so
    # capture frame k (t = k / FPS) is frame k, which the FBX then times at FPS
    stretch = fps / scene.render.fps
    for action in bpy.data.actions:
        for curve in action.fcurves:
            for key in curve.keyframe_points:
                for point in (key.co, key.handle_left, key.handle_right):
                    point.x *= stretch
    actions = list(bpy.data.actions)
    if actions:
        start, end = actions[0].frame_range
        scene.frame_start, scene.frame_end = int(round(start)), int(round(end))
    arm = next(o for o in scene.objects if o.type == "ARMATURE")
    if arm.animation_data and arm.animation_data.action:
        start, end = arm.animation_data.action.frame_range
        free_bones(scene, arm, int(round(start)), int(round(end)))
    for image in bpy.data.images:  # the importer packs the .glb's images; FBX embeds them
        if image.source == "FILE" and not image.packed_file:
            image.pack()
    bpy.ops.export_scene.fbx(
        filepath=dst, path_mode="COPY", embed_textures=True, bake_anim=True,
        bake_anim_use_all_actions=False, bake_anim_use_nla_strips=False,
        bake_anim_force_startend_keying=True, bake_anim_simplify_factor=0.0,
        add_leaf_bones=False, axis_forward="-Z", axis_up="Y", apply_unit_scale=True,
        object_types={"ARMATURE", "MESH"}, use_armature_deform_only=False)


main()
