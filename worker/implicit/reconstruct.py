"""The implicit clothed surface of one photo: the network's occupancy over a grid around
the fitted body, joined with the body's core (its inside deeper than `CORE_DEPTH_M`, the
hands' deeper than `THIN_CORE_DEPTH_M`, so no limb of the body can break off or go
missing: seed 001's failure mode of pixel-only methods, and what the largest-component
cleanup did to one real photo's limb), marching
cubes, the largest component, then an `Avatar` that keeps the fitted body's skeleton and
pose, with the new mesh skinned by anny's weights (carried over from the body), unposed
to the rest pose, and given a front/back UV atlas."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from worker.body.avatar import Avatar
from worker.body.parts import PART_INDEX, vertex_parts
from worker.fitting import silhouette
from worker.implicit.features import make_scene
from worker.implicit.mesh import (
    front_back_uv,
    largest_component,
    marching_cubes,
    signed_volume,
    transfer_skin,
    unpose,
)
from worker.implicit.net import ImplicitNet

CHUNK = 65536  # points per network call
CORE_DEPTH_M = 0.015  # the body's inside deeper than this is always occupied, metres
CORE_LEVEL = 0.75  # ... with at least this occupancy (above the 0.5 surface level)
THIN_CORE_DEPTH_M = 0.004  # the same for the inside of the thin parts (hands), metres
THIN_PARTS = ("hand.L", "hand.R")  # thinner than 2 * CORE_DEPTH_M: no core of that depth


@dataclass
class Result:
    """avatar: the clothed avatar (one frame); grid: (X, Y, Z) samples of the occupancy
    grid; cell_m: its spacing, metres; components_dropped_faces: faces of the pieces the
    cleanup dropped (0: marching cubes gave one piece); volume_m3: the kept mesh's enclosed
    volume (positive: wound outwards)."""

    avatar: Avatar
    grid: tuple[int, int, int]
    cell_m: float
    components_dropped_faces: int
    volume_m3: float


@torch.no_grad()
def body_occupancy(net: ImplicitNet, body: np.ndarray, faces: np.ndarray, rest: np.ndarray,
                   K: np.ndarray, mask: np.ndarray, photo: np.ndarray, resolution: int,
                   with_core: bool = True, thin: np.ndarray | None = None,
                   ) -> tuple[np.ndarray, np.ndarray, float]:
    """The network's occupancy probability on a grid over the box around a body given in
    camera coordinates: body (V, 3) metres, faces (F, 3), rest (V, 3) its rest pose, K
    (3, 3) the photo's intrinsics; mask (H, W) the person mask, photo (H, W, 3) uint8 RGB;
    `resolution` cells along the box's longest side; with_core: the body's core (inside
    deeper than `CORE_DEPTH_M`) at least `CORE_LEVEL`; thin: (V,) bool, the body's
    vertices of thin parts (`thin_vertices`), whose inside is core from
    `THIN_CORE_DEPTH_M` deep (points nearest one of them). Returns (probabilities
    (X, Y, Z) float32 indexed [x, y, z], the first sample (3,), spacing m)."""
    sc = make_scene(body, faces, rest, K, mask, photo)
    ext = sc.hi - sc.lo
    h = float(ext.max() / resolution)
    axes = [sc.lo[a] + h * (np.arange(int(np.ceil(ext[a] / h)) + 1)) for a in range(3)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1)
    maps = net.encode(torch.from_numpy(sc.image)[None], torch.from_numpy(sc.grid)[None])
    out = np.empty(len(pts), np.float32)
    core = np.empty(len(pts), bool)
    for s in range(0, len(pts), CHUNK):
        sdf, near = sc.body_sdf(pts[s:s + CHUNK])  # once for the inputs and the core
        gc, uv, extra = (torch.from_numpy(x)[None]
                         for x in sc.point_inputs(pts[s:s + CHUNK], sdf))
        out[s:s + CHUNK] = torch.sigmoid(net.decode(maps, gc, uv, extra))[0].numpy()
        core[s:s + CHUNK] = sdf < -CORE_DEPTH_M
        if thin is not None:
            core[s:s + CHUNK] |= thin[near] & (sdf < -THIN_CORE_DEPTH_M)
    if with_core:
        out[core] = np.maximum(out[core], CORE_LEVEL)
    return out.reshape(X.shape), sc.lo, h


def body_surface(net: ImplicitNet, body: np.ndarray, faces: np.ndarray, rest: np.ndarray,
                 K: np.ndarray, mask: np.ndarray, photo: np.ndarray, resolution: int,
                 with_core: bool = True, thin: np.ndarray | None = None,
                 ) -> tuple[np.ndarray, np.ndarray, int, tuple[int, int, int], float]:
    """The clothed surface around a body in camera coordinates (arguments as
    `body_occupancy`): marching cubes, its largest component. Returns (vertices (V, 3)
    camera coordinates, metres; faces (F, 3); faces of the dropped pieces; the grid's
    samples (X, Y, Z); its spacing, metres)."""
    occ, lo, h = body_occupancy(net, body, faces, rest, K, mask, photo, resolution, with_core,
                                thin)
    v, f_all = marching_cubes(occ, lo, h)
    v, f = largest_component(v, f_all)
    return v, f, int(len(f_all) - len(f)), tuple(occ.shape), h


def reconstruct(net: ImplicitNet, naked: Avatar, mask: np.ndarray, photo: np.ndarray,
                resolution: int, with_core: bool = True) -> Result:
    """The clothed avatar from the fitted body `naked` (one frame), the photo's person
    mask (H, W) and the photo (H, W, 3) uint8 RGB; with_core False: the network's
    occupancy alone (no body core)."""
    cam = naked.camera
    body = cam.to_camera(naked.posed(0, with_offsets=False))
    v_cam, f, dropped, grid, h = body_surface(net, body, naked.faces, naked.rest_vertices,
                                              cam.K, mask, photo, resolution, with_core,
                                              thin_vertices(naked))
    world = cam.to_world(v_cam)
    posed_body = naked.posed(0, with_offsets=False)
    si, sw = transfer_skin(world, posed_body, naked.skin_indices, naked.skin_weights,
                           len(naked.bone_labels))
    rest = unpose(world, si, sw, naked.bone_poses[0], naked.rest_bone_poses)
    tri = v_cam[f]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    uv, face_uv = front_back_uv(cam.project(world)[0], fn, f)
    av = replace(naked, rest_vertices=rest.astype(np.float32),
                 offsets=np.zeros_like(rest, dtype=np.float32), faces=f, uv=uv,
                 face_uv=face_uv, skin_indices=si, skin_weights=sw, frame_offsets=None,
                 texture=None)
    return Result(av, grid, h, dropped, signed_volume(world, f))


def thin_vertices(body: Avatar) -> np.ndarray:
    """(V,) bool: the body's vertices of `THIN_PARTS` (by their skinning weights)."""
    parts = vertex_parts(body.skin_indices, body.skin_weights, body.bone_labels)
    return np.isin(parts, [PART_INDEX[p] for p in THIN_PARTS])


def mask_iou(av: Avatar, mask: np.ndarray) -> float:
    """Silhouette IoU of the avatar's frame 0 with the photo's mask (H, W)."""
    return silhouette.mesh_iou(av.posed(0), av.faces, av.camera, mask)
