"""A synthetic multi-view scene with known answers for the part-mask and deformation tests.

An anny body (phenotype 0.5) in T walking frames is the "fitted body"; the ground truth is the
same body wearing a known smooth offset along its rest normals (thickness blended per part
by the skinning weights: 20 mm torso, 18 mm thighs, 12 mm upper arms and calves, 6 mm
forearms, 4 mm feet, none on head and hands), skinned into the same poses. Both are rendered
into C look-at cameras on a ring around the person; the person masks are the clothed
silhouettes, the true part maps the clothed mesh labelled with the body's vertex parts.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from tests.helpers.avatars import anny_avatar, normal_offsets, part_thickness
from worker.body.avatar import Avatar
from worker.clothing.partmasks import render_parts
from worker.render.camera import Camera, look_at_camera

THICKNESS = {"torso": 0.020, "upperleg": 0.018, "upperarm": 0.012, "lowerleg": 0.012,
             "lowerarm": 0.006, "foot": 0.004}


@dataclass
class Scene:
    """avatar: the fitted (naked) body, offsets zero; clothed: (T, V, 3) true surfaces;
    true_offsets: (V, 3) rest-pose truth; cameras: C views; masks: (C, T, H, W) bool;
    images: (C, T, H, W, 3) uint8; truth_parts: (C, T, H, W) int8 true part maps."""

    avatar: Avatar
    clothed: np.ndarray
    true_offsets: np.ndarray
    cameras: list[Camera]
    masks: np.ndarray
    images: np.ndarray
    truth_parts: np.ndarray


@functools.lru_cache(maxsize=4)
def scene(frames: int = 1, views: int = 5, width: int = 240, height: int = 320) -> Scene:
    from worker.bench.motion import Rig, walking
    from worker.body.model import model
    from worker.body.parts import face_parts, vertex_parts

    m = model()
    rig = Rig(m.bone_labels, np.zeros((len(m.bone_labels), 3)))
    poses = walking(rig, max(frames, 2) * 4, cycles=0.5, stride_m=0.25)[1:1 + frames * 2:2]
    av = anny_avatar(poses, None, fps=10.0)
    faces = av.faces
    si, sw, labels = av.skin_indices, av.skin_weights, av.bone_labels
    true_off = normal_offsets(av, part_thickness(av, THICKNESS))
    clothed_av = Avatar(**{**av.__dict__, "offsets": true_off})
    clothed = clothed_av.posed()
    naked = av.posed()
    center = naked[0].mean(0)
    cams = []
    for i in range(views):
        a = 2 * np.pi * i / views + 0.3
        eye = center + np.array([2.6 * np.sin(a), -2.6 * np.cos(a), 0.3 + 0.25 * (i % 2)])
        cams.append(look_at_camera(eye, center, width, height, fov_y_deg=42.0))
    av.camera = cams[0]
    flab = face_parts(faces, vertex_parts(si, sw, labels))
    truth = np.empty((views, frames, height, width), np.int8)
    for c, cam in enumerate(cams):
        for t in range(frames):
            truth[c, t] = render_parts(clothed[t], faces, flab, cam)[0]
    masks = truth >= 0
    images = np.where(masks[..., None], np.uint8(180), np.uint8(40)).astype(np.uint8)
    return Scene(av, clothed, true_off, cams, masks, images, truth)
