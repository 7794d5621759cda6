"""Instance masks that respect occlusion (seed 003's progressive instance segmentation,
with the fitted bodies as the prompt): every fitted body is rendered into each frame with
its depth, and each pixel of the people seen in the frame goes to the nearest body there.

A pixel of the observed foreground (the union of the people's MediaPipe masks, and the
selfie segmentation's person pixels where the body in front is somebody Pose missed in
that frame, e.g. half hidden, whose fit is interpolated there) that a rendered body
covers belongs to the body in front; one that no body covers (loose clothes, hair) goes to
the nearest rendered person within `REACH` of the image side, else keeps its MediaPipe
owner. ``hidden`` marks where a person's body is behind somebody else:
the silhouette terms treat those pixels as unknown rather than as background.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from worker.body.avatar import Avatar
from worker.render.raster import rasterize

REACH = 0.03  # share of the longer image side a foreground pixel may be from a body
MIN_OVERLAP = 0.02  # share of the smaller body's pixels two bodies must share to be ordered
DECISIVE = 0.3  # the masks say who is in front when one holds this much more of the overlap
OWN = 0.05  # share of the longer image side: a found person keeps their mask's pixels this
# close outside their own rendered body, where another found person's body is drawn
SPILL = 0.01  # share of the longer image side: a found person's mask pixels farther than
# this from their rendered body may go to a person Pose missed (MediaPipe's mask spills)


@dataclass(frozen=True)
class InFront:
    """One frame's depth order of two people as the masks show it: `front` is in front
    of `back` in sampled frame `frame` over the pixels `overlap` (H, W) bool where both
    fitted bodies are rendered (the masks give most of them to the one in front)."""

    front: int
    back: int
    frame: int
    overlap: np.ndarray


def observed_front(a: int, b: int, overlap: np.ndarray, observed: list[np.ndarray | None]
                   ) -> int | None:
    """Who of people a and b the masks (per person (H, W) or None) put in front over the
    overlap pixels (H, W) bool of their rendered bodies: the one holding `DECISIVE` more
    of them (someone not detected holds none), else None."""
    share = [0.0 if observed[k] is None else float((observed[k][overlap] > 0).mean())
             for k in (a, b)]
    if abs(share[0] - share[1]) < DECISIVE:
        return None
    return a if share[0] > share[1] else b


@dataclass
class Instances:
    """visible: (P, N, H, W) uint8, 1 where person k is the one seen in sampled frame i.
    hidden: (P, N, H, W) uint8, 1 where person k's fitted body is behind another's.
    rendered: (P, N, H, W) uint8, 1 where person k's fitted body is drawn (whether in
        front or behind), in the frames they have.
    order: per pair of people, how often the first is in front where they overlap
        (``{"pair": [a, b], "frames": n, "a_in_front": share or None}``), the frames where
        the masks say who is (``"observed_frames"``) and the share of those where the
        fitted bodies agree (``"agree"``, None without any).
    in_front: every frame's observed order where the masks are decisive (`observed_front`),
        for the fit to act on."""

    visible: np.ndarray
    hidden: np.ndarray
    rendered: np.ndarray
    order: list[dict]
    in_front: list[InFront]

    def fit_masks(self) -> np.ndarray:
        """(P, N, H, W) uint8: what each person's silhouette terms aim at, their visible
        pixels and those hidden behind someone."""
        return self.visible | self.hidden


def label_frame(depths: list[np.ndarray | None], observed: list[np.ndarray | None],
                reach_px: float, foreground: np.ndarray | None = None,
                spill_px: float = np.inf, own_px: float = 0.0
                ) -> tuple[np.ndarray, np.ndarray]:
    """One frame's instance labels. depths: per person (H, W) rendered depth (inf off the
    body) or None when not fitted in this frame; observed: per person (H, W) MediaPipe
    mask or None; foreground: (H, W) pixels of anybody (no owner), counted where the body
    in front is somebody fitted here but not detected, or None. Such a person's body is
    only interpolated between the frames where they were found, so it takes no pixel of
    a found person's mask (on the bench's two people, where the far one is missed in 4
    frames, this raised the instance IoU on the overlap frames from 0.709 to 0.774 with
    the same fits: the interpolated far body was drawn over the near one), except the
    mask's pixels farther than `spill_px` from the found person's own rendered body:
    MediaPipe's mask of the near person spills over the half-hidden far one (on the
    bench's two people it held 855 of the far person's 1240 visible pixels in one
    frame), and there the rendered bodies decide as elsewhere. Between people Pose found
    here, a body drawn past its person's outline takes no pixel of another's mask that
    lies within `own_px` outside that other's own body and nearer it than the first
    one's own mask: the masks are the better witness where only one body is drawn (the
    fitted bodies miss the clothes' outline); where both bodies are drawn the nearer
    still wins, and a mask spilt over someone's visible part, by their own mask, still
    goes to them. Returns
    (labels (H, W) int, -1 background; rendered front labels (H, W) int, -1 where no
    body is rendered)."""
    shape = next(d.shape for d in depths + observed if d is not None)
    P = len(depths)
    stack = np.stack([d if d is not None else np.full(shape, np.inf, np.float32)
                      for d in depths])
    front = np.where(np.isfinite(stack).any(0), stack.argmin(0), -1)
    fg = np.zeros(shape, bool)
    owner = np.full(shape, -1)
    for k, m in enumerate(observed):
        if m is not None:
            fg |= m > 0
            owner[(m > 0) & (owner < 0)] = k
    missed = [k for k in range(P) if observed[k] is None and depths[k] is not None]
    if foreground is not None:  # a person Pose missed here: whom only their body may say
        fg |= (foreground > 0) & np.isin(front, missed)
    labels = np.where(fg, front, -1)
    loose = fg & (front < 0)
    if loose.any():
        dist = np.full((P, *shape), np.inf, np.float32)
        for k in range(P):
            if (front == k).any():
                dist[k] = cv2.distanceTransform((front != k).astype(np.uint8), cv2.DIST_L2, 3)
        near = dist.argmin(0)
        ok = dist.min(0) <= reach_px
        labels[loose & ok] = near[loose & ok]
        labels[loose & ~ok] = owner[loose & ~ok]
    found = [k for k in range(P) if observed[k] is not None]
    drawn = [k for k in found if depths[k] is not None]  # found and their body rendered
    own_rules = own_px > 0 and len(found) > 1
    to_body = {k: cv2.distanceTransform((~np.isfinite(depths[k])).astype(np.uint8),
                                        cv2.DIST_L2, 3)
               for k in drawn if own_rules or (missed and np.isfinite(spill_px))}
    if own_rules:  # found people's masks past their bodies
        to_mask = {j: cv2.distanceTransform((observed[j] == 0).astype(np.uint8),
                                            cv2.DIST_L2, 3) for j in found}
        for k in drawn:
            d = to_body[k]
            for j in found:
                if j != k:  # nearer k's body than j's own mask
                    keep = (owner == k) & (labels == j) & (d > 0) & (d <= own_px) \
                        & (d < to_mask[j])
                    labels[keep] = k
    if missed:  # nobody Pose missed takes a pixel of somebody it found (`label_frame`)
        kept = owner >= 0
        if np.isfinite(spill_px):
            for k in drawn:
                kept &= ~((owner == k) & (to_body[k] > spill_px))
        taken = np.isin(labels, missed) & kept
        labels[taken] = owner[taken]
    return labels, front


def instance_masks(avatars: list[Avatar], observed: list[np.ndarray],
                   with_offsets: bool = False, foreground: np.ndarray | None = None
                   ) -> Instances:
    """The occlusion-aware masks of every person in every sampled frame.
    avatars: the fitted people (one camera); observed: per person (N, H, W) uint8
    MediaPipe masks (0 where not found); foreground: (N, H, W) uint8 person pixels of
    nobody in particular (selfie segmentation), for the people Pose missed in a frame.
    with_offsets: render the clothed shape D."""
    P = len(avatars)
    N, H, W = observed[0].shape
    reach = REACH * max(H, W)
    spill = SPILL * max(H, W)
    own = OWN * max(H, W)
    frame_of = [{int(i): t for t, i in enumerate(av.sample_indices)} for av in avatars]
    visible = np.zeros((P, N, H, W), np.uint8)
    hidden = np.zeros((P, N, H, W), np.uint8)
    rendered = np.zeros((P, N, H, W), np.uint8)
    overlaps: dict[tuple[int, int], list[float]] = {}
    agree: dict[tuple[int, int], list[bool]] = {}
    in_front: list[InFront] = []
    for i in range(N):
        depths: list[np.ndarray | None] = []
        for k, av in enumerate(avatars):
            t = frame_of[k].get(i)
            depths.append(None if t is None else rasterize(
                av.posed(t, refined=False, with_offsets=with_offsets), av.faces,
                av.camera).depth)
        obs = [o[i] if o[i].any() else None for o in observed]
        labels, front = label_frame(depths, obs, reach,
                                    None if foreground is None else foreground[i], spill,
                                    own)
        for k in range(P):
            visible[k, i] = labels == k
            if depths[k] is not None:
                rendered[k, i] = np.isfinite(depths[k])
                hidden[k, i] = rendered[k, i] & (front != k)
        for a in range(P):
            for b in range(a + 1, P):
                if depths[a] is None or depths[b] is None:
                    continue
                both = np.isfinite(depths[a]) & np.isfinite(depths[b])
                if both.any():
                    a_front = float((depths[a][both] < depths[b][both]).mean())
                    overlaps.setdefault((a, b), []).append(a_front)
                    smaller = min(np.isfinite(depths[a]).sum(), np.isfinite(depths[b]).sum())
                    seen = observed_front(a, b, both, obs) \
                        if both.sum() >= MIN_OVERLAP * smaller else None
                    if seen is not None:
                        in_front.append(InFront(seen, b if seen == a else a, i, both))
                        agree.setdefault((a, b), []).append((a_front > 0.5) == (seen == a))
    order = []
    for a in range(P):
        for b in range(a + 1, P):
            s = overlaps.get((a, b), [])
            g = agree.get((a, b), [])
            order.append({"pair": [a, b], "frames": len(s),
                          "a_in_front": round(float(np.mean(s)), 3) if s else None,
                          "observed_frames": len(g),
                          "agree": round(float(np.mean(g)), 3) if g else None})
    return Instances(visible, hidden, rendered, order, in_front)


def visible_iou(av: Avatar, t: int, mask: np.ndarray, hidden: np.ndarray,
                refined: bool = False) -> float:
    """IoU of the avatar's silhouette in its frame t with a person mask (H, W), counting
    neither where the person is hidden (H, W) behind somebody else."""
    return masked_iou(rasterize(av.posed(t, refined=refined), av.faces, av.camera).mask,
                      mask, hidden)


def masked_iou(rendered: np.ndarray, mask: np.ndarray, hidden: np.ndarray) -> float:
    """IoU of a rendered silhouette (H, W) with a person mask (H, W), counting neither
    where the person is hidden (H, W) behind somebody else (`visible_iou` without the
    render: `Instances.rendered` has it)."""
    keep = hidden == 0
    a, b = (rendered > 0) & keep, (mask > 0) & keep
    union = (a | b).sum()
    return float((a & b).sum() / union) if union else 1.0


def match_iou(pred: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hungarian matching of predicted to true instances by IoU over frames.
    pred: (P, N, H, W); truth: (Q, N, H, W). Returns (IoU (P, Q), assignment (P,) of each
    prediction's true instance, -1 if none)."""
    from scipy.optimize import linear_sum_assignment

    P, Q = len(pred), len(truth)
    iou = np.zeros((P, Q))
    for p in range(P):
        for q in range(Q):
            a, b = pred[p] > 0, truth[q] > 0
            u = (a | b).sum()
            iou[p, q] = (a & b).sum() / u if u else 0.0
    rows, cols = linear_sum_assignment(-iou)
    assign = np.full(P, -1)
    assign[rows] = cols
    return iou, assign
