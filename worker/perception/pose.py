"""MediaPipe Pose per frame, following the most prominent person: landmarks, world
landmarks and the person mask (`Perception`), and the checks on a detection (its mask must
hold its skeleton; the whole body must be in view; is a second person in view?)."""

from __future__ import annotations

import os
from dataclasses import dataclass

import cv2
import numpy as np

from doppel.media import Frames

# MediaPipe Pose's 33 landmarks, in its order.
LANDMARK_NAMES = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
    "right_eye_outer", "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_pinky",
    "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb", "left_hip",
    "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_heel",
    "right_heel", "left_foot_index", "right_foot_index",
)

# Bones drawn in previews (MediaPipe's POSE_CONNECTIONS without the face).
BONES = (
    (11, 12), (11, 13), (13, 15), (12, 14), (14, 16), (11, 23), (12, 24), (23, 24),
    (23, 25), (25, 27), (24, 26), (26, 28), (27, 29), (29, 31), (27, 31), (28, 30),
    (30, 32), (28, 32), (15, 17), (15, 19), (16, 18), (16, 20), (0, 11), (0, 12),
)

VISIBLE = 0.5  # a landmark counts as seen above this visibility


@dataclass
class Perception:
    """Per-frame detections of one person.

    landmarks: (N, 33, 4) float32: x, y in pixels of the sampled frames, z (MediaPipe's
        relative depth, pixel-scaled), visibility in 0..1; NaN where no person was found.
    world: (N, 33, 3) float32 metres, hip-centred, MediaPipe's axes (y down); NaN if lost.
    masks: (N, H, W) uint8, 1 where the person is (0 where lost).
    found: (N,) bool, frames where the person was found.
    """

    landmarks: np.ndarray
    world: np.ndarray
    masks: np.ndarray
    found: np.ndarray

    @property
    def detection_rate(self) -> float:
        return float(self.found.mean()) if len(self.found) else 0.0

PROBES = 12  # frames looked at on their own to find the most prominent person

CROP_SIDE = 384  # pixels of the square crop the tracker sees


def detect(frames: Frames, min_visible: float, progress=None,
           track: np.ndarray | None = None, smooth: bool = True) -> Perception:
    """MediaPipe Pose (video mode, segmentation on) over the frames, following the most
    prominent person (or the given `track`: (N, 3) x0, y0, side of a square crop per
    frame, px, e.g. a multi-view capture's chosen person).

    smooth: MediaPipe's temporal filters of the landmarks and the mask. They take the
    frames for 30 fps video, so on frames sampled further apart they lag fast motion (the
    real Pose2Sim capture, 6 frames 0.28 s apart: the views' leave-one-out disagreement
    16.2 px smoothed, 13.7 unsmoothed).

    The tracker follows whoever it locked onto first, and on a wide frame that can be a
    small bystander. So a few probe frames are first looked at on their own; the largest
    person there sets a track (position and size, interpolated over time), and the
    tracker then runs on a square crop around that track. Where no probe finds anyone,
    it runs on the whole frames."""
    os.environ.setdefault("GLOG_minloglevel", "2")
    import mediapipe as mp

    n = len(frames.images)
    h, w = frames.images[0].shape[:2]
    boxes = prominent_track(frames, min_visible) if track is None else track
    lm = np.full((n, 33, 4), np.nan, np.float32)
    world = np.full((n, 33, 3), np.nan, np.float32)
    masks = np.zeros((n, h, w), np.uint8)
    found = np.zeros(n, bool)
    with mp.solutions.pose.Pose(
        static_image_mode=False, model_complexity=1, enable_segmentation=True,
        smooth_landmarks=smooth, smooth_segmentation=smooth,
        min_detection_confidence=0.5, min_tracking_confidence=0.5,
    ) as pose:
        for i, img in enumerate(frames.images):
            if boxes is not None:
                x0, y0, side = boxes[i]
                got = crop_pose(pose, img, x0, y0, side, CROP_SIDE, w, h)
            else:
                got = _pose(pose, img)
            if got is not None:
                pts, mask, wl = got
                if (pts[:, 3] > VISIBLE).mean() >= min_visible and \
                        mask_support(mask, pts) >= MIN_MASK_SUPPORT:
                    lm[i], world[i], masks[i], found[i] = pts, wl, mask, True
            if progress:
                progress((i + 1) / n)
    return Perception(lm, world, masks, found)


def prominent_track(frames: Frames, min_visible: float) -> np.ndarray | None:
    """Per frame (N, 3) x0, y0, side of a square crop following the most prominent person
    of the probe frames, or None when no probe finds a person."""
    import mediapipe as mp

    n = len(frames.images)
    h, w = frames.images[0].shape[:2]
    probes = np.unique(np.linspace(0, n - 1, min(PROBES, n)).round().astype(int))
    hits = []
    with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1,
                                enable_segmentation=True) as pose:
        for i in probes:
            got = _pose(pose, frames.images[i])
            if got is None:
                continue
            pts, mask, _ = got
            vis = pts[pts[:, 3] > VISIBLE, :2]
            if (pts[:, 3] > VISIBLE).mean() < min_visible or \
                    mask_support(mask, pts) < MIN_MASK_SUPPORT:
                continue
            lo, hi = vis.min(0), vis.max(0)
            hits.append((i, (lo + hi) / 2, float(max(hi - lo))))
    if not hits:
        return None
    keep = _one_identity(hits, frames.times_s)
    t = frames.times_s
    idx = np.array([i for i, _, _ in keep])
    centre = np.array([c for _, c, _ in keep])
    cx, cy = (_carried_on(t, idx, centre[:, k]) for k in (0, 1))
    side = np.clip(np.interp(t, t[idx], [size for _, _, size in keep]) * 1.5, 64,
                   2 * max(w, h))
    return np.stack([cx - side / 2, cy - side / 2, side], 1)


def _one_identity(hits: list[tuple[int, np.ndarray, float]], times_s: np.ndarray
                  ) -> list[tuple[int, np.ndarray, float]]:
    """The probe hits (frame, box centre (2,) px, size px) of one person: the largest, and
    outward from it in time each hit its run's motion explains
    (`worker.perception.tracking.within_gate`); a bystander the probes find while the
    person is out of view or beside them is left out."""
    from worker.perception.tracking import within_gate

    first = max(range(len(hits)), key=lambda k: hits[k][2])
    keep = [hits[first]]
    for order in (range(first + 1, len(hits)), range(first - 1, -1, -1)):
        run = [(float(times_s[hits[first][0]]), hits[first][1], hits[first][2])]
        for k in order:
            i, c, size = hits[k]
            if within_gate(run, float(times_s[i]), c, size):
                run.append((float(times_s[i]), c, size))
                keep.append(hits[k])
    return sorted(keep, key=lambda h: h[0])


def _carried_on(t: np.ndarray, idx: np.ndarray, v: np.ndarray) -> np.ndarray:
    """v (K,) known at frames idx (K,, ascending) over all frames' times t (N,) s:
    interpolated between, carried on at the end pair's rate for up to
    `worker.perception.tracking.EXTRAPOLATE_S` beyond either end, then held."""
    from worker.perception.tracking import EXTRAPOLATE_S

    out = np.interp(t, t[idx], v)
    if len(idx) < 2:
        return out
    for (a, b), end in (((0, 1), 0), ((-2, -1), -1)):
        rate = (v[b] - v[a]) / max(t[idx[b]] - t[idx[a]], 1e-6)
        dt = np.clip(t - t[idx[end]], -EXTRAPOLATE_S, EXTRAPOLATE_S)
        beyond = dt < 0 if end == 0 else dt > 0
        out[beyond] += rate * dt[beyond]
    return out


def detect_static(img: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Single-image Pose on one RGB image, ungated (no visibility or mask check): landmarks
    (33, 4) px, mask (H, W) bool, world landmarks (33, 3) m; None when nobody is found.
    Tells a photo with nobody from one with a person too little of whom is in view."""
    import mediapipe as mp

    with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1,
                                enable_segmentation=True) as pose:
        return _pose(pose, img)


def _pose(pose, img: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """One detection: landmarks (33, 4) px, mask (H, W) bool, world landmarks (33, 3)."""
    res = pose.process(img)
    if res.pose_landmarks is None:
        return None
    h, w = img.shape[:2]
    pts = np.array([(p.x * w, p.y * h, p.z * w, p.visibility)
                    for p in res.pose_landmarks.landmark], np.float32)
    wl = np.array([(p.x, p.y, p.z) for p in res.pose_world_landmarks.landmark], np.float32)
    return pts, np.asarray(res.segmentation_mask) > 0.5, wl


def crop_pose(pose, img: np.ndarray, x0: float, y0: float, side: float, out: int, w: int,
              h: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """`_pose` on the square crop [x0, x0 + side) x [y0, y0 + side) of img seen at out x
    out, its landmarks and mask put back in the (h, w) frame."""
    got = _pose(pose, _crop(img, x0, y0, side, out))
    if got is None:
        return None
    pts, mask, wl = got
    s = side / out
    pts[:, 0] = pts[:, 0] * s + x0
    pts[:, 1] = pts[:, 1] * s + y0
    pts[:, 2] *= s
    return pts, _uncrop(mask, x0, y0, side, w, h), wl


def _crop(img: np.ndarray, x0: float, y0: float, side: float, out: int) -> np.ndarray:
    """The square [x0, x0 + side) x [y0, y0 + side) of img (black outside), out x out."""
    s = out / side
    M = np.array([[s, 0, -x0 * s], [0, s, -y0 * s]], np.float32)
    return cv2.warpAffine(img, M, (out, out), flags=cv2.INTER_AREA,
                          borderMode=cv2.BORDER_CONSTANT)


def _uncrop(mask: np.ndarray, x0: float, y0: float, side: float, w: int, h: int
            ) -> np.ndarray:
    """A crop's mask back in the frame, (h, w) bool."""
    s = mask.shape[0] / side
    M = np.array([[s, 0, -x0 * s], [0, s, -y0 * s]], np.float32)
    return cv2.warpAffine(mask.astype(np.uint8), M, (w, h),
                          flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP) > 0

MIN_MASK_SUPPORT = 0.5  # share of the skeleton's bone points the person mask must hold

SUPPORT_SAMPLES = 5  # points per bone

SUPPORT_TOLERANCE = 0.02  # slack around the mask, as a share of the skeleton's longer side


def mask_support(mask: np.ndarray, pts: np.ndarray) -> float:
    """Share of points along the visible bones (`BONES`, both ends seen) that lie on the
    person mask, within a small tolerance: a skeleton with no body under it is not a
    person. Unlike the mask's share of the skeleton's box, this does not fall when the
    limbs are spread."""
    seen = pts[:, 3] > VISIBLE
    bones = [(a, b) for a, b in BONES if seen[a] and seen[b]]
    if not bones:
        return 0.0
    t = np.linspace(0.0, 1.0, SUPPORT_SAMPLES)[:, None]
    q = np.concatenate([pts[a, :2] + t * (pts[b, :2] - pts[a, :2]) for a, b in bones])
    h, w = mask.shape
    side = float(max(np.ptp(q[:, 0]), np.ptp(q[:, 1]), 1.0))
    r = max(1, round(SUPPORT_TOLERANCE * side))
    x0, y0 = np.clip(q.min(0).astype(int) - r, 0, [w - 1, h - 1])
    x1, y1 = np.clip(q.max(0).astype(int) + r + 1, 1, [w, h])
    box = cv2.dilate((mask[y0:y1, x0:x1] > 0).astype(np.uint8),
                     cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    qi = np.round(q).astype(int) - [x0, y0]
    inside = (qi[:, 0] >= 0) & (qi[:, 1] >= 0) & (qi[:, 0] < box.shape[1]) & \
        (qi[:, 1] < box.shape[0])
    hit = np.zeros(len(q), bool)
    hit[inside] = box[qi[inside, 1], qi[inside, 0]] > 0
    return float(hit.mean())

# Landmarks that must be in view for "the whole body": nose, wrists, ankles.
EXTREMITIES = (0, 15, 16, 27, 28)


def fully_in_view(landmarks: np.ndarray, size: tuple[int, int], margin: float = 0.0
                  ) -> np.ndarray:
    """(N,) bool: frames whose head, wrists and ankles all lie inside the image (MediaPipe
    extrapolates joints beyond the frame, so their coordinates show a cut-off body), with
    the head and at least one ankle seen (a hand behind the body is not out of view)."""
    w, h = size
    p = landmarks[:, EXTREMITIES]
    inside = (p[..., 0] >= -margin) & (p[..., 0] < w + margin) & (p[..., 1] >= -margin) & (
        p[..., 1] < h + margin)
    seen = (p[:, 0, 3] > VISIBLE) & (np.maximum(p[:, 3, 3], p[:, 4, 3]) > VISIBLE)
    return np.all(inside, axis=1) & seen

GHOST_SHARE = 0.5  # share of a second pose's landmarks (or of its person mask) on the
# painted-out first person: above it, the second "person" is the first one's ghost


def other_people(frames: Frames, per: Perception, probes: int = 3) -> int:
    """How many of `probes` frames show a second person: the tracked person is painted
    grey (dilated mask) and a fresh single-image Pose looks again; a second detection
    counts when most of its landmarks are visible, most of them and most of its own person
    mask lie off the painted region (MediaPipe finds a "person" in the grey silhouette
    itself, its landmarks at times just past the painted edge, as on a photo of somebody
    upside down in a tree) and it is at least a third the size of the first."""
    import mediapipe as mp

    idx = np.flatnonzero(per.found)
    if len(idx) == 0:
        return 0
    pick = idx[np.linspace(0, len(idx) - 1, min(probes, len(idx))).round().astype(int)]
    hits = 0
    with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1,
                                enable_segmentation=True) as pose:
        for i in pick:
            img = frames.images[i].copy()
            m = cv2.dilate(per.masks[i], np.ones((25, 25), np.uint8)) > 0
            img[m] = 127
            res = pose.process(img)
            if res.pose_landmarks is None:
                continue
            h, w = img.shape[:2]
            pts = np.array([(p.x * w, p.y * h, p.visibility)
                            for p in res.pose_landmarks.landmark])
            if (pts[:, 2] > VISIBLE).mean() < 0.6:
                continue
            first = per.landmarks[i][per.landmarks[i][:, 3] > VISIBLE, :2]
            second = pts[pts[:, 2] > VISIBLE, :2]
            # a pose found on the painted-out silhouette itself is its ghost, not a person
            xs = np.clip(second[:, 0].astype(int), 0, w - 1)
            ys = np.clip(second[:, 1].astype(int), 0, h - 1)
            if m[ys, xs].mean() > GHOST_SHARE:
                continue
            if res.segmentation_mask is not None:
                seg = res.segmentation_mask > 0.5
                if (seg & m).sum() > GHOST_SHARE * max(int(seg.sum()), 1):
                    continue
            if _bbox_area(second) >= _bbox_area(first) / 3:
                hits += 1
    return hits


def _bbox_area(pts: np.ndarray) -> float:
    if len(pts) < 2:
        return 0.0
    span = pts.max(0) - pts.min(0)
    return float(span[0] * span[1])
