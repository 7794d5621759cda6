"""The avatar on a finer mesh: one midpoint subdivision (each triangle into four).

anny ships no finer topology than its default (13718 vertices; its other topologies are
coarser), so the wrinkle stage splits every edge at its middle: 13718 -> 54852 vertices,
27420 -> 109680 triangles (close to the 4x of seed 000's high-resolution SMPL). A new
vertex takes the mean of its edge's two ends for every per-vertex quantity: rest position,
offsets, per-frame offsets and skin weights (the two ends' influences merged, the largest
`K` kept and renormalised); its texture coordinate is the middle of the edge in UV space,
split along the same seams as the ends' (anny's UVs are indexed apart from the vertices).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from worker.body.avatar import Avatar


def _split(faces: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Edges (E, 2) of faces (F, 3) over n points and the faces (4F, 3) of the split
    mesh, whose point n + e is edge e's middle."""
    f = np.asarray(faces, np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = np.sort(e, 1)
    edges, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(3, -1).T + n  # (F, 3): middles of edges 01, 12, 20
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    ab, bc, ca = inv[:, 0], inv[:, 1], inv[:, 2]
    out = np.concatenate([np.stack([a, ab, ca], 1), np.stack([ab, b, bc], 1),
                          np.stack([ca, bc, c], 1), np.stack([ab, bc, ca], 1)])
    return edges, out


def _mid(x: np.ndarray, edges: np.ndarray, axis: int = 0) -> np.ndarray:
    """x with each edge's mean of its two ends appended along `axis`."""
    x = np.asarray(x)
    a, b = np.take(x, edges[:, 0], axis), np.take(x, edges[:, 1], axis)
    return np.concatenate([x, ((a.astype(np.float64) + b) / 2).astype(x.dtype)], axis)


def _skin(idx: np.ndarray, w: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Skin influences (V + E, K) with the edges' middles: both ends' K influences at
    half weight, the same bone summed, the K largest kept and renormalised."""
    K = idx.shape[1]
    ci = np.concatenate([idx[edges[:, 0]], idx[edges[:, 1]]], 1)  # (E, 2K)
    cw = np.concatenate([w[edges[:, 0]], w[edges[:, 1]]], 1) / 2
    same = ci[:, :, None] == ci[:, None, :]
    first = np.argmax(same, axis=2) == np.arange(2 * K)[None]  # first of each bone
    tot = (same * cw[:, None, :]).sum(2) * first
    order = np.argsort(-tot, 1)[:, :K]
    ni = np.take_along_axis(ci, order, 1)
    nw = np.take_along_axis(tot, order, 1)
    nw = nw / np.maximum(nw.sum(1, keepdims=True), 1e-12)
    ni = np.where(nw > 0, ni, 0)
    return (np.concatenate([idx, ni]).astype(idx.dtype),
            np.concatenate([w, nw]).astype(w.dtype))


def subdivide(av: Avatar) -> Avatar:
    """The avatar on the midpoint-subdivided mesh (module docstring); every per-vertex
    array gains the edge middles after the original vertices, so vertex i < V is still
    vertex i. The texture, if any, is kept (the UV layout is the same)."""
    n = len(av.rest_vertices)
    edges, faces = _split(av.faces, n)
    uv_edges, face_uv = _split(av.face_uv, len(av.uv))
    idx, w = _skin(av.skin_indices, av.skin_weights, edges)
    return replace(
        av, rest_vertices=_mid(av.rest_vertices, edges), offsets=_mid(av.offsets, edges),
        faces=faces, uv=_mid(av.uv, uv_edges), face_uv=face_uv, skin_indices=idx,
        skin_weights=w,
        frame_offsets=None if av.frame_offsets is None else _mid(av.frame_offsets, edges, 1))
