"""What the monocular pipeline builds, handed from stage to stage and to the exporters.

`Avatar` is one person: the anny body (phenotype-shaped rest mesh, skeleton, skinning)
plus a clothed offset field D in the rest pose, per-frame poses and refinements, and the
camera that saw them. All 3D quantities are in anny's world frame (metres, Z up); the
camera maps that world into the image (`worker.render.camera.Camera`, OpenCV convention).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from worker.body.expressions import Expressions
from worker.body.model import lbs, skin_matrix
from worker.render.camera import Camera


@dataclass
class Avatar:
    """One captured person.

    rest_vertices: (V, 3) float32 metres, the shaped body in its rest pose (no offsets).
    offsets: (V, 3) float32 metres, the consensus clothed offsets D (rest pose).
    faces: (F, 3) int64 triangles.
    uv: (U, 2) float32 texture coordinates (v up, anny's convention); face_uv: (F, 3) int64
        UV index per triangle corner (UVs are indexed separately from vertices).
    skin_indices, skin_weights: (V, K) int64 / float32 bone influences (rows sum to 1).
    bone_labels: B names; bone_parents: (B,) int64, -1 for the root.
    rest_bone_poses: (B, 4, 4) float64 world transforms of the bones at rest.
    bone_poses: (T, B, 4, 4) float64 world transforms of the bones in each used frame.
    frame_offsets: (T, V, 3) float32 metres, per-frame refinement on top of D (rest pose),
        or None.
    camera: the camera of the video (world -> camera; fixed for a static camera).
    frame_indices: (T,) int64, each used frame's index in the source video.
    sample_indices: (T,) int64, each used frame's index into the sampled frames
        (the state's ``frames.images`` and the perception arrays).
    fps: frames a second of the used frames (for the animation).
    phenotype: (6,) float32 anny phenotype (gender, age, muscle, weight, height,
        proportions) in 0..1.
    texture: (S, S, 3) uint8 RGB baked texture, or None before the texture stage.
    expressions: the face's facial actions over a head video (a parts job), exported as
        morph targets with their own animation; None for the other kinds.
    """

    rest_vertices: np.ndarray
    offsets: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    face_uv: np.ndarray
    skin_indices: np.ndarray
    skin_weights: np.ndarray
    bone_labels: list[str]
    bone_parents: np.ndarray
    rest_bone_poses: np.ndarray
    bone_poses: np.ndarray
    camera: Camera
    frame_indices: np.ndarray
    sample_indices: np.ndarray
    fps: float
    phenotype: np.ndarray
    frame_offsets: np.ndarray | None = None
    texture: np.ndarray | None = None
    expressions: Expressions | None = None

    @property
    def num_frames(self) -> int:
        return int(self.bone_poses.shape[0])

    def with_root_shifts(self, shifts: np.ndarray) -> Avatar:
        """A copy whose whole body in frame t is moved by shifts[t] ((T, 3) metres, anny
        world): every bone's world translation shifts with the root."""
        poses = self.bone_poses.copy()
        poses[:, :, :3, 3] += np.asarray(shifts, np.float64)[:, None, :]
        return replace(self, bone_poses=poses)

    @property
    def clothed_rest(self) -> np.ndarray:
        """(V, 3) float32 metres: rest pose plus D."""
        return (self.rest_vertices + self.offsets).astype(np.float32)

    @cached_property
    def skin(self):
        """The skinning weights as a scipy CSR (V, B) (`worker.body.model.skin_matrix`),
        built once per avatar for every frame `posed`, the offsets solver and the
        features skin: it took half of a frame's skinning when built per call."""
        return skin_matrix(self.skin_indices, self.skin_weights, len(self.rest_bone_poses))

    def posed(self, t: int | None = None, refined: bool = True,
              with_offsets: bool = True) -> np.ndarray:
        """Vertices in frame t ((V, 3)) or in every frame ((T, V, 3)), metres.

        refined: add the frame's own offsets; with_offsets: add D (False: the naked body).
        """
        frames = range(self.num_frames) if t is None else [t]
        out = []
        for i in frames:
            rest = self.rest_vertices.astype(np.float64)
            if with_offsets:
                rest = rest + self.offsets
                if refined and self.frame_offsets is not None:
                    rest = rest + self.frame_offsets[i]
            out.append(lbs(rest, self.skin_indices, self.skin_weights, self.bone_poses[i],
                           self.rest_bone_poses, skin=self.skin))
        return out[0] if t is not None else np.stack(out)


def naked_avatar(m, out: dict, camera: Camera | None, frame_indices: np.ndarray,
                 sample_indices: np.ndarray, fps: float, phenotype: np.ndarray) -> Avatar:
    """The naked anny body of one forward pass as an `Avatar` (offsets zero, no texture).

    m: the anny model that ran; out: its output ("rest_vertices" (1, V, 3) metres,
    "rest_bone_poses" (1, B, 4, 4), "bone_poses" (T, B, 4, 4)); frame_indices,
    sample_indices: (T,) the video frame and the sampled frame of each pose; phenotype:
    (6,) in 0..1, the one the pass used."""
    rest = out["rest_vertices"][0].detach().numpy().astype(np.float32)
    return Avatar(
        rest_vertices=rest, offsets=np.zeros_like(rest), faces=m.faces.numpy().astype(np.int64),
        uv=m.texture_coordinates.numpy().astype(np.float32),
        face_uv=m.face_texture_coordinate_indices.numpy().astype(np.int64),
        skin_indices=m.vertex_bone_indices.numpy().astype(np.int64),
        skin_weights=m.vertex_bone_weights.numpy().astype(np.float32),
        bone_labels=list(m.bone_labels), bone_parents=np.asarray(m.bone_parents, np.int64),
        rest_bone_poses=out["rest_bone_poses"][0].detach().double().numpy(),
        bone_poses=out["bone_poses"].detach().double().numpy(), camera=camera,
        frame_indices=np.asarray(frame_indices, np.int64),
        sample_indices=np.asarray(sample_indices, np.int64), fps=float(fps),
        phenotype=np.asarray(phenotype, np.float32))
