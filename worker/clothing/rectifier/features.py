"""The gradient rectification network's input (seed 000 Sec. 3.3.1-3.3.2, Eq. 3.9-3.10):
per vertex of the canonical (rest-pose) anny+D mesh, the gradient of the 2D silhouette
energy of the frames it is seen in, taken back to the rest pose.

For one frame the clothed rest mesh X is posed (the avatar's bones), rasterized and its
silhouette boundary matched to the person mask with seed 000's Appendix A
correspondences (`worker.fitting.silhouette.correspondences`). A matched boundary vertex
i with projection p_i and target y_i gets the step that moves it onto y_i across the
viewing ray, -dE/dM_i scaled to metres: (y_i - p_i) * depth_i / focal in the camera's
x/y axes, rotated into the world and back into the rest pose by the inverse of the
vertex's blended bone rotation. Averaged over the frames that see the vertex (Eq. 3.9),
this is pose-, camera- and resolution-free, so the network trained on synthetic
subjects runs on any video.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from worker.body.avatar import Avatar
from worker.fitting import silhouette
from worker.render.raster import coverage, vertex_normals

MAX_MATCH_SHARE = 0.15  # longest correspondence, as a share of the longer image side
MISALIGNED_STRIDE = 2  # px grid of the misaligned pixels (Algorithm 1's target set)


@dataclass
class Gradient:
    """The silhouette gradient of a clothed rest mesh over some frames.

    step: (V, 3) float64 metres, rest pose: the mean over the frames that see each vertex
        of its 2D alignment step (zero where no frame sees it).
    seen: (V,) int: in how many frames the vertex was on the rendered silhouette.
    matches: boundary vertices over all frames.
    """

    step: np.ndarray
    seen: np.ndarray
    matches: int


def frame_step(av: Avatar, t: int, rest: np.ndarray, mask: np.ndarray, max_px: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """One frame's alignment steps: (boundary vertex ids (M,), rest-pose steps (M, 3)
    metres) of the rest mesh `rest` (V, 3) posed in frame t against `mask` (H, W); a
    boundary vertex without a correspondence (Algorithm 1 gives it none: no misaligned
    pixel is closer to it than to another) has step zero."""
    from worker.body.model import skin_transforms

    cam = av.camera
    M = skin_transforms(av.skin_indices, av.skin_weights, av.bone_poses[t], av.rest_bone_poses,
                        skin=av.skin)
    posed = np.einsum("vij,vj->vi", M[:, :3, :3], rest) + M[:, :3, 3]
    fid = coverage(posed, av.faces, cam, closed=True)
    vid, src = silhouette.boundary_vertices(posed, av.faces, cam, fid)
    if len(vid) == 0:
        return vid, np.zeros((0, 3))
    tgt = silhouette.misaligned(fid >= 0, mask, MISALIGNED_STRIDE)
    k, y = silhouette.correspondences(src, tgt)
    keep = np.linalg.norm(src[k] - y, axis=1) < max_px
    # boundary vertices no misaligned pixel voted for are where they should be: step 0
    r = np.zeros((len(vid), 2))
    r[k[keep]] = y[keep] - src[k[keep]]
    v = vid
    z = cam.to_camera(posed[v])[:, 2]
    d_cam = np.zeros((len(v), 3))
    d_cam[:, 0] = r[:, 0] * z / cam.K[0, 0]
    d_cam[:, 1] = r[:, 1] * z / cam.K[1, 1]
    d_world = d_cam @ cam.R  # R^T applied to row vectors
    # back to the rest pose: the inverse of the blended rotation (near-orthonormal)
    d_rest = np.linalg.solve(M[v, :3, :3], d_world[..., None])[..., 0]
    return v, d_rest


def gradient(av: Avatar, rest: np.ndarray, masks: np.ndarray, frames: np.ndarray
             ) -> Gradient:
    """The mean alignment step of the clothed rest mesh `rest` (V, 3) metres over the
    avatar frames `frames`, against masks (N, H, W) indexed by ``av.sample_indices``."""
    V = len(rest)
    acc = np.zeros((V, 3))
    seen = np.zeros(V, np.int64)
    max_px = MAX_MATCH_SHARE * max(av.camera.width, av.camera.height)
    n = 0
    for t in frames:
        v, d = frame_step(av, int(t), rest, masks[av.sample_indices[int(t)]], max_px)
        np.add.at(acc, v, d)
        np.add.at(seen, v, 1)
        n += len(v)
    step = acc / np.maximum(seen, 1)[:, None]
    return Gradient(step, seen, n)


NUM_FEATURES = 14


def vertex_features(rest: np.ndarray, faces: np.ndarray, grad: Gradient, mirror: np.ndarray,
                    centre: np.ndarray) -> np.ndarray:
    """(V, 14) float32 network input: the rest vertex relative to `centre` (3,) metres,
    its unit normal, its step (x10: decimetres), the mirrored vertex's step with x
    negated (the left-right symmetry cue of the seed's Sec. 3.3.5), and whether each of
    the two was seen (log of one plus the frame count)."""
    n = vertex_normals(rest, faces)
    s = grad.step * 10.0
    sm = s[mirror] * np.array([-1.0, 1.0, 1.0])
    seen = np.log1p(grad.seen.astype(np.float64))
    return np.concatenate([rest - centre, n, s, sm, seen[:, None], seen[mirror, None]],
                          1).astype(np.float32)
