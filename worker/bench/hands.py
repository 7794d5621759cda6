"""Scoring the hand fit: the bench's part close-ups (hand P2S against the true hand) and the
real hand photos (how many give a hand, landmark reprojection).

`score_hand_clip(case_dir, clip)` fits one hand clip of a `part_closeups` case the way the
parts job would (MediaPipe on the video, the monocular job's assumed camera) and scores
it; `score_hand_photos(paths)` does the photos; `hands_table` prints them. The parts bench
rows call these.

P2S: every fitted hand-region vertex's distance (mm) to the true hand surface (the naked
truth's hand region, same frame), after one rigid alignment per frame (rotation and
translation, no scale: the fitted hand and the truth share anny's vertex order, so they
are aligned on corresponding vertices). That removes what one camera cannot know (the
hand's distance, given an assumed focal length) and keeps the shape, pose and size
errors. Chamfer: the symmetric mean of the two meshes' area-sample distances (mm).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from api_schemas.errors import DoppelError
from worker.bench.motion import Rig
from worker.bench.scores import GroundTruth, surface_distances
from worker.fitting.hands import FitConfig, HandFit, fit_hand, hand_region
from worker.perception.hands import detect_hand
from worker.render.camera import Camera

SEED_004_HANDS_P2S_MM = 5.5  # seed 004 Table 1, hands P2S 0.55 cm
TARGET_HANDS_P2S_MM = 4.0  # issue 14's target


def read_video(path: Path) -> list[np.ndarray]:
    """All frames of a video, (H, W, 3) uint8 RGB each."""
    cap = cv2.VideoCapture(str(path))
    out = []
    try:
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            out.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    finally:
        cap.release()
    return out


def rigid_align(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """pred (N, 3) moved by the rotation and translation best taking it onto gt (N, 3)
    (corresponding points, least squares; no scale). Returns (N, 3)."""
    mp, mg = pred.mean(0), gt.mean(0)
    U, _, Vt = np.linalg.svd((pred - mp).T @ (gt - mg))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return (pred - mp) @ (U @ D @ Vt) + mg


def hand_surface_scores(fit: HandFit, truth_cam: Sequence[np.ndarray]) -> dict[str, float]:
    """Mean over the fitted frames of hand P2S and Chamfer (mm) against the truth, and the
    P2S of the unfitted rest hand (the phenotype's, fingers straight) for comparison.

    fit: a `HandFit`; truth_cam: per fit frame the true naked body (V, 3) metres in the true
    camera's frame (anny's vertex order)."""
    ids, faces = hand_region(fit.side)
    local = np.searchsorted(ids, faces)
    rest = _rest_hand(fit.side, fit.phenotype)
    p2s, cd, p2s_t, p2s_rest = [], [], [], []
    for t, gv in enumerate(truth_cam):
        g = np.asarray(gv, np.float64)[ids]
        pred_cam = fit.camera.to_camera(fit.vertices[t])
        a, c, _ = surface_distances(rigid_align(pred_cam, g), local, g, local, samples=4000)
        p2s.append(a)
        cd.append(c)
        shifted = pred_cam - pred_cam.mean(0) + g.mean(0)
        p2s_t.append(surface_distances(shifted, local, g, local, samples=200)[0])
        p2s_rest.append(surface_distances(rigid_align(rest, g), local, g, local,
                                          samples=200)[0])
    return {"hands_p2s_mm": float(np.mean(p2s)), "hands_chamfer_mm": float(np.mean(cd)),
            "hands_p2s_translation_only_mm": float(np.mean(p2s_t)),
            "rest_hand_p2s_mm": float(np.mean(p2s_rest))}


def _rest_hand(side: str, phenotype: np.ndarray) -> np.ndarray:
    """(S, 3) metres: the hand region of the phenotype's body in anny's zero pose."""
    import torch

    from worker.body import model as body

    m = body.model()
    with torch.no_grad():
        out = m(pose_parameters=torch.eye(4).repeat(1, len(m.bone_labels), 1, 1),
                phenotype_kwargs=torch.tensor(phenotype, dtype=torch.float32)[None])
    return out["vertices"][0].numpy().astype(np.float64)[hand_region(side)[0]]


@dataclass
class SyntheticHand:
    """A hand clip rendered as the bench's part close-ups are, with its truth.

    side: "L" / "R"; images: T (H, W, 3) uint8 RGB; camera: the true camera; naked:
    (T, V, 3) float64 metres, the true naked body per frame in that camera's frame;
    joints: (T, J, 3) float64 metres, the true bone heads in that frame; bone_poses:
    (T, J, 4, 4) float64, the true bones' transforms in that frame; phenotype: (6,) the
    subject's."""

    side: str
    images: list[np.ndarray]
    camera: Camera
    naked: np.ndarray
    joints: np.ndarray
    bone_poses: np.ndarray
    phenotype: np.ndarray


def curl_fingers(poses: np.ndarray, rig: Rig, side: str, degrees: float) -> None:
    """Bend every finger joint (the thumb's by half) by `degrees` towards the palm, in place
    on poses (T, J, 4, 4) (anny's local-ref rotations, about rest-pose world axes)."""
    from scipy.spatial.transform import Rotation

    h = {n.split(".")[0]: rig.rest_heads[i] for n, i in rig.index.items()
         if n.endswith(f".{side}")}
    palm = np.cross(h["finger2-1"] - h["wrist"], h["finger5-1"] - h["wrist"])
    palm *= 1.0 if side == "R" else -1.0  # the palm's side, from the hand's chirality
    for f in range(1, 6):
        for k in range(1, 4):
            nxt = h[f"finger{f}-{k + 1}"] if k < 3 else 2 * h[f"finger{f}-3"] - h[
                f"finger{f}-2"]
            d = nxt - h[f"finger{f}-{k}"]
            axis = np.cross(d, palm)
            axis /= np.linalg.norm(axis)
            a = np.radians(degrees * (0.5 if f == 1 else 1.0))
            rig.set_rotation(poses, f"finger{f}-{k}.{side}",
                             Rotation.from_rotvec(axis * a).as_matrix())


def render_hand_clip(frames: int = 4, side: str = "R", curl_deg: float = 0.0,
                     size: tuple[int, int] = (256, 256), seed: int = 0,
                     subject: int = 0) -> SyntheticHand:
    """Render a hand close-up as `worker.bench.generate`'s part close-ups case does (its
    first subject unless `subject` picks another of `default_subjects`, `hand_motion`,
    `hand_closeup_camera`, a wall), optionally with the fingers curled by curl_deg per
    joint (the case's own hands are straight)."""
    import torch

    from worker.bench import appearance as A
    from worker.bench import generate as G
    from worker.bench import motion as Mo
    from worker.bench import subjects as S
    from worker.body import model as body

    sub = S.default_subjects(seed)[subject]
    rig = G._rig_with_heads(sub)
    poses = Mo.hand_motion(rig, frames, side)
    if curl_deg:
        curl_fingers(poses, rig, side, curl_deg)
    person = G._person(sub, poses, seed)
    cam = G.hand_closeup_camera(person.frames[0].joints, rig, side, size)
    bg = A.background("wall", cam.width, cam.height, seed + 2)  # as the case's hand clips
    images = [G._render([person], t, cam, bg, A.Lighting(), seed * 1000 + t)[0]
              for t in range(frames)]
    naked = np.stack([cam.to_camera(person.frames[t].naked) for t in range(frames)])
    joints = np.stack([cam.to_camera(person.frames[t].joints) for t in range(frames)])
    with torch.no_grad():
        bp = body.model()(pose_parameters=torch.tensor(poses, dtype=torch.float32),
                          phenotype_kwargs=torch.tensor(sub.phenotype, dtype=torch.float32)[
                              None].expand(frames, -1))["bone_poses"].double().numpy()
    bp[..., :3, 3] += person.frames[0].joints[0] - bp[0, 0, :3, 3]  # `_person`'s lift
    to_cam = np.eye(4)
    to_cam[:3, :3], to_cam[:3, 3] = cam.R, cam.t
    return SyntheticHand(side, images, cam, naked, joints, to_cam @ bp,
                         np.asarray(sub.phenotype, np.float64))


def score_synthetic(clip: SyntheticHand, with_phenotype: bool = True,
                    config: FitConfig | None = None, name: str = "synthetic"
                    ) -> dict[str, Any]:
    """Detect, fit and score a `SyntheticHand` (the row `score_hand_clip` gives)."""
    return _fit_row(name, clip.images, clip.side, clip.phenotype if with_phenotype else None,
                    lambda used: clip.naked[used], config, clip.phenotype)


def hand_length_m(phenotype: np.ndarray) -> float:
    """The phenotype's right hand, metres: wrist to middle fingertip plus index to little
    knuckle (the landmarks' anchors; `worker.perception.hands.hand_size_px`'s measure)."""
    from worker.fitting.hands import landmark_anchors

    a = landmark_anchors("R", phenotype)[1]
    return float(np.linalg.norm(a[12] - a[0]) + np.linalg.norm(a[17] - a[5]))


def _fit_row(name: str, frames: list[np.ndarray], side: str, phenotype: np.ndarray | None,
             truth: Callable[[np.ndarray], Sequence[np.ndarray]],
             config: FitConfig | None, true_phenotype: np.ndarray) -> dict[str, Any]:
    """Detect, fit and score; "scale_true" is the scale that would be right (the true
    hand's size over the fitted phenotype's)."""
    t0 = time.perf_counter()
    det = detect_hand(frames, side)
    t1 = time.perf_counter()
    fit = fit_hand(frames, det, phenotype=phenotype, **({"config": config} if config else {}))
    t2 = time.perf_counter()
    row = {"clip": name, "frames": len(frames), "detection_rate": det.detection_rate,
           "reprojection_px": float(fit.reprojection_px.mean()),
           "reprojection_max_px": float(fit.reprojection_px.max()),
           "mask_iou": float(fit.mask_iou.mean()), "scale": fit.scale,
           "scale_true": hand_length_m(true_phenotype) / hand_length_m(fit.phenotype),
           "detect_s": t1 - t0, "fit_s": t2 - t1}
    return row | hand_surface_scores(fit, truth(fit.frames))


def score_hand_clip(case_dir: str | Path, clip: dict, phenotype: np.ndarray | None = None,
                    config: FitConfig | None = None) -> dict[str, Any]:
    """Detect and fit one hand clip of a part close-ups case, and score it.

    clip: its record in case.json (name "hand_L" / "hand_R"); phenotype: (6,) the body's
    (as the parts job passes its body fit's), or None. Returns the row: clip, frames,
    detection rate, reprojection px (mean, max), mask IoU, scale, detect / fit seconds,
    and `hand_surface_scores`."""
    case_dir = Path(case_dir)
    frames = read_video(case_dir / clip["inputs"][0])
    truth = GroundTruth.load(case_dir, clip)
    info = json.loads((case_dir / "case.json").read_text())
    subject = next(s for s in info["subjects"] if s["name"] == clip["people"][0])
    return _fit_row(clip["name"], frames, clip["name"].split("_")[-1], phenotype,
                    lambda used: [truth.mesh(int(t), naked=True)[0] for t in used], config,
                    np.asarray(subject["phenotype"], np.float64))


def score_hand_photos(paths: Sequence[str | Path], config: FitConfig | None = None
                      ) -> list[dict[str, Any]]:
    """Each photo on its own: does MediaPipe find a hand, and how well does the fit
    reproject it. Returns one row per photo (found, side, reprojection px, mask IoU,
    seconds); a photo without a hand gets found False."""
    rows = []
    for p in paths:
        bgr = cv2.imread(str(p))
        img = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        row: dict[str, Any] = {"photo": Path(p).name, "size": f"{img.shape[1]}x{img.shape[0]}"}
        t0 = time.perf_counter()
        try:
            det = detect_hand([img], static=True)
        except DoppelError as e:
            rows.append(row | {"found": False, "error": str(e.code)})
            continue
        fit = fit_hand([img], det, **({"config": config} if config else {}))
        rows.append(row | {"found": True, "side": det.side,
                           "reprojection_px": float(fit.reprojection_px[0]),
                           "hand_px": float(np.ptp(det.landmarks[0], axis=0).max()),
                           "mask_iou": float(fit.mask_iou[0]),
                           "seconds": time.perf_counter() - t0})
    return rows


def hands_table(clips: Sequence[dict[str, Any]], photos: Sequence[dict[str, Any]]) -> str:
    """The two tables as text: bench hand clips (with seed 004's and the target P2S) and the
    real photos."""
    from worker.bench.suite import table

    a = table(["clip", "found", "reproj px", "max px", "mask IoU", "scale", "true", "P2S mm",
               "P2S transl. mm", "CD mm", "rest hand P2S mm", "fit s"],
              [[r["clip"], f"{r['detection_rate']:.2f}", r["reprojection_px"],
                r["reprojection_max_px"], r["mask_iou"], r["scale"], r["scale_true"],
                r["hands_p2s_mm"],
                r["hands_p2s_translation_only_mm"], r["hands_chamfer_mm"],
                r["rest_hand_p2s_mm"], r["fit_s"]] for r in clips])
    a += (f"\nseed 004 hands P2S {SEED_004_HANDS_P2S_MM:.1f} mm; "
          f"target <= {TARGET_HANDS_P2S_MM:.1f} mm\n")
    b = table(["photo", "size", "hand", "hand px", "reproj px", "mask IoU", "s"],
              [[r["photo"], r["size"], r.get("side", "none"), r.get("hand_px", "-"),
                r.get("reprojection_px", "-"), r.get("mask_iou", "-"), r.get("seconds", "-")]
               for r in photos])
    return a + "\n" + b


def calibrate_landmarks(subjects: Sequence[int] = (1, 2, 3),
                        curls: Sequence[float] = (0.0, 30.0, 55.0), frames: int = 12
                        ) -> np.ndarray:
    """Where MediaPipe puts its 21 landmarks on anny's right hand: per landmark an offset
    (21, 3) metres, anny rest-pose axes, from the point `worker.fitting.hands` ties it to
    (its bone's head, or the finger's tip vertex), moving with that bone.

    Measured on rendered hand clips of the given `default_subjects` (not subject 0, the
    bench case's) with the fingers curled by each of `curls`: with the true bones known,
    the offsets minimising the landmarks' reprojection error (px^2, least squares)."""
    import torch

    from worker.fitting.hands import landmark_anchors

    rows = []
    for sub in subjects:
        for curl in curls:
            clip = render_hand_clip(frames, "R", curl, subject=sub)
            try:
                det = detect_hand(clip.images, "R")
            except DoppelError:
                continue
            bones, anchors, rest_bp = landmark_anchors("R", clip.phenotype)
            used = np.flatnonzero(det.found)
            rel = clip.bone_poses[used][:, bones] @ np.linalg.inv(rest_bp[bones])
            rows.append((rel, anchors, det.landmarks[used], clip.camera.K))
    delta = torch.zeros(21, 3, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([delta], max_iter=200, line_search_fn="strong_wolfe")
    data = [(torch.tensor(r), torch.tensor(a), torch.tensor(x, dtype=torch.float64),
             torch.tensor(K)) for r, a, x, K in rows]

    def loss() -> torch.Tensor:
        opt.zero_grad()
        total = 0.0
        for rel, anchors, xy, K in data:
            q = anchors + delta
            p = torch.einsum("tkij,kj->tki", rel[..., :3, :3], q) + rel[..., :3, 3]
            uv = (p @ K.T)[..., :2] / p[..., 2:3]
            total = total + ((uv - xy) ** 2).sum(-1).mean()
        total = total / len(data) + 1e5 * (delta**2).sum(-1).mean()  # 10 px^2 per cm
        total.backward()
        return total

    opt.step(loss)
    return delta.detach().numpy()


CURL_DEG = 30.0  # finger bend per joint of the curled variant (the case's hands are straight)
HAMER_PHOTOS = tuple(f"hands_hamer/test{i}.jpg" for i in range(1, 6))


def run_hands_bench(case_dir: str | Path, with_phenotype: bool = True) -> str:
    """Score both hand clips of a part close-ups case (with the subject's true phenotype
    when with_phenotype, as a body fit would pass it; else none) and the real hamer
    photos found beside the checkout; returns `hands_table`'s text."""
    from doppel.footage import find_real

    case_dir = Path(case_dir)
    info = json.loads((case_dir / "case.json").read_text())
    pheno = np.asarray(info["subjects"][0]["phenotype"]) if with_phenotype else None
    clips = [score_hand_clip(case_dir, c, pheno) for c in info["clips"]
             if c["name"].startswith("hand_")]
    n = info["clips"][-1]["frames"]
    for side in "LR":
        clip = render_hand_clip(n, side, CURL_DEG)
        clips.append(score_synthetic(clip, with_phenotype, name=f"curled_{side}"))
    photos = score_hand_photos([p for p in map(find_real, HAMER_PHOTOS) if p is not None])
    return hands_table(clips, photos)


if __name__ == "__main__":  # python -m worker.bench.hands CASE_DIR [--no-phenotype]
    import sys

    print(run_hands_bench(sys.argv[1], "--no-phenotype" not in sys.argv))
