"""From occupancy to an animatable mesh: marching cubes (scikit-image) cleaned to its
largest connected component, anny's skinning weights carried over from the fitted body,
the mesh unposed into the body's rest pose, and a front/back UV atlas.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

SKIN_NEIGHBOURS = 8  # body vertices a mesh vertex takes its skinning weights from
SKIN_INFLUENCES = 8  # bone influences kept per vertex


def marching_cubes(occupancy: np.ndarray, lo: np.ndarray, spacing: float,
                   level: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """The surface at `level` of an occupancy grid (X, Y, Z) indexed [x, y, z] with its
    first sample at `lo` ((3,) metres) and `spacing` metres between samples, closed at
    the grid's border (padded empty). Returns vertices (V, 3) float64 metres and faces
    (F, 3) int64 wound so their right-hand normals point out of the occupied region."""
    from skimage.measure import marching_cubes as mc

    vol = np.pad(np.asarray(occupancy, np.float32), 1)
    if not (vol.min() < level < vol.max()):
        raise ValueError("the occupancy never crosses the level: no surface")
    v, f, _, _ = mc(vol, level, spacing=(spacing,) * 3)
    v = v - spacing + np.asarray(lo, np.float64)  # undo the padding
    # scikit-image winds the faces with normals towards the lower values for "descent":
    # flip them so the right-hand rule points out of the occupied region
    return v, np.ascontiguousarray(f[:, ::-1]).astype(np.int64)


def vertex_components(faces: np.ndarray, vertices: int) -> tuple[int, np.ndarray]:
    """Connected components by shared vertices of a mesh of `vertices` vertices and faces
    (F, 3): their count (a vertex no face uses is one of its own) and each vertex's
    label (V,)."""
    rows = np.repeat(np.arange(len(faces)), 3)
    a = sp.csr_matrix((np.ones(len(rows)), (rows, np.asarray(faces).ravel())),
                      shape=(len(faces), vertices))
    return connected_components(a.T @ a, directed=False)


def largest_component(vertices: np.ndarray, faces: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The connected component (by shared vertices) with the most faces; vertices
    renumbered, unused ones dropped."""
    n = len(vertices)
    k, label = vertex_components(faces, n)
    if k > 1:
        best = np.bincount(label[faces[:, 0]]).argmax()
        faces = faces[label[faces[:, 0]] == best]
    used = np.unique(faces)
    remap = np.full(n, -1, np.int64)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[faces]


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Enclosed volume (m^3), positive when the faces are wound outwards."""
    t = vertices[faces]
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6)


def transfer_skin(points: np.ndarray, body: np.ndarray, skin_indices: np.ndarray,
                  skin_weights: np.ndarray, bones: int, neighbours: int = SKIN_NEIGHBOURS,
                  influences: int = SKIN_INFLUENCES) -> tuple[np.ndarray, np.ndarray]:
    """Skinning weights for `points` (N, 3) from the body (V, 3, same pose and frame) whose
    vertices have (V, K) `skin_indices` / `skin_weights` over `bones` bones: the weights of
    the nearest body vertices, averaged with inverse-distance weights (the smoothing),
    cut to the `influences` largest and renormalised. Returns (N, influences) int64 bone
    indices and float32 weights whose rows sum to 1."""
    d, idx = cKDTree(body).query(points, k=neighbours, workers=1)
    w = 1.0 / np.maximum(d, 1e-4)
    w /= w.sum(1, keepdims=True)
    dense = np.zeros((len(points), bones), np.float64)
    rows = np.repeat(np.arange(len(points)), neighbours * skin_indices.shape[1])
    cols = skin_indices[idx].reshape(len(points), -1)
    vals = (w[..., None] * skin_weights[idx]).reshape(len(points), -1)
    np.add.at(dense, (rows, cols.ravel()), vals.ravel())
    top = np.argsort(-dense, axis=1)[:, :influences]
    tw = np.take_along_axis(dense, top, 1)
    tw /= np.maximum(tw.sum(1, keepdims=True), 1e-12)
    return top.astype(np.int64), tw.astype(np.float32)


def unpose(points: np.ndarray, skin_indices: np.ndarray, skin_weights: np.ndarray,
           bone_poses: np.ndarray, rest_bone_poses: np.ndarray) -> np.ndarray:
    """Rest-pose positions (N, 3) of posed `points` (N, 3, world, metres) under linear
    blend skinning: each point's blended bone transform inverted. bone_poses,
    rest_bone_poses: (B, 4, 4). `worker.body.model.lbs` of the result gives `points`."""
    G = bone_poses @ np.linalg.inv(rest_bone_poses)  # (B, 4, 4)
    M = np.einsum("nk,nkij->nij", skin_weights.astype(np.float64), G[skin_indices])
    ph = np.concatenate([points, np.ones((len(points), 1))], 1)
    return np.einsum("nij,nj->ni", np.linalg.inv(M), ph)[:, :3]


def front_back_uv(pixels: np.ndarray, normals_cam: np.ndarray, faces: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """A UV atlas from one view: the faces that face the camera on the left half, the rest
    on the right half, each by its corners' image position. pixels: (V, 2) projected
    vertices; normals_cam: (F, 3) face normals, camera coordinates (facing the camera:
    negative z). Returns uv (2V, 2) float32 (v up; vertex i's front uv at 2i, back at
    2i + 1) and face_uv (F, 3) int64."""
    lo, hi = pixels.min(0), pixels.max(0)
    side = float((hi - lo).max()) * 1.02
    c = (lo + hi) / 2
    q = (pixels - c) / side + 0.5  # 0..1, square
    u_front = 0.01 + 0.48 * q[:, 0]
    u_back = 0.51 + 0.48 * (1 - q[:, 0])  # the back half reads left-right as seen from behind
    v = 1 - (0.01 + 0.98 * q[:, 1])
    uv = np.empty((2 * len(pixels), 2), np.float32)
    uv[0::2] = np.stack([u_front, v], 1)
    uv[1::2] = np.stack([u_back, v], 1)
    back = (normals_cam[:, 2] >= 0).astype(np.int64)
    return uv, faces * 2 + back[:, None]
