"""Scoring one reconstruction (an `Avatar`) against a generated case's ground truth.

The ground truth lives in anny's world seen by the case's OpenCV camera; the avatar lives
in anny's world seen by its own (estimated) camera. Neither world is shared, so both are
compared in their camera frames (x right, y down, z forward, metres): the truth through
the true camera, the avatar through its camera. Surfaces are then aligned per seed 000
Sec. 4.1.3 (height scaling + ICP under translation, `metrics.align_height_translation`);
joints are compared root-relative (MPJPE) and after Procrustes (PA-MPJPE).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from worker.bench import metrics as M
from worker.bench.generate import read_ply
from worker.body.avatar import Avatar
from worker.body.model import FIT_BONES
from worker.render.camera import Camera
from worker.render.raster import rasterize, shade_texture

SURFACE_SAMPLES = 20000  # area samples per mesh for Chamfer and normal consistency
ICP_POINTS = 3000  # prediction points an alignment's ICP runs on
ROOT_BONE = "root"


@dataclass
class GroundTruth:
    """One single-person, single-camera clip's ground truth (see `worker.bench.generate`).

    directory: the clip's gt folder. camera: the true camera (world -> camera, source
    pixels). joints: (T, J, 3) float64 metres, world, anny bone heads in anny's bone order.
    fps: frames a second of the source video.
    """

    directory: Path
    camera: Camera
    joints: np.ndarray
    fps: float

    @classmethod
    def load(cls, case_dir: str | Path, clip: dict) -> GroundTruth:
        """Read a clip of a case; `clip` is its record in case.json."""
        gt = Path(case_dir) / clip["gt_dir"]
        cams = json.loads((gt / "cameras.json").read_text())["cameras"]
        if len(cams) != 1:
            raise ValueError(f"{gt}: {len(cams)} cameras, a monocular clip has one")
        joints = np.load(gt / "joints3d.npy").astype(np.float64)
        if joints.ndim != 3:
            raise ValueError(f"{gt}: joints3d.npy is {joints.shape}, one person expected")
        return cls(gt, Camera.from_dict(cams[0]), joints, float(clip.get("fps", 0.0)))

    @property
    def frames(self) -> int:
        return int(self.joints.shape[0])

    @property
    def up(self) -> np.ndarray:
        """(3,) the world's up (+Z) in the true camera's frame."""
        return self.camera.R @ np.array([0.0, 0.0, 1.0])

    def mesh(self, frame: int, naked: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Source frame's surface in the camera frame: (vertices (V, 3) float64 metres,
        faces (F, 3) int64); clothed by default, else the naked anny body."""
        v, f = read_ply(self.directory / ("naked" if naked else "meshes")
                        / f"frame_{frame:04d}.ply")
        return self.camera.to_camera(v), f.astype(np.int64)

    def mask(self, frame: int, size: tuple[int, int] | None = None) -> np.ndarray:
        """Source frame's person mask, (H, W) bool; resampled to size (width, height)
        pixels when given (area-weighted, then a pixel is in when over half covered)."""
        m = cv2.imread(str(self.directory / "masks" / f"frame_{frame:04d}.png"),
                       cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise FileNotFoundError(self.directory / "masks" / f"frame_{frame:04d}.png")
        m = (m > 0).astype(np.float32)
        if size is not None and tuple(size) != (m.shape[1], m.shape[0]):
            m = cv2.resize(m, tuple(size), interpolation=cv2.INTER_AREA)
        return m > 0.5


def spread(n: int, k: int) -> np.ndarray:
    """At most k evenly spaced indices into range(n), first and last included: (<= k,)."""
    if n <= 0 or k <= 0:
        return np.zeros(0, np.int64)
    return np.unique(np.linspace(0, n - 1, min(k, n)).round().astype(np.int64))


def surface_distances(vertices_a: np.ndarray, faces_a: np.ndarray, vertices_b: np.ndarray,
                      faces_b: np.ndarray, samples: int = SURFACE_SAMPLES,
                      seed: int = 0) -> tuple[float, float, float]:
    """(P2S mm of A's vertices to B's surface, Chamfer mm, normal consistency) of meshes A
    (prediction) and B (truth), vertices (N, 3) metres: the values of
    `metrics.point_to_surface_mean`, `metrics.chamfer` and `metrics.normal_consistency`
    (same samples and seeds) with each surface built and queried once."""
    sa, sb = M.Surface(vertices_a, faces_a), M.Surface(vertices_b, faces_b)
    p2s = float(sb.closest(vertices_a)[1].mean() * M.MM)
    pa, fa = sa.sample(samples, seed)
    pb, fb = sb.sample(samples, seed + 1)
    _, da, ga = sb.closest(pa)
    _, db, gb = sa.closest(pb)
    chamfer = float(0.5 * (da.mean() + db.mean()) * M.MM)
    na, nb = sa.face_normals(), sb.face_normals()
    ab = np.abs(np.einsum("ij,ij->i", na[fa], nb[ga])).mean()
    ba = np.abs(np.einsum("ij,ij->i", nb[fb], na[gb])).mean()
    return p2s, chamfer, float(0.5 * (ab + ba))


def mesh_scores(vertices: np.ndarray, faces: np.ndarray, truth: GroundTruth, frame: int,
                naked_truth: bool = False, samples: int = SURFACE_SAMPLES,
                rigid: bool = False, icp_points: int = ICP_POINTS
                ) -> tuple[float, float, float]:
    """(P2S mm, Chamfer mm, normal consistency) of a mesh, vertices (V, 3) metres in its
    own camera's frame and faces (F, 3), against the truth's source frame `frame`, aligned
    as `surface_scores` aligns an avatar (ICP on at most `icp_points` of the vertices)."""
    gv, gf = truth.mesh(frame, naked=naked_truth)
    al = (M.align_height_rigid if rigid else M.align_height_translation)(
        vertices, gv, gf, up=truth.up, max_points=icp_points)
    return surface_distances(al.apply(vertices), faces, gv, gf, samples)


def surface_scores(avatar: Avatar, truth: GroundTruth, frames: Sequence[int],
                   naked_truth: bool = False, samples: int = SURFACE_SAMPLES,
                   with_offsets: bool = True, rigid: bool = False,
                   icp_points: int = ICP_POINTS) -> dict:
    """Mean P2S (avatar vertices -> true surface), Chamfer (mm) and normal consistency over
    the avatar frames `frames`, each aligned to the truth by height + translation ICP
    (seed 000), or with rigid True by height + rotation-and-translation ICP (seed 001,
    `metrics.align_height_rigid`), the ICP on at most `icp_points` avatar vertices.

    The avatar's surface is what it shows in the frame (`avatar.posed(t)`: body + D + the
    frame's refinement, whichever exist; with_offsets False: the fitted naked body alone,
    as `Avatar.posed`). naked_truth: compare with the naked GT body
    instead of the clothed surface. Returns p2s_mm, chamfer_mm, normal_consistency and
    per-frame lists (mm, source frame indices); the means are None without frames.
    """
    p2s, cd, nc, src = [], [], [], []
    for t in frames:
        s = int(avatar.frame_indices[t])
        pv = avatar.camera.to_camera(avatar.posed(int(t), with_offsets=with_offsets))
        a, b, c = mesh_scores(pv, avatar.faces, truth, s, naked_truth, samples, rigid,
                              icp_points)
        p2s.append(a)
        cd.append(b)
        nc.append(c)
        src.append(s)
    def mean(x: list[float]) -> float | None:
        return float(np.mean(x)) if x else None

    return {"p2s_mm": mean(p2s), "chamfer_mm": mean(cd), "normal_consistency": mean(nc),
            "surface_frames": src, "p2s_mm_per_frame": [round(x, 3) for x in p2s],
            "chamfer_mm_per_frame": [round(x, 3) for x in cd]}


def joint_scores(avatar: Avatar, truth: GroundTruth,
                 bones: Sequence[str] = FIT_BONES) -> dict:
    """MPJPE (root-relative) and PA-MPJPE in mm of the avatar's bone heads against the
    true ones over all avatar frames, both in their camera frames.

    bones: anny bone names to compare (default the bones a body fit moves; the first must
    be the root, the MPJPE reference). The truth's joints are in anny's bone order, which
    is the avatar's `bone_labels` order.
    """
    if truth.joints.shape[1] != len(avatar.bone_labels):
        raise ValueError(f"ground truth has {truth.joints.shape[1]} joints, the avatar "
                         f"{len(avatar.bone_labels)} bones")
    sel = [avatar.bone_labels.index(b) for b in bones]
    pred = avatar.camera.to_camera(avatar.bone_poses[:, sel][..., :3, 3])
    gt = truth.camera.to_camera(truth.joints[avatar.frame_indices][:, sel])
    return {"mpjpe_mm": M.mpjpe(pred, gt, root=0), "pa_mpjpe_mm": M.pa_mpjpe(pred, gt),
            "joints": len(sel), "joint_frames": int(len(pred))}


def silhouette_scores(avatar: Avatar, truth: GroundTruth, frames: Sequence[int]) -> dict:
    """Mean IoU of the avatar's rendered silhouette (its camera, sampled-frame pixels)
    against the true masks (source pixels, resampled to the avatar camera's size) on the
    avatar frames `frames`; iou is None when there are none."""
    size = (avatar.camera.width, avatar.camera.height)
    ious = []
    for t in frames:
        rendered = rasterize(avatar.posed(int(t)), avatar.faces, avatar.camera).mask
        ious.append(M.silhouette_iou(rendered, truth.mask(int(avatar.frame_indices[t]), size)))
    return {"iou": float(np.mean(ious)) if ious else None,
            "iou_frames": [int(avatar.frame_indices[t]) for t in frames],
            "iou_per_frame": [round(x, 4) for x in ious]}


def texture_psnr(avatar: Avatar, images: Sequence[np.ndarray], truth: GroundTruth,
                 frames: Sequence[int]) -> float | None:
    """Mean PSNR (dB) of the textured avatar (unlit albedo, its camera) against the
    sampled video frames `images` ((H, W, 3) uint8 RGB) on the avatar frames `frames`,
    over pixels both the avatar and the true mask cover; None without a texture."""
    if avatar.texture is None or len(frames) == 0:
        return None
    corner_uv = np.asarray(avatar.uv)[np.asarray(avatar.face_uv)]
    size = (avatar.camera.width, avatar.camera.height)
    out = []
    for t in frames:
        frags = rasterize(avatar.posed(int(t)), avatar.faces, avatar.camera)
        color = shade_texture(frags, corner_uv, avatar.texture, v_up=True)
        both = frags.mask & truth.mask(int(avatar.frame_indices[t]), size)
        if both.any():
            out.append(M.psnr(color, images[int(avatar.sample_indices[t])], both))
    return float(np.mean(out)) if out else None
