"""Perception: MediaPipe Pose landmarks, world landmarks and the person mask per frame.

Leaves ``ctx.data["perception"]`` (`Perception`), writes ``keypoints.json`` and
``preview.png``, and stores the masks as the intermediate ``work/masks.npz``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from api_schemas.errors import DoppelError, ErrorCode
from doppel.media import Frames
from worker.context import JobContext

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


def detect(frames: Frames, min_visible: float, progress=None) -> Perception:
    """MediaPipe Pose (video mode, segmentation on) over the frames, following the most
    prominent person.

    The tracker follows whoever it locked onto first, and on a wide frame that can be a
    small bystander. So a few probe frames are first looked at on their own; the largest
    person there sets a track (position and size, interpolated over time), and the
    tracker then runs on a square crop around that track. Where no probe finds anyone,
    it runs on the whole frames."""
    os.environ.setdefault("GLOG_minloglevel", "2")
    import mediapipe as mp

    n = len(frames.images)
    h, w = frames.images[0].shape[:2]
    boxes = prominent_track(frames, min_visible)
    lm = np.full((n, 33, 4), np.nan, np.float32)
    world = np.full((n, 33, 3), np.nan, np.float32)
    masks = np.zeros((n, h, w), np.uint8)
    found = np.zeros(n, bool)
    with mp.solutions.pose.Pose(
        static_image_mode=False, model_complexity=1, enable_segmentation=True,
        min_detection_confidence=0.5, min_tracking_confidence=0.5,
    ) as pose:
        for i, img in enumerate(frames.images):
            if boxes is not None:
                x0, y0, side = boxes[i]
                got = _pose(pose, _crop(img, x0, y0, side, CROP_SIDE))
                if got is not None:
                    pts, mask, wl = got
                    s = side / CROP_SIDE
                    pts[:, 0] = pts[:, 0] * s + x0
                    pts[:, 1] = pts[:, 1] * s + y0
                    pts[:, 2] *= s
                    got = pts, _uncrop(mask, x0, y0, side, w, h), wl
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
    biggest = max(size for _, _, size in hits)
    keep = [(i, c, size) for i, c, size in hits if size >= 0.5 * biggest]
    t = np.arange(n)
    idx = np.array([i for i, _, _ in keep])
    cx = np.interp(t, idx, [c[0] for _, c, _ in keep])
    cy = np.interp(t, idx, [c[1] for _, c, _ in keep])
    side = np.clip(np.interp(t, idx, [size for _, _, size in keep]) * 1.5, 64, 2 * max(w, h))
    return np.stack([cx - side / 2, cy - side / 2, side], 1)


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


# How far the tracked person may plausibly move from where their last two detections
# predict: a margin for pose changes plus a speed, both in body heights.
TRACK_GATE = 0.35  # body heights
TRACK_SPEED = 1.0  # body heights a second beyond constant velocity
TRACK_FIRST_SPEED = 4.0  # body heights a second, before a velocity is known (a sprint)


def identity_segments(landmarks: np.ndarray, found: np.ndarray, times_s: np.ndarray
                      ) -> np.ndarray:
    """Split the found frames into runs of one person each: (N,) int64 segment id per frame
    (-1 where not found). Crop tracking and MediaPipe's own tracker can hand over to
    somebody else after the person leaves or is lost; a detection far from where the
    previous two predict (constant velocity, `TRACK_GATE` + `TRACK_SPEED` x time, in body
    heights; `TRACK_FIRST_SPEED` while only one is known) or of a very different size
    starts a new segment.

    landmarks: (N, 33, 4) pixels; found: (N,) bool; times_s: (N,) seconds."""
    seg = np.full(len(found), -1, np.int64)
    prev: list[tuple[float, np.ndarray, float]] = []  # (time, hip centre, body height)
    sid = -1
    for i in np.flatnonzero(found):
        pts = landmarks[i]
        vis = pts[pts[:, 3] > VISIBLE, :2]
        if len(vis) < 2:
            vis = pts[:, :2]
        c = (pts[23, :2] + pts[24, :2]) / 2
        size = float(max(np.ptp(vis[:, 1]), np.ptp(vis[:, 0]), 1.0))
        t = float(times_s[i])
        same = False
        if prev:
            t1, c1, s1 = prev[-1]
            guess, speed = c1, TRACK_FIRST_SPEED
            if len(prev) > 1 and t1 > prev[-2][0]:
                t0, c0, _ = prev[-2]
                guess, speed = c1 + (c1 - c0) * (t - t1) / (t1 - t0), TRACK_SPEED
            gate = (TRACK_GATE + speed * (t - t1)) * s1
            same = np.linalg.norm(c - guess) <= gate and 0.6 <= size / s1 <= 1.6
        if not same:
            sid += 1
            prev = []
        prev.append((t, c, size))
        seg[i] = sid
    return seg


def keep_one_person(per: Perception, times_s: np.ndarray) -> int:
    """Keep only the most prominent identity segment (largest summed mask area) in `per`,
    in place; returns how many found frames showed somebody else and were dropped."""
    seg = identity_segments(per.landmarks, per.found, times_s)
    if seg.max() <= 0:
        return 0
    area = np.array([per.masks[seg == k].sum() for k in range(seg.max() + 1)], np.float64)
    other = per.found & (seg != int(area.argmax()))
    per.found[other] = False
    per.landmarks[other] = np.nan
    per.world[other] = np.nan
    per.masks[other] = 0
    return int(other.sum())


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


GHOST_SHARE = 0.5  # share of a second pose's landmarks on the painted-out first person


def other_people(frames: Frames, per: Perception, probes: int = 3) -> int:
    """How many of `probes` frames show a second person: the tracked person is painted
    grey (dilated mask) and a fresh single-image Pose looks again; a second detection
    counts when most of its landmarks are visible, most of them lie off the painted region
    (MediaPipe finds a "person" in the grey silhouette itself) and it is at least a third
    the size of the first."""
    import mediapipe as mp

    idx = np.flatnonzero(per.found)
    if len(idx) == 0:
        return 0
    pick = idx[np.linspace(0, len(idx) - 1, min(probes, len(idx))).round().astype(int)]
    hits = 0
    with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1) as pose:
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
            if _bbox_area(second) >= _bbox_area(first) / 3:
                hits += 1
    return hits


def _bbox_area(pts: np.ndarray) -> float:
    if len(pts) < 2:
        return 0.0
    span = pts.max(0) - pts.min(0)
    return float(span[0] * span[1])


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


def draw(img: np.ndarray, landmarks: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """The frame with the mask tinted and the skeleton drawn; (H, W, 3) uint8 RGB."""
    out = img.copy()
    if mask is not None and mask.any():
        tint = np.array([40, 160, 255], np.float32)
        m = mask.astype(bool)
        out[m] = (0.6 * out[m] + 0.4 * tint).astype(np.uint8)
    if not np.isnan(landmarks).all():
        r = max(2, round(max(img.shape[:2]) / 200))
        for a, b in BONES:
            if landmarks[a, 3] > VISIBLE and landmarks[b, 3] > VISIBLE:
                pa = tuple(int(v) for v in landmarks[a, :2])
                pb = tuple(int(v) for v in landmarks[b, :2])
                cv2.line(out, pa, pb, (255, 255, 255), r, cv2.LINE_AA)
        for x, y, _, v in landmarks:
            if v > VISIBLE:
                cv2.circle(out, (int(x), int(y)), r + 1, (255, 60, 60), -1, cv2.LINE_AA)
    return out


def contact_sheet(frames: Frames, per: Perception, count: int = 4, side: int = 384
                  ) -> np.ndarray:
    """Up to `count` evenly spaced frames with their detections, side by side; RGB."""
    idx = np.flatnonzero(per.found)
    if len(idx) == 0:
        idx = np.arange(len(frames.images))
    pick = idx[np.linspace(0, len(idx) - 1, min(count, len(idx))).round().astype(int)]
    tiles = []
    for i in pick:
        tile = draw(frames.images[i], per.landmarks[i], per.masks[i])
        s = side / tile.shape[0]
        tiles.append(cv2.resize(tile, (round(tile.shape[1] * s), side),
                                interpolation=cv2.INTER_AREA))
    return np.concatenate(tiles, axis=1)


def run(ctx: JobContext) -> None:
    frames: Frames = ctx.data["frames"]
    per = detect(frames, ctx.settings.min_visible_landmarks, ctx.progress)
    switched = keep_one_person(per, frames.times_s)
    n, hits = len(per.found), int(per.found.sum())
    ctx.metrics["perception"] = {
        "frames": n,
        "frames_with_person": hits,
        "frames_lost": n - hits,
        "detection_rate": per.detection_rate,
        "mean_visible_landmarks": float(np.nanmean((per.landmarks[..., 3] > VISIBLE).sum(-1)))
        if hits else 0.0,
        "mean_mask_area": float(per.masks[per.found].mean()) if hits else 0.0,
        "frames_of_another_person": switched,
    }
    if per.detection_rate < ctx.settings.min_detection_rate:
        raise DoppelError(
            ErrorCode.no_person if hits == 0 else ErrorCode.person_not_in_view,
            f"no person found in {n - hits} of {n} frames" if hits == 0 else
            f"a person was found in only {hits} of {n} frames",
            "check lighting and framing: the whole body should be in view",
        )
    full = fully_in_view(per.landmarks[per.found], frames.size)
    ctx.metrics["perception"]["frames_fully_in_view"] = int(full.sum())
    if full.sum() == 0:
        raise DoppelError(
            ErrorCode.person_not_in_view,
            f"the person is never fully in view (head, hands and feet) in any of {hits} frames",
            "step back or zoom out so the whole body, head to feet, is in the picture",
        )
    if full.mean() < 0.5:
        ctx.warn(f"the whole body is in view in only {int(full.sum())} of {hits} frames")
    if switched:
        ctx.warn(f"the tracker followed somebody else in {switched} frames; those frames "
                 "are dropped")
    if hits < n:
        ctx.warn(f"the person was lost in {n - hits} of {n} frames; those frames are dropped")
    crowd = other_people(frames, per)
    ctx.metrics["perception"]["probes_with_another_person"] = crowd
    if crowd >= 2:
        ctx.warn("several people are in view; the most prominent tracked person is "
                 "reconstructed")
    ctx.data["perception"] = per
    ctx.publish_json("keypoints.json", keypoints_doc(frames, per))
    preview = ctx.workdir / "preview.png"
    cv2.imwrite(str(preview), cv2.cvtColor(contact_sheet(frames, per), cv2.COLOR_RGB2BGR))
    ctx.publish(preview.name, preview, "image/png")
    masks_path = ctx.workdir / "masks.npz"
    np.savez_compressed(masks_path, masks=per.masks, found=per.found)
    ctx.save_work(masks_path.name, masks_path, "application/octet-stream")


def keypoints_doc(frames: Frames, per: Perception) -> dict:
    """The ``keypoints.json`` document: per frame, pixel landmarks of the sampled frames
    (see ``image_size`` and ``scale`` to map back to the source) and world landmarks."""
    out = []
    for i, t in enumerate(frames.times_s):
        f = {"index": int(frames.indices[i]), "time_s": round(float(t), 4),
             "found": bool(per.found[i])}
        if per.found[i]:
            f["landmarks"] = np.round(per.landmarks[i], 2).tolist()
            f["world_landmarks"] = np.round(per.world[i], 4).tolist()
        out.append(f)
    return {
        "format": "mediapipe-pose-33",
        "landmark_names": list(LANDMARK_NAMES),
        "landmark_fields": ["x_px", "y_px", "z", "visibility"],
        "world_fields": ["x_m", "y_m", "z_m"],
        "image_size": list(frames.size),
        "source_size": list(frames.source_size),
        "scale": frames.scale,
        "fps": frames.fps,
        "frames": out,
    }


def load_masks(path: Path) -> tuple[np.ndarray, np.ndarray]:
    d = np.load(path)
    return d["masks"], d["found"]
