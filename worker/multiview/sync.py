"""Estimating the frame offsets between views that were meant to be synchronised.

A view that runs k frames late sees the person where the others saw them k frames
earlier, so its detections do not meet the others' in 3D. For every non-reference view
the integer shift that makes its detections agree best with the reference view's is
found first on the pair alone (the median reprojection error of their two-view DLT: the
epipolar disagreement, blind to the other views' offsets); from there, each view's shift
is searched against the triangulation of all the other views (the median leave-one-out
reprojection error), one view at a time, a few rounds over all views (coordinate
descent: the views' errors interact).

Shapes: C views, N consecutive source frames, J joints. Pixels are undistorted (pinhole
`Camera`). An offset o for view c means: view c's frame n + o shows the moment of the
reference view's frame n.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from worker.multiview import triangulation
from worker.render.camera import Camera

MIN_CONF = 0.5  # detections with at least this confidence count
MIN_OVERLAP = 8  # frames the shifted views must still share
ROUNDS = 3  # coordinate-descent rounds over the views


def shifted(xy: np.ndarray, ok: np.ndarray, offsets: Sequence[int]
            ) -> tuple[np.ndarray, np.ndarray]:
    """The frames every view has once shifted: xy (C, N', J, 2), ok (C, N', J)."""
    C, N = ok.shape[:2]
    lo, hi = max(0, -min(offsets)), min(N, N - max(offsets))
    xs = np.stack([xy[c, lo + offsets[c]:hi + offsets[c]] for c in range(C)])
    oks = np.stack([ok[c, lo + offsets[c]:hi + offsets[c]] for c in range(C)])
    return xs, oks


def disagreement(cams: Sequence[Camera], xy: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Per view (C,), the median px distance of its confident detections (ok: (C, N, J)
    bool) to the DLT of the other views' (NaN for a view with none)."""
    res = triangulation.loo_residuals(cams, xy, ok.astype(np.float64))
    good = ok & np.isfinite(res)
    return np.array([np.median(res[c][good[c]]) if good[c].any() else np.nan
                     for c in range(len(cams))])


def pair_disagreement(cams: Sequence[Camera], xy: np.ndarray, ok: np.ndarray) -> float:
    """Median px reprojection error of two views' (xy: (2, N, J, 2), ok: (2, N, J)) joint
    DLT over the joints both see; inf when they share none."""
    both = ok.all(0)
    if not both.any():
        return np.inf
    P = triangulation.projections(cams)
    w = np.repeat(both[..., None], 2, -1).astype(np.float64)  # (N, J, 2)
    X = triangulation.dlt(P, np.moveaxis(xy, 0, 2), w)
    r = triangulation.residuals(cams, X, xy)
    return float(np.median(r[:, both]))


def estimate_offsets(cams: Sequence[Camera], xy: np.ndarray, conf: np.ndarray,
                     max_shift: int, reference: int = 0) -> tuple[np.ndarray, dict]:
    """Integer frame offsets (C,) (the reference view's is 0) and what they bought.

    xy: (C, N, J, 2) px over N consecutive frames; conf: (C, N, J) 0..1 (0: not seen);
    max_shift: the largest |offset| tried, frames (fewer when N is short). Returns the
    offsets and a dict with the mean per-view disagreement (px) before and after."""
    C, N = conf.shape[:2]
    ok = conf >= MIN_CONF
    max_shift = int(min(max_shift, max(0, N - MIN_OVERLAP)))

    def cost(offs: Sequence[int]) -> float:
        d = disagreement(cams, *shifted(xy, ok, offs))
        return float(np.nanmean(d)) if np.isfinite(d).any() else np.inf

    offsets = [0] * C
    before = cost(offsets)
    for c in range(C):  # each view against the reference alone
        if c == reference:
            continue
        pair = [reference, c]
        costs = []
        for s in range(-max_shift, max_shift + 1):
            trial = [0] * C
            trial[c] = s
            xs, oks = shifted(xy, ok, trial)
            costs.append(pair_disagreement([cams[i] for i in pair], xs[pair], oks[pair]))
        offsets[c] = int(np.argmin(costs)) - max_shift
    best = cost(offsets)
    if best > before:
        offsets, best = [0] * C, before
    for _ in range(ROUNDS):
        changed = False
        for c in range(C):
            if c == reference:
                continue
            for s in range(-max_shift, max_shift + 1):
                trial = list(offsets)
                trial[c] = s
                v = cost(trial)
                if v < best - 1e-9:
                    best, offsets, changed = v, trial, True
        if not changed:
            break
    return np.array(offsets), {"disagreement_px_before": before, "disagreement_px_after": best}
