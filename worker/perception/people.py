"""Several people in one video (seed 003's first step): every person per frame, one track
per person over time.

MediaPipe's legacy Pose finds one person per image. So each frame is looked at again and
again (`frame_people`): the person found is painted grey (their dilated mask) and Pose
looks once more, until nobody new is found; a pose found mostly on the painted region is
the painted silhouette's "ghost", not a person (as in `worker.perception.pose.other_people`).
Pixels two people's masks both claim go to the nearer skeleton. Once people are tracked,
each is looked for on a crop around where their track predicts them (`crop_frame`: the
largest first, everyone found before painted out, so two overlapping crops do not both
take the same person), and only the rest of the frame is searched for newcomers. The
detections are linked into tracks (`Linker`): a crop's detection stays with its track
when the track's motion gate admits it; the others by Hungarian assignment on the hip
position predicted from each track's velocity, in body heights, with the motion gate of
`worker.perception.tracking` and a size gate; a track lost for a while may resume.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from doppel.media import Frames
from worker.perception.pose import (
    BONES,
    CROP_SIDE,
    GHOST_SHARE,
    MIN_MASK_SUPPORT,
    VISIBLE,
    Perception,
    _pose,
    crop_pose,
    mask_support,
)
from worker.perception.tracking import TRACK_FIRST_SPEED, TRACK_GATE, TRACK_SPEED

PAINT_GREY = 127  # the value a found person is painted with
PAINT_DILATE = 0.02  # dilation of the painted mask, share of the longer image side
MAX_GAP_S = 1.5  # a track unmatched for longer than this ends
SIZE_RATIO = (0.6, 1.6)  # a detection's size over its track's, to be the same person
MIN_TRACK_SHARE = 0.25  # tracks found in fewer of the frames are glimpses, not people
BONE_WIDTH = 0.03  # bones drawn this thick (share of the body size) to split masks
FOREGROUND = 0.5  # selfie-segmentation confidence of a person pixel
CROP_SCALE = 1.6  # a track's crop side over its body size
CROP_MAX_GAP_S = 0.25  # a track last seen longer ago is looked for in the whole frame


@dataclass(frozen=True)
class Detection:
    """One person in one frame: landmarks (33, 4) px + visibility, world (33, 3) metres,
    mask (H, W) bool (own pixels only, after `split_masks`)."""

    landmarks: np.ndarray
    world: np.ndarray
    mask: np.ndarray

    @property
    def hip(self) -> np.ndarray:
        """(2,) px, the hips' midpoint."""
        return (self.landmarks[23, :2] + self.landmarks[24, :2]) / 2

    @property
    def size(self) -> float:
        """The skeleton's larger extent (px) over its visible landmarks."""
        p = self.landmarks
        vis = p[p[:, 3] > VISIBLE, :2]
        if len(vis) < 2:
            vis = p[:, :2]
        return float(max(np.ptp(vis[:, 0]), np.ptp(vis[:, 1]), 1.0))


@dataclass
class People:
    """Everyone tracked in a video.

    persons: one `Perception` per kept person, most prominent (largest summed mask area)
        first; masks hold that person's own pixels.
    detections: (N,) int, people found per sampled frame.
    tracks: tracks the linking made (people, glimpses and those left out).
    left_out: tracks of people (long enough) beyond ``max_people``, not kept.
    glimpses: tracks shorter than `MIN_TRACK_SHARE` of the frames, dropped.
    foreground: (N, H, W) uint8, 1 where any person is (MediaPipe's selfie segmentation,
        which sees a person Pose missed, e.g. one half hidden), or None.
    """

    persons: list[Perception]
    detections: np.ndarray
    tracks: int
    left_out: int
    glimpses: int
    foreground: np.ndarray | None = None


def _paint_kernel(h: int, w: int) -> np.ndarray:
    k = int(round(PAINT_DILATE * max(h, w))) * 2 + 1
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))


def _accept(got, painted: np.ndarray, min_visible: float) -> Detection | None:
    """A Pose result (landmarks, mask, world) as a detection of somebody not painted out
    yet, or None: too few landmarks seen, most of them on the painted region (the painted
    silhouette's ghost), or too little mask under the skeleton."""
    if got is None:
        return None
    h, w = painted.shape
    pts, mask, wl = got
    seen = pts[:, 3] > VISIBLE
    if seen.mean() < min_visible:
        return None
    xs = np.clip(pts[seen, 0].astype(int), 0, w - 1)
    ys = np.clip(pts[seen, 1].astype(int), 0, h - 1)
    if painted[ys, xs].mean() > GHOST_SHARE:
        return None
    mask = np.array(mask) & ~painted
    if mask_support(mask, pts) < MIN_MASK_SUPPORT:
        return None
    return Detection(pts, wl, mask)


def frame_people(pose, img: np.ndarray, max_people: int, min_visible: float,
                 painted: np.ndarray | None = None) -> list[Detection]:
    """Up to `max_people` people in one RGB image (H, W, 3) uint8, by iterative masking.
    pose: a MediaPipe Pose in static-image mode with segmentation on; painted: (H, W) bool
    pixels of people already found (painted out first), or None."""
    h, w = img.shape[:2]
    work = img.copy()
    painted = np.zeros((h, w), bool) if painted is None else painted.copy()
    work[painted] = PAINT_GREY
    kernel = _paint_kernel(h, w)
    found: list[Detection] = []
    for _ in range(max_people):
        d = _accept(_pose(pose, work), painted, min_visible)
        if d is None:
            break
        found.append(d)
        grow = cv2.dilate(d.mask.astype(np.uint8), kernel) > 0
        painted |= grow
        work[grow] = PAINT_GREY
    return split_masks(found)


def skeleton_image(landmarks: np.ndarray, shape: tuple[int, int], width: int) -> np.ndarray:
    """(H, W) uint8, 1 on the visible bones of one skeleton drawn `width` px thick."""
    out = np.zeros(shape, np.uint8)
    for a, b in BONES:
        if landmarks[a, 3] > VISIBLE and landmarks[b, 3] > VISIBLE:
            cv2.line(out, tuple(int(v) for v in landmarks[a, :2]),
                     tuple(int(v) for v in landmarks[b, :2]), 1, max(1, width))
    return out


def split_masks(dets: list[Detection]) -> list[Detection]:
    """The detections with every pixel that several masks claim given to the one whose
    skeleton is nearest (MediaPipe's mask of the first person often spills onto whoever
    stands close)."""
    if len(dets) < 2:
        return dets
    shape = dets[0].mask.shape
    claims = np.stack([d.mask for d in dets])
    shared = claims.sum(0) > 1
    if not shared.any():
        return dets
    dist = np.stack([cv2.distanceTransform(
        1 - skeleton_image(d.landmarks, shape, round(BONE_WIDTH * d.size)), cv2.DIST_L2, 3)
        for d in dets])
    dist[~claims] = np.inf
    owner = dist.argmin(0)
    return [Detection(d.landmarks, d.world, d.mask & (~shared | (owner == k)))
            for k, d in enumerate(dets)]


class Linker:
    """Links per-frame detections into tracks, one frame at a time (`step`). tracks: per
    track {frame: index of its detection in that frame}."""

    def __init__(self) -> None:
        self.tracks: list[dict[int, int]] = []
        self.state: list[list[tuple[float, np.ndarray, float]]] = []  # (t, hip, size)

    def live(self, t: float) -> list[int]:
        """Tracks seen within `MAX_GAP_S` before time t (s)."""
        return [k for k, s in enumerate(self.state) if t - s[-1][0] <= MAX_GAP_S]

    def predict(self, k: int, t: float) -> tuple[np.ndarray, float, float]:
        """Track k at time t: (predicted hip (2,) px, gate in body heights, body size px),
        from its last two detections at constant velocity (`TRACK_SPEED` beyond it; the
        last one and `TRACK_FIRST_SPEED` while only one is known)."""
        hist = self.state[k]
        t1, c1, s1 = hist[-1]
        guess, speed = c1, TRACK_FIRST_SPEED
        if len(hist) > 1 and t1 > hist[-2][0]:
            t0, c0, _ = hist[-2]
            guess, speed = c1 + (c1 - c0) * (t - t1) / (t1 - t0), TRACK_SPEED
        return guess, TRACK_GATE + speed * (t - t1), s1

    def fits(self, k: int, t: float, d: Detection) -> float:
        """The cost of detection d for track k at time t: its distance from the track's
        prediction in body heights plus the log size ratio; inf beyond the motion gate
        or `SIZE_RATIO`."""
        guess, gate, s1 = self.predict(k, t)
        dist = float(np.linalg.norm(d.hip - guess)) / s1
        ratio = d.size / s1
        if dist <= gate and SIZE_RATIO[0] <= ratio <= SIZE_RATIO[1]:
            return dist + abs(np.log(ratio))
        return np.inf

    def add(self, k: int | None, i: int, t: float, b: int, d: Detection) -> int:
        """Detection b of frame i (time t) to track k (a new track when None); returns k."""
        if k is None:
            self.tracks.append({})
            self.state.append([])
            k = len(self.tracks) - 1
        self.tracks[k][i] = b
        self.state[k].append((t, d.hip, d.size))
        return k

    def step(self, i: int, t: float, frame: list[Detection],
             given: dict[int, int] | None = None) -> None:
        """Frame i's detections (time t s) to tracks: those in `given` ({detection: track})
        as given, the rest by Hungarian assignment (`fits`) among the live tracks not given
        one; an unmatched detection starts a track."""
        given = given or {}
        for b, k in given.items():
            self.add(k, i, t, b, frame[b])
        live = [k for k in self.live(t) if k not in given.values()]
        rest = [b for b in range(len(frame)) if b not in given]
        cost = np.array([[self.fits(k, t, frame[b]) for b in rest] for k in live])
        matched: set[int] = set()
        if live and rest:
            rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e6))
            for a, c in zip(rows, cols, strict=True):
                if np.isfinite(cost[a, c]):
                    self.add(live[a], i, t, rest[c], frame[rest[c]])
                    matched.add(rest[c])
        for b in rest:
            if b not in matched:
                self.add(None, i, t, b, frame[b])


def link_tracks(dets: list[list[Detection]], times_s: np.ndarray) -> list[dict[int, int]]:
    """Link per-frame detections into tracks: a list of tracks, each {frame: index of its
    detection in that frame}. Per frame, Hungarian assignment of detections to live tracks
    on the distance from each track's constant-velocity prediction, in the track's body
    heights; a pair beyond the motion gate (`TRACK_GATE` + speed x time, as
    `worker.perception.tracking.identity_segments`) or `SIZE_RATIO` is never matched; an
    unmatched detection starts a track; a track unseen for `MAX_GAP_S` ends (`Linker`).
    times_s: (N,) seconds of the frames."""
    link = Linker()
    for i, frame in enumerate(dets):
        link.step(i, float(times_s[i]), frame)
    return link.tracks


def crop_frame(pose, img: np.ndarray, link: Linker, t: float, search: int,
               min_visible: float) -> tuple[list[Detection], dict[int, int]]:
    """One frame by per-person crop tracking: each track seen in the last
    `CROP_MAX_GAP_S` (the largest first; a prediction over a longer gap is too loose to
    aim a crop) looks for its person with Pose on a square crop around its predicted
    position (`CROP_SCALE` x its size, seen at `CROP_SIDE` px), with everyone found before
    it in this frame painted grey; a detection its own track's motion gate admits, and
    that no other live track explains better, is that track's. Then the rest of the frame, everyone
    found painted out, is searched by iterative masking for people not tracked (entering,
    or lost). Returns the detections
    (masks split, `split_masks`) and {detection: track} for the crop ones."""
    h, w = img.shape[:2]
    kernel = _paint_kernel(h, w)
    painted = np.zeros((h, w), bool)
    work = img.copy()
    found: list[Detection] = []
    given: dict[int, int] = {}
    live = sorted(link.live(t), key=lambda k: -link.state[k][-1][2])
    recent = [k for k in live if t - link.state[k][-1][0] <= CROP_MAX_GAP_S]
    for k in recent[:search]:
        guess, _, size = link.predict(k, t)
        side = CROP_SCALE * size
        got = crop_pose(pose, work, guess[0] - side / 2, guess[1] - side / 2, side,
                        CROP_SIDE, w, h)
        d = _accept(got, painted, min_visible)
        if d is None:
            continue
        cost = link.fits(k, t, d)
        # somebody else's track explains it better: the crop held the wrong person
        if not np.isfinite(cost) or any(link.fits(j, t, d) < cost for j in live if j != k):
            continue
        given[len(found)] = k
        found.append(d)
        grow = cv2.dilate(d.mask.astype(np.uint8), kernel) > 0
        painted |= grow
        work[grow] = PAINT_GREY
    if len(found) < search:
        found += frame_people(pose, img, search - len(found), min_visible, painted)
    return split_masks(found), given


def to_perception(track: dict[int, int], dets: list[list[Detection]], shape: tuple[int, int]
                  ) -> Perception:
    """One track as a `Perception` over all N frames (NaN / empty where not found)."""
    n = len(dets)
    h, w = shape
    lm = np.full((n, 33, 4), np.nan, np.float32)
    world = np.full((n, 33, 3), np.nan, np.float32)
    masks = np.zeros((n, h, w), np.uint8)
    found = np.zeros(n, bool)
    for i, b in track.items():
        d = dets[i][b]
        lm[i], world[i], masks[i], found[i] = d.landmarks, d.world, d.mask, True
    return Perception(lm, world, masks, found)


def track_people(dets: list[list[Detection]], times_s: np.ndarray, max_people: int,
                 shape: tuple[int, int], tracks: list[dict[int, int]] | None = None
                 ) -> People:
    """Tracks from per-frame detections (`link_tracks`, unless `tracks` are given); the
    `max_people` most prominent of those seen in at least `MIN_TRACK_SHARE` of the frames
    are kept. shape: (H, W)."""
    n = len(dets)
    tracks = link_tracks(dets, times_s) if tracks is None else tracks
    long = [tr for tr in tracks if len(tr) >= max(2, MIN_TRACK_SHARE * n)]
    area = [sum(int(dets[i][b].mask.sum()) for i, b in tr.items()) for tr in long]
    order = np.argsort(area)[::-1]
    kept = [long[k] for k in order[:max_people]]
    kept.sort(key=lambda tr: -sum(int(dets[i][b].mask.sum()) for i, b in tr.items()))
    return People(persons=[to_perception(tr, dets, shape) for tr in kept],
                  detections=np.array([len(f) for f in dets]),
                  tracks=len(tracks), left_out=max(0, len(long) - max_people),
                  glimpses=len(tracks) - len(long))


def detect_people(frames: Frames, max_people: int, min_visible: float,
                  progress: Callable[[float], None] | None = None,
                  search: int | None = None) -> People:
    """Everyone in the video, tracked: per sampled frame `crop_frame` (each track on its
    own crop, then iterative masking of the rest for newcomers; looking for up to `search`
    people, default max_people + 1 so that those left out can be counted) with the
    `Linker`, then `track_people`. min_visible: share of landmarks that must be seen."""
    os.environ.setdefault("GLOG_minloglevel", "2")
    import mediapipe as mp

    search = search or max_people + 1
    dets = []
    h, w = frames.images[0].shape[:2]
    fg = np.zeros((len(frames.images), h, w), np.uint8)
    link = Linker()
    with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1,
                                enable_segmentation=True) as pose, \
            mp.solutions.selfie_segmentation.SelfieSegmentation(model_selection=1) as seg:
        for i, img in enumerate(frames.images):
            t = float(frames.times_s[i])
            found, given = crop_frame(pose, img, link, t, search, min_visible)
            link.step(i, t, found, given)
            dets.append(found)
            fg[i] = np.asarray(seg.process(img).segmentation_mask) > FOREGROUND
            if progress:
                progress((i + 1) / len(frames.images))
    people = track_people(dets, frames.times_s, max_people, (h, w), link.tracks)
    people.foreground = fg
    return people


def appearance_switches(frames: Frames, people: People, bins: int = 8) -> int:
    """Identity switches the colours suggest, where no ground truth says: per frame with
    two or more people, each person's colour histogram (its mask's pixels, `bins` per RGB
    channel) is matched to the people's median histograms (Hungarian, L1). Each run of
    frames where that match disagrees with the tracks counts as one switch."""
    P = len(people.persons)
    if P < 2:
        return 0
    n = len(frames.images)
    hist = np.full((P, n, bins**3), np.nan)
    for k, per in enumerate(people.persons):
        for i in np.flatnonzero(per.found):
            px = frames.images[i][per.masks[i] > 0]
            if len(px) < 50:
                continue
            q = (px.astype(int) * bins // 256) @ np.array([bins * bins, bins, 1])
            hist[k, i] = np.bincount(q, minlength=bins**3) / len(px)
    ref = np.nanmedian(hist, axis=1)  # (P, bins^3)
    agree = []
    for i in range(n):
        here = [k for k in range(P) if not np.isnan(hist[k, i, 0])]
        if len(here) < 2:
            continue
        cost = np.abs(hist[here, i][:, None] - ref[here][None]).sum(-1)
        rows, cols = linear_sum_assignment(cost)
        agree.append(bool(np.all(rows == cols)))
    return sum(1 for j, a in enumerate(agree) if not a and (j == 0 or agree[j - 1]))
