"""Re-aiming the fit views' cameras from the capture's own detections.

A calibration made on another day, or a camera bumped after it, leaves every joint of a
view off by about the same few pixels (the real Pose2Sim capture: 10-20 px at 1088x1920,
the face points as much as the hips). A small pan or tilt of a camera moves every
projected point by the same amount, which is a shift of its principal point (du = fx
dtheta). So, with the 3D joints triangulated from all fit views, each view's shift is the
median of its detections minus the projections; the joints are triangulated again with
the shifted cameras, a few rounds. The first fit view stays as calibrated (the shifts are
relative to it). The shifts are kept only when they lower the views' leave-one-out
disagreement by `MIN_GAIN` on frames they were not estimated on, and never beyond
`MAX_SHIFT` of the image side (a calibration that far off is wrong, not bumped).

Shapes: C views, T frames, J joints; pixels of the undistorted frames.
"""

from __future__ import annotations

import numpy as np

from worker.body import keypoints
from worker.multiview import triangulation
from worker.render.camera import Camera

ROUNDS = 12  # alternations of triangulating and shifting

MAX_SHIFT = 0.03  # share of the longer image side beyond which no shift is applied

MIN_GAIN = 0.1  # relative drop of the held-back frames' disagreement a shift must bring


def shifted(cam: Camera, d: np.ndarray) -> Camera:
    """The camera with its principal point moved by d (2,) px."""
    K = cam.K.copy()
    K[:2, 2] += d
    return Camera(K, cam.R, cam.t, cam.width, cam.height)


def _confident(conf: np.ndarray) -> np.ndarray:
    return conf > 0.5 * keypoints.WEIGHTS


def loo_disagreement(cams: list[Camera], xy: np.ndarray, conf: np.ndarray,
                     thresh_px: float) -> np.ndarray:
    """Per view (C,), the median px distance of its confident detections to the RANSAC
    triangulation of the other views (NaN when fewer than two others)."""
    ok = _confident(conf)
    out = np.full(len(cams), np.nan)
    for c in range(len(cams)):
        o = [i for i in range(len(cams)) if i != c]
        if len(o) < 2:
            continue
        X, _ = triangulation.ransac([cams[i] for i in o], xy[o], conf[o], thresh_px)
        r = np.linalg.norm(cams[c].project(X)[0] - xy[c], axis=-1)
        m = ok[c] & np.isfinite(r)
        if m.any():
            out[c] = float(np.median(r[m]))
    return out


def estimate_shifts(cams: list[Camera], xy: np.ndarray, conf: np.ndarray, thresh_px: float
                    ) -> np.ndarray:
    """Principal-point shifts (C, 2) px, the first view's zero, from detections xy
    (C, T, J, 2) px with confidences (C, T, J)."""
    C = len(cams)
    d = np.zeros((C, 2))
    ok = _confident(conf)
    for _ in range(ROUNDS):
        cs = [shifted(c, s) for c, s in zip(cams, d, strict=True)]
        X, _ = triangulation.ransac(cs, xy, conf, thresh_px)
        r = triangulation.reproject(cs, X) - xy  # (C, T, J, 2)
        good = ok & np.isfinite(r).all(-1)
        step = np.array([np.median(-r[c][good[c]], 0) if good[c].sum() >= 10 else np.zeros(2)
                         for c in range(C)])
        step[0] = 0.0
        d += step
        if np.abs(step).max() < 0.05:
            break
    return d


def refine(cams: list[Camera], xy: np.ndarray, conf: np.ndarray, thresh_px: float,
           final: bool = True) -> tuple[np.ndarray, dict]:
    """The fit views' principal-point shifts (C, 2) px (zeros when not worth it) and what
    they bought. The shifts are estimated on the even frames and judged on the odd ones
    (all frames when there are fewer than 4), then, with `final`, estimated again on all
    frames (without, the even frames' shifts are returned: to report, not to apply)."""
    T = xy.shape[1]
    judge = np.arange(1, T, 2) if T >= 4 else np.arange(T)
    train = np.arange(0, T, 2) if T >= 4 else np.arange(T)
    side = max(cams[0].width, cams[0].height)
    info: dict = {"applied": False}
    if len(cams) < 3:
        info["reason"] = "needs 3 or more fit views (with 2, any shift of one is explained)"
        return np.zeros((len(cams), 2)), info
    d = estimate_shifts(cams, xy[:, train], conf[:, train], thresh_px)
    before = loo_disagreement(cams, xy[:, judge], conf[:, judge], thresh_px)
    after = loo_disagreement([shifted(c, s) for c, s in zip(cams, d, strict=True)],
                             xy[:, judge], conf[:, judge], thresh_px)
    b, a = float(np.nanmean(before)), float(np.nanmean(after))
    info |= {"disagreement_px_before": round(b, 2), "disagreement_px_after": round(a, 2)}
    if np.abs(d).max() > MAX_SHIFT * side:
        info["reason"] = f"a shift beyond {100 * MAX_SHIFT:.0f} % of the image side"
        return np.zeros_like(d), info
    if not a < (1 - MIN_GAIN) * b:
        info["reason"] = f"gains less than {100 * MIN_GAIN:.0f} % on the held-back frames"
        return np.zeros_like(d), info
    info["applied"] = True
    return (estimate_shifts(cams, xy, conf, thresh_px) if final else d), info
