"""Blender script: our avatar .glb -> FBX (mesh, armature, skin, texture embedded, the
"capture" animation baked at the avatar's frame rate).

Usage: blender -b --factory-startup --python glb_to_fbx.py -- IN.glb OUT.fbx FPS

The scene runs at FPS and the imported keys are moved so capture frame k is Blender (and
FBX) frame k, baked once per frame. Axes: Blender's glTF importer turns glTF's Y up into
Blender's Z up; the FBX exporter writes Y up, -Z forward (the default of FBX and of
Unity's and Unreal's importers), units metres (scale 1, "apply unit scale"). Leaf bones
are not added.
"""

import sys

import numpy

if not hasattr(numpy, "bool"):  # Blender 3.4's glTF importer uses numpy.bool (gone in 1.24)
    numpy.bool = bool

import bpy  # noqa: E402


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
