"""Several people in a calibrated capture: everyone each view sees (iterative masking,
`worker.perception.people.frame_people`) on a few probe frames, matched across views by
epipolar consistency, as EasyMocap's multi-view association does, and the crop track of
the person to reconstruct in every view.

Two detections in two views are the same person when their joints, triangulated from the
pair, reproject onto both within `PAIR_RADIUS` of the image side (median over the joints
both see confidently): that is the pair's epipolar disagreement. Pairs are joined most
consistent first into people, a person holding at most one detection per view; a person
seen in one view only is not counted (nothing says where it is). The person to
reconstruct is the most central one: the nearest to the point the cameras look at
(`worker.multiview.calibration.common_point`).

Shapes: C views, P probe frames, J = 33 MediaPipe landmarks; pixels of the prepared
(undistorted, padded) frames; metres.
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass

import numpy as np

from doppel.media import Frames
from worker.multiview import triangulation
from worker.multiview.calibration import common_point
from worker.perception.people import Detection, frame_people
from worker.perception.pose import VISIBLE
from worker.render.camera import Camera

PROBES = 4  # frames per view looked at for everybody

SEARCH = 4  # people looked for per view and frame

PAIR_RADIUS = 0.02  # a pair's median reprojection, share of the longer image side

MIN_SHARED = 6  # confident joints two detections must share to be compared

CROP_MARGIN = 1.5  # the crop's side over the person's projected extent (as the tracker's)


@dataclass(frozen=True)
class CapturePeople:
    """Everyone the probe frames show.

    probes: (P,) sample indices of the probe frames.
    counts: (P,) people seen by two or more views per probe frame.
    people: per probe frame, each person's 3D landmarks (33, 3) metres (NaN: unseen), the
        followed person (the most central one, `_follow`) first.
    views: per probe frame and person, the views (C,) bool that see them.
    """

    probes: np.ndarray
    counts: np.ndarray
    people: list[list[np.ndarray]]
    views: list[list[np.ndarray]]

    @property
    def count(self) -> int:
        """People in the capture: the most any probe frame shows."""
        return int(self.counts.max()) if len(self.counts) else 0


def _xyw(d: Detection) -> tuple[np.ndarray, np.ndarray]:
    return d.landmarks[:, :2].astype(np.float64), (d.landmarks[:, 3] > VISIBLE).astype(float)


def pair_error(cams: list[Camera], a: Detection, b: Detection) -> float:
    """Median px reprojection of two views' detections' shared confident joints, triangulated
    from the pair (inf when they share fewer than `MIN_SHARED`)."""
    (xa, wa), (xb, wb) = _xyw(a), _xyw(b)
    both = (wa > 0) & (wb > 0)
    if both.sum() < MIN_SHARED:
        return np.inf
    P = triangulation.projections(cams)
    X = triangulation.dlt(P, np.stack([xa, xb], 1)[both], np.ones((int(both.sum()), 2)))
    r = triangulation.residuals(cams, X[None], np.stack([xa[both], xb[both]])[:, None])
    z = np.stack([c.project(X)[1] for c in cams])
    if (z <= 0).any():
        return np.inf
    return float(np.median(r))


def associate(cams: list[Camera], dets: list[list[Detection]], radius_px: float
              ) -> list[dict[int, int]]:
    """The people of one frame: dets[c] are view c's detections; returns one {view:
    detection index} per person seen by two or more views."""
    pairs = []
    for a, b in itertools.combinations(range(len(cams)), 2):
        for i, da in enumerate(dets[a]):
            for j, db in enumerate(dets[b]):
                e = pair_error([cams[a], cams[b]], da, db)
                if e < radius_px:
                    pairs.append((e, (a, i), (b, j)))
    owner: dict[tuple[int, int], int] = {}
    groups: list[dict[int, int]] = []
    for _, u, v in sorted(pairs):
        gu, gv = owner.get(u), owner.get(v)
        if gu is None and gv is None:
            owner[u] = owner[v] = len(groups)
            groups.append({u[0]: u[1], v[0]: v[1]})
        elif gu is not None and gv is None and v[0] not in groups[gu]:
            groups[gu][v[0]] = v[1]
            owner[v] = gu
        elif gv is not None and gu is None and u[0] not in groups[gv]:
            groups[gv][u[0]] = u[1]
            owner[u] = gv
        elif gu is not None and gv is not None and gu != gv and \
                not set(groups[gu]) & set(groups[gv]):
            groups[gu] |= groups[gv]
            for k in groups[gv].items():
                owner[k] = gu
            groups[gv] = {}
    return [g for g in groups if len(g) >= 2]


def triangulate_person(cams: list[Camera], dets: list[list[Detection]], group: dict[int, int]
                       ) -> np.ndarray:
    """A person's 33 landmarks in 3D (33, 3) metres from its views' detections."""
    views = sorted(group)
    xy = np.stack([_xyw(dets[c][group[c]])[0] for c in views], 1)  # (33, V, 2)
    w = np.stack([_xyw(dets[c][group[c]])[1] for c in views], 1)
    return triangulation.dlt(triangulation.projections([cams[c] for c in views]), xy, w)


def find_people(frames: list[Frames], cams: list[Camera], min_visible: float,
                probes: int = PROBES) -> CapturePeople:
    """Everyone on `probes` evenly spread sample frames of every view (frames[c]: view c's
    prepared frames; cams[c]: its camera)."""
    os.environ.setdefault("GLOG_minloglevel", "2")
    import mediapipe as mp

    n = len(frames[0].images)
    idx = np.unique(np.linspace(0, n - 1, min(probes, n)).round().astype(int))
    radius = PAIR_RADIUS * max(cams[0].width, cams[0].height)
    centre = common_point(cams)
    counts, people, seen, hips_all = [], [], [], []
    with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1,
                                enable_segmentation=True) as pose:
        per_view = [[frame_people(pose, f.images[i], SEARCH, min_visible) for i in idx]
                    for f in frames]
    for p in range(len(idx)):
        dets = [per_view[c][p] for c in range(len(cams))]
        groups = associate(cams, dets, radius)
        pts = [triangulate_person(cams, dets, g) for g in groups]
        hips = [np.nanmean(x[[23, 24]], 0) for x in pts]
        counts.append(len(groups))
        people.append(pts)
        seen.append([np.isin(np.arange(len(cams)), sorted(g)) for g in groups])
        hips_all.append(hips)
    first = _follow(hips_all, centre)
    people = [[p[k] for k in _first(len(p), f)] for p, f in zip(people, first, strict=True)]
    seen = [[v[k] for k in _first(len(v), f)] for v, f in zip(seen, first, strict=True)]
    return CapturePeople(idx, np.array(counts, int), people, seen)


def _first(n: int, k: int | None) -> list[int]:
    """Indices 0..n-1 with k first."""
    return list(range(n)) if k is None else [k] + [i for i in range(n) if i != k]


def _follow(hips: list[list[np.ndarray]], centre: np.ndarray) -> list[int | None]:
    """Per probe frame, the index of the followed person: the one nearest the centre
    (horizontally) over all probe frames, then from probe to probe the nearest to where
    they were (people walk; the most central one at one moment need not be at another)."""
    def dist(h, ref, axes=slice(0, 2)):
        return np.linalg.norm((h - ref)[axes]) if np.isfinite(h).all() else np.inf

    best = [(dist(h, centre), p, k) for p, hs in enumerate(hips) for k, h in enumerate(hs)]
    out: list[int | None] = [None] * len(hips)
    if not best or min(best)[0] == np.inf:
        return out
    _, p0, k0 = min(best)
    out[p0] = k0
    for order in (range(p0 + 1, len(hips)), range(p0 - 1, -1, -1)):
        ref = hips[p0][k0]
        for p in order:
            if not hips[p]:
                continue
            k = int(np.argmin([dist(h, ref, slice(0, 3)) for h in hips[p]]))
            out[p] = k
            ref = hips[p][k] if np.isfinite(hips[p][k]).all() else ref
    return out


def crop_track(found: CapturePeople, cam: Camera, n: int) -> np.ndarray | None:
    """For one view, the (n, 3) x0, y0, side of a square crop following the most central
    person (`worker.perception.pose.detect`'s track), interpolated between the probe
    frames where that person was found; None when no probe frame found anybody."""
    keys, boxes = [], []
    for i, pts in zip(found.probes, found.people, strict=True):
        if not pts:
            continue
        X = pts[0][np.isfinite(pts[0]).all(-1)]
        uv, z = cam.project(X)
        uv = uv[z > 0]
        if len(uv) < 2:
            continue
        lo, hi = uv.min(0), uv.max(0)
        side = float(max(hi - lo)) * CROP_MARGIN
        boxes.append([*((lo + hi) / 2 - side / 2), side])
        keys.append(i)
    if not keys:
        return None
    t = np.arange(n)
    b = np.array(boxes)
    return np.stack([np.interp(t, keys, b[:, k]) for k in range(3)], 1)


def redetect(images: list[np.ndarray], cams: list[Camera], X: list[np.ndarray],
             min_visible: float, radius_px: float, min_share: float
             ) -> list[Detection | None]:
    """For frames whose tracked detection was of somebody else: everyone in each image
    (H, W, 3) (iterative masking), and the one whose confident landmarks land within
    `radius_px` of the person's triangulated keypoints X (23, 3) metres projected by that
    view's camera, for at least `min_share` of them (the best such; None when nobody
    does). anny keypoints are compared with their MediaPipe counterparts."""
    os.environ.setdefault("GLOG_minloglevel", "2")
    import mediapipe as mp

    from worker.body import keypoints

    out: list[Detection | None] = []
    with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1,
                                enable_segmentation=True) as pose:
        for img, cam, x in zip(images, cams, X, strict=True):
            target = cam.project(x)[0]  # (23, 2)
            best, best_share = None, min_share
            for d in frame_people(pose, img, SEARCH, min_visible):
                xy, conf = keypoints.targets(d.landmarks[None])
                ok = (conf[0] > 0.5 * keypoints.WEIGHTS) & np.isfinite(target).all(-1)
                if ok.sum() < 4:
                    continue
                share = float((np.linalg.norm(xy[0] - target, axis=-1)[ok] < radius_px).mean())
                if share >= best_share:
                    best, best_share = d, share
            out.append(best)
    return out
