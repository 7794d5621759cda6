"""Where FaceMesh's 478 landmarks lie on anny's surface, learnt from rendered heads.

The head fit (`worker.fitting.head`) needs, for each FaceMesh landmark, the point of anny's
mesh it marks. MediaPipe ships no canonical face model in its wheel, so the map is found
the way the bench renders people: textured anny subjects of the bench's cast (not the
part-close-ups case's own subject, which stays held out) are rendered head-on at 720 x 720
px, turned by up to +-30 degrees and tilted +-10, FaceMesh runs on each render
(`worker.perception.face`), and each landmark pixel is traced to the triangle and
barycentrics of the body surface under it. The hits are carried to anny's default rest
mesh (same topology for every phenotype), averaged per landmark and snapped to the closest
head triangle. Landmarks that no render put on skin (on the eyes, inside the mouth) take
the mean of their hits there, snapped to the nearest skin triangle.

Run ``python -m worker.bench.face_correspondence`` to rebuild
``worker/fitting/facemesh_anny.npz`` (about a minute here).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

from worker.bench import appearance as A
from worker.bench import generate as G
from worker.bench import motion as Mo
from worker.bench import subjects as S
from worker.perception.face import NUM_LANDMARKS, detect_faces
from worker.render.camera import look_at_camera
from worker.render.raster import rasterize

OUT = Path(__file__).resolve().parents[1] / "fitting" / "facemesh_anny.npz"
YAWS = (-30.0, -15.0, 0.0, 15.0, 30.0)
PITCHES = (-10.0, 0.0, 10.0)
SIDE = 720


def build(subject_indices: tuple[int, ...] = (1, 2, 3, 4), seed: int = 0) -> dict:
    """The landmark map: {"face": (478,) int64 anny triangle, "bary": (478, 3) float32,
    "hits": (478,) int64 renders that saw the landmark on skin (0: only on the eyes or
    inside the mouth), "spread_mm": (478,) RMS
    distance of the hits from their mean on the default rest mesh}."""
    m = S.body_model()
    faces = m.faces.cpu().numpy().astype(np.int64)
    with torch.no_grad():
        rest0 = m()["rest_vertices"][0].cpu().numpy().astype(np.float64)
    head_faces = S.face_parts()["head"] & ~S.face_parts()["inner"] & ~S.face_parts()["eyes"]
    sums = np.zeros((NUM_LANDMARKS, 3))
    sq = np.zeros(NUM_LANDMARKS)
    hits = np.zeros(NUM_LANDMARKS, np.int64)
    other = np.zeros((NUM_LANDMARKS, 3))
    other_hits = np.zeros(NUM_LANDMARKS, np.int64)
    pts_all: list[list[np.ndarray]] = [[] for _ in range(NUM_LANDMARKS)]
    cast = S.default_subjects(seed)
    for si in subject_indices:
        sub = cast[si % len(cast)]
        rig = G._rig_with_heads(sub)
        for yaw in YAWS:
            for pitch in PITCHES:
                pose = Mo.with_root(Mo.static_pose(rig, "a_pose"), yaw_deg=yaw)
                rig.set_rotation(pose, "head", Mo._rot("x", np.array([pitch])))
                person = G._person(sub, pose, seed)
                hz = person.frames[0].joints[rig.index["head"]]
                cam = look_at_camera([0.0, -0.7, hz[2] + 0.05], hz + [0, 0, 0.06], SIDE, SIDE,
                                     fov_y_deg=30.0)
                bg = A.background("wall", SIDE, SIDE, seed)
                img, _ = G._render([person], 0, cam, bg, A.Lighting(), seed)
                track = detect_faces([img])
                if not track.found[0]:
                    continue
                fr = person.frames[0]
                frags = rasterize(fr.clothed, person.tpl.faces, cam)
                xy = np.round(track.landmarks[0, :, :2]).astype(int)
                ok = (xy[:, 0] >= 0) & (xy[:, 0] < SIDE) & (xy[:, 1] >= 0) & (xy[:, 1] < SIDE)
                for k in np.flatnonzero(ok):
                    f = frags.face_id[xy[k, 1], xy[k, 0]]
                    if f < 0 or f >= len(faces):
                        continue  # background, a garment or hair
                    p = frags.bary[xy[k, 1], xy[k, 0]] @ rest0[faces[f]]
                    if not head_faces[f]:  # the eyes or the mouth's inside: a fallback
                        other[k] += p
                        other_hits[k] += 1
                        continue
                    pts_all[k].append(p)
                    sums[k] += p
                    hits[k] += 1
    from worker.bench.metrics import Surface

    mean = np.where(hits[:, None] > 0, sums / np.maximum(hits, 1)[:, None],
                    other / np.maximum(other_hits, 1)[:, None])
    for k in range(NUM_LANDMARKS):
        if hits[k]:
            sq[k] = np.sqrt(np.mean(np.sum((np.array(pts_all[k]) - mean[k]) ** 2, 1)))
    missing = (hits == 0) & (other_hits == 0)
    if missing.any():
        raise RuntimeError(f"{int(missing.sum())} landmarks never seen on the skin")
    hf = np.flatnonzero(head_faces)
    surf = Surface(rest0, faces[hf])
    q, _, fi = surf.closest(mean)
    tri = rest0[faces[hf[fi]]]
    bary = _barycentric(q, tri)
    return {"face": hf[fi].astype(np.int64), "bary": bary.astype(np.float32), "hits": hits,
            "spread_mm": (1000 * sq).astype(np.float32)}


def _barycentric(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(N, 3) barycentrics of points p (N, 3) on triangles tri (N, 3, 3)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, p - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    out = np.stack([1 - v - w, v, w], 1)
    return np.clip(out, 0, 1) / np.clip(out, 0, 1).sum(1, keepdims=True)


def main() -> int:
    data = build()
    np.savez_compressed(OUT, **data)
    print(f"{OUT}: 478 landmarks, hits per landmark min {data['hits'].min()} median "
          f"{int(np.median(data['hits']))}, spread mm median {np.median(data['spread_mm']):.2f} "
          f"p90 {np.percentile(data['spread_mm'], 90):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
