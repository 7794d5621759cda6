"""Multi-view body fit: one anny phenotype, a pose and root translation per fitted frame,
against the triangulated skeleton and every fit view at once.

Energy (seed 002's skeleton-driven fit, with anny in place of SMPL):
- 3D joints: Geman-McClure distance of anny's 23 regressed keypoints to the triangulated
  ones (metres);
- bone lengths: anny's limb segment lengths against the median triangulated lengths (the
  shape term: the skeleton is the same person in every frame);
- reprojection: confidence-weighted Geman-McClure of the keypoints in every fit view (px,
  over a scale of 5 % of the image side);
- silhouette: the body's vertices project inside every fit view's person mask, and the
  mask's boundary is covered (each boundary point near some projected vertex): the first
  alone lets a body too thin or a limb left down sit inside the mask;
- each view's reprojection and silhouette terms weighted by its measured reliability: its
  detections' agreement with the triangulated skeleton (`view_reliability`);
- interpenetration: the hands and feet keep out of the torso (a capsule from pelvis to
  neck, per frame);
- the pose prior of `worker.body.prior`, a pull of the phenotype to the mean, temporal
  smoothness of the joints.
Root rotation and translation are initialised from the triangulated hips and shoulders,
fitted alone first (Adam), then everything (Adam), then an L-BFGS (strong Wolfe) polish
that is kept only when it lowers the energy.

`fit` returns the fitted `BodyModel`; `view_scores` scores it in every view, held-out
ones included.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import roma
import torch

from worker.body import keypoints, prior
from worker.body import model as body
from worker.body.avatar import Avatar
from worker.fitting import silhouette
from worker.fitting.model import BodyModel
from worker.fitting.motion import between, interpolate_rotvecs, keyframe_indices
from worker.fitting.optimise import gmof, run_adam
from worker.multiview.skeleton import reprojection_px
from worker.render.camera import Camera

SIL_SIDE = 256  # silhouette distance maps are computed at most this large

TORSO_RADIUS_M = 0.12  # the torso capsule the hands and feet keep out of

EXTREMITIES = (9, 10, 15, 16)  # wrists and ankles (anny keypoint indices)


@dataclass(frozen=True)
class FitWeights:
    """Weights of the multi-view body-fit energy's terms (`fit`); the 3D joint term
    (Geman-McClure over `sigma_3d_m`, in squared 5 cm) has weight 1."""

    kp2d: float = 0.5
    """Reprojection in every fit view, Geman-McClure over 5 % of the image side, in
    squared scales, averaged over views."""
    bones: float = 0.2
    """Squared difference of anny's segment lengths to the median triangulated ones, in
    squared 2 cm."""
    sil: float = 25.0
    """Squared distance outside each view's mask of the projected vertices, in 2 % of the
    silhouette map's side, averaged over views. With `cover`, the silhouettes weigh more
    than the triangulated joints: on the real Pose2Sim capture (cam04 held out, 6 frames)
    sil = cover = 0.3 / 1.5 / 4 / 10 / 25 / 60 gave held-out IoU 0.621 / 0.640 / 0.671 /
    0.715 / 0.746 / 0.735 (issue 18)."""
    prior: float = 0.01
    """The pose prior (`worker.body.prior.pose_energy` of the config's solver)."""
    accel: float = 20.0
    """Squared second difference of the joints per sampled-frame step (m^2): sampled
    frames are far apart in time, so this only keeps jumps out, it does not hold limbs
    back."""
    pheno: float = 0.05
    """Squared distance of the phenotype from the average (0.5 in every dimension)."""
    penetration: float = 0.5
    """Squared depth (in 2 cm) of the wrists and ankles inside the pelvis-neck capsule."""
    cover: float = 25.0
    """Geman-McClure distance of each mask boundary point to its nearest projected vertex,
    over 5 % of the silhouette map's side, in squared 2 % of it, averaged over views."""


@dataclass(frozen=True)
class FitConfig:
    """The multi-view fit's schedule and weights: Adam on the root alone (torso joints),
    Adam on everything, then an L-BFGS polish kept only when it lowers the energy."""

    weights: FitWeights = field(default_factory=FitWeights)
    iters: tuple[int, int] = (60, 300)
    """Adam steps of the root-only and the full stage (both at `lr`). The full stage had
    not converged at 160 steps: on the real Pose2Sim capture (cam04 held out, 6 frames,
    synchronised) the fitted right wrist sat 83 mm from the triangulated one, 40 mm
    after 250 steps of 0.04 (held-out IoU 0.776 -> 0.794); on 20 frames (16 keyframes)
    a step of 0.04 lost IoU (0.798 -> 0.773; 0.780 with the all-frames refinement kept
    at 0.02) where 300 steps of 0.02 gained (0.802)
    (issue 18)."""
    lr: float = 0.02
    """Adam step (radians, metres)."""
    lbfgs_iters: int = 20
    """Iterations of the L-BFGS polish."""
    sigma_3d_m: float = 0.5
    """Geman-McClure scale of the 3D joint term: the skeleton is already robustly
    triangulated, so only gross errors should be discounted (a small scale leaves far
    joints unpulled)."""
    solver: str = "classical"
    """The pose prior (`worker.body.prior.pose_energy`): "classical" or "learned"."""
    boundary_points: int = 160
    """Mask boundary points per view and frame for the cover term."""
    reliability_px: float = 0.01
    """A view's median reprojection residual against the skeleton, as a share of the
    image's longer side, at which its weight halves (`view_reliability`)."""
    vertex_step: int = 7
    """Every this many anny vertices are skinned for the silhouette terms (the keypoints'
    own support vertices always)."""
    keyframes: int = 16
    """With more fitted frames than this, the full schedule fits this many evenly spread
    keyframes; every frame then starts from the keyframes' poses interpolated (the
    phenotype theirs) and gets `refine_iters` Adam steps (no root-only stage, no
    polish)."""
    refine_iters: int = 60
    """Adam steps of the all-frames refinement after a keyframe fit."""


CONFIG = FitConfig()


def init_root(skeleton: np.ndarray, hip_rest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame root rotation vectors (T, 3) and translations (T, 3) from the triangulated
    skeleton (T, 23, 3) (anny world): its left is +X, its up +Z; hip_rest: (3,) metres."""
    T = len(skeleton)
    rv, tr = np.zeros((T, 3)), np.zeros((T, 3))
    s = _fill(skeleton)
    for i in range(T):
        w = s[i]
        left = (w[5] + w[11]) - (w[6] + w[12])
        up = (w[5] + w[6]) - (w[11] + w[12])
        a = left / (np.linalg.norm(left) + 1e-9)
        u = up - a * (up @ a)
        u /= np.linalg.norm(u) + 1e-9
        R = np.stack([a, np.cross(u, a), u], 1)
        rv[i] = roma.rotmat_to_rotvec(torch.tensor(R)).numpy()
        tr[i] = (w[11] + w[12]) / 2 - R @ hip_rest
    return rv, tr


def _fill(skeleton: np.ndarray) -> np.ndarray:
    """NaN joints replaced by the same joint's value in the nearest frame that has it (or
    the skeleton's mean point)."""
    s = skeleton.copy()
    T = len(s)
    for j in range(s.shape[1]):
        ok = np.flatnonzero(np.isfinite(s[:, j]).all(-1))
        if len(ok) == 0:
            s[:, j] = np.nanmean(skeleton.reshape(-1, 3), 0)
            continue
        near = ok[np.abs(np.arange(T)[:, None] - ok[None]).argmin(1)]
        s[:, j] = s[near, j]
    return s


def view_reliability(cams: list[Camera], xy: np.ndarray, conf: np.ndarray,
                     skeleton: np.ndarray, scale_px: float) -> np.ndarray:
    """(C,) weights, mean 1: each view's say in the fit from how well its detections xy
    (C, T, 23, 2) px, conf (C, T, 23), agree with the triangulated skeleton (T, 23, 3):
    1 / (1 + (median residual / scale_px)^2), normalised. A view whose calibration or
    detections are off pulls less."""
    from worker.multiview.skeleton import reprojection_px

    _, med = reprojection_px(cams, skeleton, xy, conf)
    med = np.where(np.isfinite(med), med, np.nanmax(med) if np.isfinite(med).any() else 1.0)
    w = 1.0 / (1.0 + (med / scale_px) ** 2)
    return w / w.mean()


def segment_lengths(kp: torch.Tensor) -> torch.Tensor:
    """(..., S) lengths of `keypoints.SEGMENTS` for keypoints (..., 23, 3)."""
    seg = torch.tensor(keypoints.SEGMENTS)
    return (kp[..., seg[:, 1], :] - kp[..., seg[:, 0], :]).norm(dim=-1)


def interpolated(model: BodyModel, keys: np.ndarray, T: int) -> BodyModel:
    """A model of T frames whose poses, root rotations and translations are
    the keyframes' (model's frames sit at frame indices keys (K,)) interpolated (rotations
    as normalised quaternion blends, on the shorter arc), held beyond the ends; the
    phenotype is the keyframe model's."""
    out = BodyModel(T, np.zeros((T, 3)), np.zeros((T, 3)))
    lo, hi, share = between(keys, T)
    a = torch.tensor(share, dtype=torch.float32)
    lo_t, hi_t = torch.tensor(lo), torch.tensor(hi)
    with torch.no_grad():
        for name in ("rv", "root"):
            getattr(out, name).copy_(torch.from_numpy(
                interpolate_rotvecs(getattr(model, name), keys, T)))
        tr = model.transl.detach()
        out.transl.copy_(tr[lo_t] * (1 - a[:, None]) + tr[hi_t] * a[:, None])
        out.pheno.copy_(model.pheno.detach())
    return out


def fit(cams: list[Camera], xy: np.ndarray, conf: np.ndarray, masks: np.ndarray,
        skeleton: np.ndarray, config: FitConfig = CONFIG,
        progress: Callable[[float], None] | None = None) -> tuple[BodyModel, dict]:
    """Fit the body to C fit views. xy: (C, T, 23, 2) px; conf: (C, T, 23); masks:
    (C, T, H, W) bool; skeleton: (T, 23, 3) metres (NaN: missing). Returns the model and
    the energy terms after each phase. With more than `config.keyframes` frames: the
    keyframes first, then every frame from their interpolation (`FitConfig.keyframes`)."""
    T = conf.shape[1]
    if T <= config.keyframes:
        return _fit(cams, xy, conf, masks, skeleton, config, progress)
    keys = keyframe_indices(T, config.keyframes)
    share = len(keys) * sum((*config.iters, config.lbfgs_iters)) / (
        len(keys) * sum((*config.iters, config.lbfgs_iters)) + T * config.refine_iters)
    key_model, key_info = _fit(cams, xy[:, keys], conf[:, keys], masks[:, keys],
                               skeleton[keys], config,
                               (lambda f: progress(share * f)) if progress else None)
    model, info = _fit(cams, xy, conf, masks, skeleton,
                       replace(config, iters=(0, config.refine_iters), lbfgs_iters=0),
                       (lambda f: progress(share + (1 - share) * f)) if progress else None,
                       init=interpolated(key_model, keys, T))
    return model, info | {"energy": key_info["energy"] + info["energy"],
                          "lbfgs_kept": key_info["lbfgs_kept"],
                          "keyframes": keys.tolist()}


def _fit(cams: list[Camera], xy: np.ndarray, conf: np.ndarray, masks: np.ndarray,
         skeleton: np.ndarray, config: FitConfig,
         progress: Callable[[float], None] | None = None,
         init: BodyModel | None = None) -> tuple[BodyModel, dict]:
    """`fit`'s schedule on all the given frames, from `init` (or the triangulated torso)."""
    torch.manual_seed(0)
    iters, wt = config.iters, config.weights
    C, T = conf.shape[:2]
    m = body.model()
    if init is None:
        reg = body.keypoint_regressor()
        with torch.no_grad():
            kp_rest = reg(m(pose_parameters=torch.eye(4).repeat(1, len(m.bone_labels), 1,
                                                                 1)))[0]
        root_rv, transl = init_root(skeleton, ((kp_rest[11] + kp_rest[12]) / 2).numpy())
        model = BodyModel(T, root_rv, transl)
    else:
        model = init
    ok3 = torch.tensor(np.isfinite(skeleton).all(-1), dtype=torch.float32)  # (T, 23)
    X = torch.tensor(np.nan_to_num(skeleton), dtype=torch.float32)
    Lt = torch.tensor(np.nanmedian(segment_lengths(torch.tensor(skeleton)).numpy(), 0),
                      dtype=torch.float32)
    Lok = torch.isfinite(Lt)
    Lt = torch.nan_to_num(Lt)
    xy_t = torch.tensor(xy, dtype=torch.float32)
    conf_t = torch.tensor(conf, dtype=torch.float32)
    W, H = cams[0].width, cams[0].height
    sigma = 0.05 * max(W, H)
    s = min(1.0, SIL_SIDE / max(W, H))
    seen = masks.any((2, 3))  # (C, T): views of frames where the person was found
    dist = torch.tensor(np.stack([[silhouette.outside_distance(
        silhouette.resize_mask(masks[c, t].astype(np.uint8), s)) if seen[c, t] else
        np.zeros_like(silhouette.resize_mask(masks[c, t].astype(np.uint8), s), np.float32)
        for t in range(T)] for c in range(C)]))
    seen_t = torch.tensor(seen, dtype=torch.float32)
    bnd, bnd_ok = zip(*(silhouette.boundary_samples(masks[c].astype(np.uint8), np.arange(T),
                                                    s, config.boundary_points)
                        for c in range(C)), strict=True)
    bnd_ok = [b * seen_t[c][:, None] for c, b in enumerate(bnd_ok)]
    vw = torch.tensor(view_reliability(cams, xy, conf, skeleton,
                                       config.reliability_px * max(W, H)), dtype=torch.float32)
    pose_prior = prior.pose_energy(config.solver)
    subset = body.vertex_subset(torch.arange(0, m.template_vertices.shape[-2],
                                             config.vertex_step))
    torso = torch.tensor([5, 6, 11, 12])
    ext = torch.tensor(EXTREMITIES)
    history: list[dict] = []

    def energy(stage: int) -> tuple[torch.Tensor, dict]:
        out = model.forward_subset(subset)
        kp = subset.keypoints(out["vertices"])  # (T, 23, 3)
        d2 = ((kp - X) ** 2).sum(-1)
        w3 = ok3 if stage else ok3 * torch.isin(torch.arange(23), torso)
        e3d = (w3 * gmof(d2, config.sigma_3d_m)).sum() / (w3.sum() + 1e-6) / 0.05**2
        e2d = kp.new_zeros(())
        for c, cam in enumerate(cams):
            uv, _ = cam.project_torch(kp)
            r2 = ((uv - xy_t[c]) ** 2).sum(-1)
            cc = conf_t[c] if stage else conf_t[c] * torch.isin(torch.arange(23), torso)
            e2d = e2d + vw[c] * (cc * gmof(r2, sigma)).sum() / (cc.sum() + 1e-6) \
                / sigma**2 / C
        terms = {"joints3d": e3d, "kp2d": e2d}
        total = e3d + wt.kp2d * e2d
        if stage:
            L = segment_lengths(kp)
            ebone = ((L - Lt) ** 2 * Lok).sum(-1).mean() / 0.02**2
            v = out["vertices"][:, subset.surface]
            esil, ecov = kp.new_zeros(()), kp.new_zeros(())
            for c, cam in enumerate(cams):
                pv, _ = cam.project_torch(v)
                d2 = (silhouette.sample(dist[c], pv * s) ** 2).mean(-1)  # (T,)
                esil = esil + vw[c] * (seen_t[c] * d2).sum() / (seen_t[c].sum() + 1e-6) / (
                    SIL_SIDE * 0.02) ** 2 / C
                cand = pv * s
                with torch.no_grad():  # the nearest vertex per boundary point
                    nn = torch.cdist(bnd[c], cand).argmin(-1)
                near = (torch.gather(cand, 1, nn[..., None].expand(-1, -1, 2)) - bnd[c]
                        ).norm(dim=-1)
                ecov = ecov + vw[c] * (bnd_ok[c] * gmof(near**2, 0.05 * SIL_SIDE)).sum() / (
                    bnd_ok[c].sum() + 1e-6) / (SIL_SIDE * 0.02) ** 2 / C
            eprior = pose_prior(model.rv)
            j = out["bone_poses"][:, :, :3, 3]
            eacc = ((j[2:] - 2 * j[1:-1] + j[:-2]) ** 2).sum(-1).mean() if T > 2 \
                else j.sum() * 0
            epheno = ((model.phenotype() - 0.5) ** 2).sum()
            # interpenetration: wrists and ankles stay out of the pelvis-neck capsule
            a = (kp[:, 11] + kp[:, 12]) / 2
            b = (kp[:, 5] + kp[:, 6]) / 2
            ab = b - a
            p = kp[:, ext]
            h = (((p - a[:, None]) * ab[:, None]).sum(-1) / (ab * ab).sum(-1)[:, None]
                 ).clamp(0, 1)
            dcap = (p - (a[:, None] + h[..., None] * ab[:, None])).norm(dim=-1)
            epen = (torch.relu(TORSO_RADIUS_M - dcap) ** 2).mean() / 0.02**2
            terms |= {"bones": ebone, "sil": esil, "cover": ecov, "prior": eprior, "accel": eacc,
                      "pheno": epheno, "penetration": epen}
            total = total + wt.bones * ebone + wt.sil * esil + wt.cover * ecov \
                + wt.prior * eprior \
                + wt.accel * eacc + wt.pheno * epheno + wt.penetration * epen
        return total, terms

    n_total = iters[0] + iters[1] + config.lbfgs_iters
    plan = [(0, iters[0], [model.root, model.transl], config.lr)] if iters[0] else []
    history += run_adam(plan + [(1, iters[1], list(model.parameters()), config.lr)],
                        energy, progress, n_total)
    if not config.lbfgs_iters:
        if progress:
            progress(1.0)
        return model, {"energy": history, "lbfgs_kept": False,
                       "view_weights": [round(float(x), 3) for x in vw]}
    # polish with L-BFGS (strong Wolfe); kept only when it lowers the energy and stays finite
    before = {k: v.detach().clone() for k, v in model.state_dict().items()}
    with torch.no_grad():
        e_before = float(energy(1)[0])
    lbfgs = torch.optim.LBFGS(list(model.parameters()), lr=1.0, max_iter=config.lbfgs_iters,
                              line_search_fn="strong_wolfe")
    state: dict = {}

    def closure():
        lbfgs.zero_grad()
        loss, state["terms"] = energy(1)
        loss.backward()
        return loss

    try:
        lbfgs.step(closure)
        with torch.no_grad():
            e_after, terms = energy(1)
        kept = bool(torch.isfinite(e_after)) and float(e_after) < e_before
    except RuntimeError:
        kept = False
    if not kept:
        model.load_state_dict(before)
    else:
        history.append({k: float(v.detach()) for k, v in terms.items()})
    if progress:
        progress(1.0)
    return model, {"energy": history, "lbfgs_kept": kept,
                   "view_weights": [round(float(x), 3) for x in vw]}


def view_scores(avatar: Avatar, cams: list[Camera], xy: np.ndarray, conf: np.ndarray,
                masks: np.ndarray, model: BodyModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per view, the naked body's mask IoU (C, T) (NaN where the view lost the person),
    and the mean and median keypoint error px (C,), (C,)."""
    with torch.no_grad():
        kp = body.keypoint_regressor()(model()).double().numpy()
    verts = avatar.posed(with_offsets=False)
    C, T = masks.shape[:2]
    iou = np.array([[silhouette.mesh_iou(verts[t], avatar.faces, cams[c], masks[c, t])
                     if masks[c, t].any() else np.nan for t in range(T)] for c in range(C)])
    err, med = reprojection_px(cams, kp, xy, conf)
    return iou, err, med
