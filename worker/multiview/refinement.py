"""Re-aiming the fit views' cameras from the capture's own detections.

A calibration made on another day, or a camera bumped after it, leaves every joint of a
view off by about the same few pixels (the real Pose2Sim capture: 10-20 px at 1088x1920,
the face points as much as the hips). A small pan or tilt of a camera moves every
projected point by the same amount, which is a shift of its principal point (du = fx
dtheta). `estimate_shifts` finds those shifts alone: with the 3D joints triangulated from
all fit views, each view's shift is the median of its detections minus the projections,
a few rounds. `bundle_adjust` moves each camera's pose, principal point and focal length
together, near the file's values. `refine` (what the triangulation stage runs) keeps the
bundle adjustment's moves only when they lower the views' leave-one-out disagreement by
`MIN_GAIN` on frames they were not estimated on, and never beyond `MAX_SHIFT` of the
image side (a calibration that far off is wrong, not bumped).

On the real Pose2Sim capture no calibration of the four cameras makes MediaPipe's
detections meet: adjusted on the very frames it is judged on, with loose priors, the
leave-one-out disagreement only goes from 15-21 px to 11-15 px (`worker.bench.multiview_loo
--calibration`); the rest is the detections.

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
    """The fit views' camera moves (C, 9) (`adjusted`; zeros when not worth it) from a
    bundle adjustment of their detections (`bundle_adjust`), and what they bought. The
    moves are estimated on the even frames and judged on the odd ones (all frames when
    there are fewer than 4): kept only when the views' leave-one-out disagreement there
    drops by `MIN_GAIN` and no principal point moves beyond `MAX_SHIFT` of the side; then,
    with `final`, estimated again on all frames (without, the even frames' moves are
    returned: to report, not to apply)."""
    T = xy.shape[1]
    judge = np.arange(1, T, 2) if T >= 4 else np.arange(T)
    train = np.arange(0, T, 2) if T >= 4 else np.arange(T)
    side = max(cams[0].width, cams[0].height)
    info: dict = {"applied": False, "method": "bundle adjustment (pose, principal point, "
                  "focal length near the file's)"}
    if len(cams) < 3:
        info["reason"] = "needs 3 or more fit views (with 2, any move of one is explained)"
        return np.zeros((len(cams), 9)), info
    p, _ = bundle_adjust(cams, xy[:, train], conf[:, train], thresh_px)
    before = loo_disagreement(cams, xy[:, judge], conf[:, judge], thresh_px)
    after = loo_disagreement(moved(cams, p), xy[:, judge], conf[:, judge], thresh_px)
    b, a = float(np.nanmean(before)), float(np.nanmean(after))
    info |= {"disagreement_px_before": round(b, 2), "disagreement_px_after": round(a, 2)}
    if np.abs(p[:, 6:8]).max() > MAX_SHIFT * side:
        info["reason"] = f"a principal point move beyond {100 * MAX_SHIFT:.0f} % of the side"
        return np.zeros_like(p), info
    if not a < (1 - MIN_GAIN) * b:
        info["reason"] = f"gains less than {100 * MIN_GAIN:.0f} % on the held-back frames"
        return np.zeros_like(p), info
    info["applied"] = True
    return (bundle_adjust(cams, xy, conf, thresh_px)[0] if final else p), info


def camera_move(p: np.ndarray) -> dict:
    """A camera move (9,) (`adjusted`) in plain units, for ``metrics.json``."""
    return {"rotation_deg": round(float(np.degrees(np.linalg.norm(p[:3]))), 3),
            "centre_mm": [round(float(v) * 1000, 1) for v in p[3:6]],
            "principal_point_px": [round(float(v), 2) for v in p[6:8]],
            "focal_change_percent": round(float(np.expm1(p[8]) * 100), 3)}


def moved(cams: list[Camera], p: np.ndarray) -> list[Camera]:
    """Every camera moved by its row of p (C, 9) (`adjusted`)."""
    return [adjusted(c, q) for c, q in zip(cams, p, strict=True)]


# bundle adjustment: each fit view's pose and intrinsics moved jointly, near the file's
BA_PRIOR_DEG = 1.0  # rotation change (degrees) a camera's prior allows per unit
BA_PRIOR_M = 0.03  # camera centre move (metres) per unit
BA_PRIOR_PP = 0.015  # principal point move, share of the longer image side, per unit
BA_PRIOR_F = 0.02  # relative focal length change per unit
BA_ROBUST = 0.01  # reprojection scale of the robust (soft L1) loss, share of the side


def adjusted(cam: Camera, p: np.ndarray) -> Camera:
    """The camera moved by p (9,): rotation vector (3, radians, applied in the camera
    frame), centre move (3, metres, world), principal point move (2, px), log focal (1)."""
    import cv2

    dR = cv2.Rodrigues(np.asarray(p[:3], np.float64).reshape(3, 1))[0]
    R = dR @ cam.R
    centre = cam.center + p[3:6]
    K = cam.K.copy()
    K[:2, 2] += p[6:8]
    K[0, 0] *= np.exp(p[8])
    K[1, 1] *= np.exp(p[8])
    return Camera(K, R, -R @ centre, cam.width, cam.height)


def bundle_adjust(cams: list[Camera], xy: np.ndarray, conf: np.ndarray, thresh_px: float
                  ) -> tuple[np.ndarray, dict]:
    """Every view's camera moves (C, 9) (`adjusted`) that make its detections xy
    (C, T, J, 2) px, conf (C, T, J), meet in 3D: a small bundle adjustment of the cameras,
    the points triangulated (DLT) from the moved cameras at each evaluation, over the
    RANSAC inliers of the calibrated cameras, with a soft-L1 loss and a Gaussian prior
    keeping each camera near the file's values (`BA_PRIOR_*`). The first view's pose stays
    (the world's gauge); its intrinsics may move."""
    from scipy.optimize import least_squares

    C = len(cams)
    side = max(cams[0].width, cams[0].height)
    _, inl = triangulation.ransac(cams, xy, conf, thresh_px)
    w = np.where(inl & _confident(conf), conf, 0.0)  # (C, T, J)
    keep = (w > 0).sum(0) >= 2  # points seen by two or more inlier views
    w = np.where(keep[None], w, 0.0)
    xyt, wt = np.moveaxis(xy, 0, 2)[keep], np.moveaxis(w, 0, 2)[keep]  # (N, C, 2), (N, C)
    sw = np.sqrt(wt) / (BA_ROBUST * side)
    scale = np.array([np.radians(BA_PRIOR_DEG)] * 3 + [BA_PRIOR_M] * 3
                     + [BA_PRIOR_PP * side] * 2 + [BA_PRIOR_F])
    free = np.ones((C, 9), bool)
    free[0, :6] = False

    def unpack(z: np.ndarray) -> np.ndarray:
        p = np.zeros((C, 9))
        p[free] = z * np.broadcast_to(scale, (C, 9))[free]
        return p

    def resid(z: np.ndarray) -> np.ndarray:
        cs = [adjusted(c, q) for c, q in zip(cams, unpack(z), strict=True)]
        X = triangulation.dlt(triangulation.projections(cs), xyt, wt)  # (N, 3)
        r = np.stack([c.project(X)[0] for c in cs], 1) - xyt  # (N, C, 2)
        r = np.nan_to_num(r * sw[..., None], nan=0.0).ravel()
        return np.concatenate([r, z])

    z0 = np.zeros(int(free.sum()))
    if len(xyt) < 20:
        return np.zeros((C, 9)), {"points": int(len(xyt)), "reason": "too few points"}
    sol = least_squares(resid, z0, loss="soft_l1", f_scale=1.0, max_nfev=200)
    p = unpack(sol.x)
    return p, {"points": int(len(xyt)), "cost_before": round(float(
        np.sum(_soft_l1(resid(z0)[:-len(z0)]))), 2), "cost_after": round(float(
            np.sum(_soft_l1(resid(sol.x)[:-len(z0)]))), 2), "evaluations": int(sol.nfev)}


def _soft_l1(r: np.ndarray) -> np.ndarray:
    return 2 * (np.sqrt(1 + r**2) - 1)
