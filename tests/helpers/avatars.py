"""Synthetic anny avatars whose every answer is known: poses, vertices (anny's own forward
pass) and camera."""

from __future__ import annotations

import functools

import numpy as np
import torch

from worker.body.avatar import Avatar, naked_avatar
from worker.body.parts import PART_INDEX, bone_parts
from worker.render.camera import Camera, look_at_camera
from worker.render.raster import rasterize, vertex_normals


def anny_avatar(poses: np.ndarray, camera: Camera | None, fps: float,
                frame_step: int = 1) -> Avatar:
    """The naked anny body (phenotype 0.5, offsets zero) in the bone poses `poses`
    ((T, B, 4, 4) anny pose parameters), seen by `camera`; frame t is video frame
    t * frame_step and sampled frame t."""
    from worker.body.model import model

    m = model()
    P = torch.as_tensor(poses, dtype=torch.float32)
    T = len(P)
    ph = torch.full((T, 6), 0.5)
    with torch.no_grad():
        out = m(pose_parameters=P, phenotype_kwargs=dict(zip(m.phenotype_labels, ph.T,
                                                             strict=True)))
    return naked_avatar(m, out, camera, np.arange(T) * frame_step, np.arange(T), fps,
                        np.full(6, 0.5, np.float32))


@functools.lru_cache(maxsize=2)
def synthetic_avatar(frames: int = 8, width: int = 256, height: int = 384) -> Avatar:
    """An anny body (phenotype 0.5) turning once in front of a fixed camera, with a 6 mm
    clothed offset D along the rest normals and a small per-frame refinement."""
    poses = turning_poses(frames)
    poses[:, 0, :3, 3] = [0.02, -0.01, 0.03]
    cam = look_at_camera([0.0, -3.0, 0.2], [0.0, 0.0, 0.0], width, height, fov_y_deg=45.0)
    av = anny_avatar(poses, cam, fps=12.0, frame_step=2)
    normals = vertex_normals(av.rest_vertices, av.faces)
    av.offsets = (0.006 * normals).astype(np.float32)
    wave = np.sin(np.arange(frames) / frames * 2 * np.pi)[:, None, None]
    av.frame_offsets = (0.002 * wave * normals[None]).astype(np.float32)
    return av


def turning_poses(frames: int, start_deg: float = 0.0) -> np.ndarray:
    """(T, B, 4, 4) anny poses: the A-pose body turning once about the vertical axis,
    root yaw from start_deg in steps of 360 / T degrees."""
    from worker.bench.motion import Rig, self_rotation
    from worker.body.model import model

    m = model()
    rig = Rig(m.bone_labels, np.zeros((len(m.bone_labels), 3)))
    return self_rotation(rig, frames, 1.0, start_deg).astype(np.float32)


def part_thickness(av: Avatar, thickness: dict[str, float]) -> np.ndarray:
    """(V,) metres: a thickness per body part (keys like "torso", "upperleg": a part name
    without its side), blended over each vertex's skinning weights; parts not named get 0."""
    per_part = np.zeros(len(PART_INDEX))
    for name, i in PART_INDEX.items():
        per_part[i] = thickness.get(name.split(".")[0], 0.0)
    bp = bone_parts(av.bone_labels)
    return (av.skin_weights * per_part[bp[av.skin_indices]]).sum(1)


def normal_offsets(av: Avatar, distance: np.ndarray) -> np.ndarray:
    """(V, 3) float32 metres: `distance` (V,) along the rest-pose vertex normals."""
    return (distance[:, None] * vertex_normals(av.rest_vertices, av.faces)).astype(np.float32)


def silhouettes(av: Avatar, refined: bool = True) -> np.ndarray:
    """(T, H, W) bool: the avatar's mesh in every frame seen by its camera."""
    return np.stack([rasterize(av.posed(t, refined=refined), av.faces, av.camera).mask
                     for t in range(av.num_frames)])


@functools.lru_cache(maxsize=1)
def bending_avatar(frames: int = 6) -> Avatar:
    """An anny body (phenotype 0.5) turning and bending: per frame, elbows, knees, hips,
    shoulders, spine, neck and a wrist rotated by up to 60 degrees about varying axes
    (anny's own forward pass), with the 6 mm offset D and a small per-frame refinement."""
    from scipy.spatial.transform import Rotation

    from worker.body.model import model

    labels = list(model().bone_labels)
    poses = turning_poses(frames).astype(np.float64)
    rng = np.random.default_rng(7)
    bent = ["lowerarm01.L", "lowerarm01.R", "lowerleg01.L", "lowerleg01.R", "upperleg01.L",
            "upperleg01.R", "upperarm01.L", "upperarm01.R", "spine03", "neck01", "wrist.R"]
    for t in range(frames):
        for name in bent:
            rv = rng.normal(size=3)
            rv *= np.deg2rad(rng.uniform(15, 60)) / np.linalg.norm(rv)
            poses[t, labels.index(name), :3, :3] = Rotation.from_rotvec(rv).as_matrix()
    poses[:, 0, :3, 3] = rng.normal(scale=0.05, size=(frames, 3))
    cam = look_at_camera([0.0, -3.0, 0.2], [0.0, 0.0, 0.0], 256, 384, fov_y_deg=45.0)
    av = anny_avatar(poses.astype(np.float32), cam, fps=10.0, frame_step=3)
    normals = vertex_normals(av.rest_vertices, av.faces)
    av.offsets = (0.006 * normals).astype(np.float32)
    wave = np.sin(np.arange(frames) / frames * 2 * np.pi)[:, None, None]
    av.frame_offsets = (0.002 * wave * normals[None]).astype(np.float32)
    return av
