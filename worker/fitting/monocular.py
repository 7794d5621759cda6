"""Monocular camera and body fit: one anny phenotype for the video, a pose and root translation per
frame, and a perspective camera.

Energy (seed 000 Sec. 3.2, with what we have instead of OpenPose/DensePose/POF):
- confidence-weighted Geman-McClure reprojection of anny's 23 keypoints onto MediaPipe's;
- 3D limb directions from MediaPipe's world landmarks (they settle what 2D cannot: depth
  order of limbs, which way the body faces);
- a silhouette term: every vertex projects inside the person mask (the distance transform
  of the mask's outside, sampled at the projected vertices);
- the pose prior of `worker.body.prior` and temporal smoothness of the 3D joints.
Frames are batched; the fit runs in stages: root and translation first, then everything,
then everything again with more weight on the silhouette and a smaller step.
The camera sits at the origin looking along anny's +Y; its focal length comes from the
options when given, else a 50-degree field of view is assumed (reported in metrics).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import roma
import torch

from doppel.media import Frames
from worker.body import keypoints, prior
from worker.body import model as body
from worker.body.avatar import Avatar
from worker.fitting import silhouette
from worker.fitting.model import BodyModel
from worker.fitting.motion import (
    acceleration,
    interpolate_frames,
    interpolate_rotvecs,
    keyframe_indices,
)
from worker.fitting.optimise import gmof, run_adam
from worker.perception.pose import Perception
from worker.render.camera import Camera

DEFAULT_FOV_DEG = 50.0  # along the longer image side, when nothing better is known

SIL_SIDE = 256  # silhouette maps are computed at most this large


@dataclass(frozen=True)
class FitWeights:
    """Weights of the monocular body-fit energy's terms (`fit`)."""

    kp2d: float = 1.0
    """Confidence-weighted Geman-McClure reprojection of the 23 keypoints, in squared
    sigmas (5 % of the longer image side)."""
    dir3d: float = 0.5
    """1 - cosine between the fitted limb directions and MediaPipe's world landmarks'."""
    sil: float = 0.3
    """Squared distance outside the mask of the projected vertices, in 2 % of the
    silhouette map's side."""
    cover: float = 0.1
    """Mask boundary points far from every projected vertex (Geman-McClure), same unit."""
    prior: float = 0.01
    """The pose prior (`worker.body.prior.pose_energy` of the config's solver)."""
    pheno: float = 0.05
    """Squared distance of the phenotype from the average (0.5 in every dimension)."""
    accel: float = 1.6e-4
    """Per (m/s^2)^2 of joint acceleration: 200 per squared metre of the second
    difference at 33 frames a second (200 / 33.3^4, tuned on the real GIF); in physical
    units so that a sparsely sampled walk is not frozen by the large steps between its
    samples."""
    ground: float = 0.0
    """Feet on a floor plane fitted with the body (one plane for the clip, the camera
    still): per frame where feet are seen, the squared height of the lowest seen foot
    point above the plane and of any seen foot point below it, in (5 cm)^2; 0: no
    plane."""


GROUND_SIGMA_M = 0.05  # the ground term's unit: squared heights in (5 cm)^2
FOOT_POINTS = slice(15, 23)  # anny's ankles, toes and heels among its 23 keypoints
FOOT_SEEN = 0.3  # a foot point counts as seen above this confidence (visibility x weight)


@dataclass(frozen=True)
class FitConfig:
    """The monocular fit's schedule and weights. Stage 0 fits the root alone on the
    torso's keypoints (kp2d and dir3d only); stage 1 everything; stage 2 everything again
    with `polish_weights` and a smaller step."""

    weights: FitWeights = field(default_factory=FitWeights)
    polish_weights: FitWeights = field(
        default_factory=lambda: FitWeights(sil=1.0, cover=0.6))
    """The last stage, from a pose the keypoints settled, leans on the silhouette
    (held-out IoU of the consensus shape on the real GIF 0.888 -> 0.902, on the walk
    0.816 -> 0.856): given that weight from the start, a walker seen from the side gets
    his legs swapped."""
    iters: tuple[int, int, int] = (60, 100, 60)
    """Adam steps of the three stages."""
    lr: tuple[float, float, float] = (0.03, 0.02, 0.01)
    """Adam step of the three stages (radians, metres)."""
    boundary_points: int = 160
    """Mask boundary points per frame for the cover term."""
    solver: str = "classical"
    """The pose prior (`worker.body.prior.pose_energy`): "classical" or "learned"."""
    start: str = "rest"
    """The start pose: "rest" (anny's rest pose) or "learned"
    (`worker.fitting.learned_start`, one frame's evidence -> pose)."""
    learned_root: bool = True
    """With the learned start, the root's orientation from it too (else from the torso of
    MediaPipe's world landmarks, `torso_rotation`)."""
    pheno_lr: float = 1.0
    """The phenotype's Adam step in stages 1 and 2 is the stage's `lr` times this."""
    warm_stride: int = 0
    """Warm start over time: with a stride k > 1 the full schedule first fits every k-th
    frame (the first and last included), then every frame starts from the keyframes'
    fit blended to it (`motion.interpolate_rotvecs`, translations linearly, the
    phenotype and floor shared) and runs `warm_iters` steps of stages 1 and 2; 0 or 1:
    every frame from the start pose."""
    warm_iters: tuple[int, int] = (10, 20)
    """Adam steps of stages 1 and 2 over all frames after a warm start."""
    ground_moves_root: bool = False
    """The ground term moves only the translations and the floor (the feet carried
    rigidly with the root's translation), not the pose: the legs are not bent to reach
    the floor."""


CONFIG = FitConfig()
"""The classical solver (the default): hand-built prior, rest-pose start, 220 steps."""
LEARNED = FitConfig(
    weights=FitWeights(prior=0.002, accel=1.6e-5),
    polish_weights=FitWeights(sil=1.0, cover=0.6, prior=0.002, accel=1.6e-5),
    solver="learned", start="rest", iters=(10, 40, 35), pheno_lr=5.0)
"""The learned solver: the learned prior (at a fifth of the classical weight), from the rest pose,
85 steps with the phenotype's step five times the pose's and a tenth of the classical
smoothness. Taken apart on 18 frames of the real GIF (held-out IoU of the consensus shape;
classical 0.889 in 14.9 CPU s): the learned start cost the most (0.855 from it, 0.882 from the
rest pose: after the root stage its keypoints are 33.7 px off, the rest pose's 19.4), then the
phenotype, which 85 steps at the pose's step leave short of where 220 take it (0.888 at three
times the step); the learned prior itself is not what loses (0.893 with 220 steps from the
rest pose). On all 53 frames of the GIF the classical smoothness held the short schedule back
(0.835, keypoints 12.8 px; without it 0.900, at a tenth 0.909; classical 0.902); on the walk's
80 frames a tenth gives 0.831 (classical 0.823). The start stays an option
(`start="learned"`)."""


def config_for(solver: str) -> FitConfig:
    """The fit's config for a job's `solver` option ("classical" or "learned")."""
    return {"classical": CONFIG, "learned": LEARNED}[solver]


def camera_for(frames: Frames, focal_px: float | None) -> Camera:
    """The video's camera in anny's world: at the origin, looking along +Y, Z up."""
    w, h = frames.size
    if focal_px is None:
        f = 0.5 * max(w, h) / np.tan(np.radians(DEFAULT_FOV_DEG) / 2)
    else:
        f = focal_px * frames.scale  # the option is in source pixels
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
    return Camera(K, body.ANNY_TO_CAMERA, np.zeros(3), w, h)


def torso_rotation(world: np.ndarray) -> np.ndarray:
    """(T, 3, 3): per frame the rotation taking anny's axes to camera axes that the torso of
    MediaPipe's world landmarks (T, 23, 3), anny-ordered, camera axes, shows: its left
    from the hips and shoulders, its up from hips to shoulders."""
    out = np.zeros((len(world), 3, 3))
    for i, w in enumerate(world):
        left = (w[5] + w[11]) - (w[6] + w[12])  # person's left, camera axes
        up = (w[5] + w[6]) - (w[11] + w[12])
        up = -up if up[1] > 0 else up  # camera y points down: up has negative y
        a = left / (np.linalg.norm(left) + 1e-9)
        u = up - a * (up @ a)
        u /= np.linalg.norm(u) + 1e-9
        out[i] = np.stack([a, np.cross(u, a), u], 1)  # anny X, Y, Z -> camera
    return out


def init_root(world: np.ndarray, xy: np.ndarray, cam: Camera, torso_m: float,
              hip_rest: np.ndarray, root_cam: np.ndarray | None = None,
              ) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame root rotation vectors (T, 3) and translations (T, 3) in anny's world, from
    MediaPipe's world landmarks (which way the torso faces, `torso_rotation`, unless
    root_cam (T, 3, 3) gives the root's rotation in camera axes) and the 2D torso length
    (how far away it is). hip_rest: (3,) the hips' midpoint at rest, anny world."""
    T = len(world)
    R_cam = torso_rotation(world) if root_cam is None else root_cam
    rv = roma.rotmat_to_rotvec(torch.tensor(body.ANNY_TO_CAMERA.T @ R_cam)).numpy()
    tr = np.zeros((T, 3))
    f = cam.K[0, 0]
    depth = np.zeros(T)
    for i in range(T):
        sho = (xy[i, 5] + xy[i, 6]) / 2
        hip = (xy[i, 11] + xy[i, 12]) / 2
        depth[i] = f * torso_m / max(np.linalg.norm(sho - hip), 1.0)
    # a torso seen end-on or mislabelled gives an absurd depth: keep each frame's depth
    # within a factor 1.5 of the video's median
    med = np.median(depth)
    depth = np.clip(depth, med / 1.5, med * 1.5)
    for i in range(T):
        R = roma.rotvec_to_rotmat(torch.tensor(rv[i])).numpy()
        hip = (xy[i, 11] + xy[i, 12]) / 2
        z = depth[i]
        c = np.array([(hip[0] - cam.K[0, 2]) * z / f, (hip[1] - cam.K[1, 2]) * z / f, z])
        tr[i] = body.ANNY_TO_CAMERA.T @ c - R @ hip_rest
    return rv, tr


@dataclass
class FitProblem:
    """One person's body fit, set up but not run: the model, its energy and its stages.

    energy(stage) -> (total, terms), stage 0 the root alone, 1 everything, 2 the polish;
    plan: `run_adam`'s (stage, steps, parameter groups, learning rate) per stage; info: what
    `fit` returns beside the model (torso_m, flips, targets); subset: the vertices the
    energy skins from stage 1 on (stage 0 skins only the keypoints' support); posed: after
    each energy call of stage 1 or 2, "vertices" (T, S, 3) metres of the subset as posed
    there (with their gradients), for terms between people."""

    model: BodyModel
    energy: Callable[[int], tuple[torch.Tensor, dict]]
    plan: list[tuple[int, int, list[dict], float]]
    info: dict
    subset: body.VertexSubset
    posed: dict[str, torch.Tensor]
    floor: torch.Tensor | None = None
    """The floor plane (3,): tilts a, b and height d of the plane n . p = d with n along
    (a, b, 1), anny's world, metres; None without the ground term."""


def fit(frames: Frames, per: Perception, used: np.ndarray, cam: Camera,
        config: FitConfig = CONFIG, progress: Callable[[float], None] | None = None,
        ) -> tuple[BodyModel, dict]:
    """Fit the body to the used frames (left and right swapped where MediaPipe took the
    back for the front, `keypoints.facing_flips`). Returns the fitted model and a dict:
    energy terms per stage, torso_m, flips (T,) bool, targets (keypoints (T, 23, 2) px,
    confidences (T, 23)). used: (T,) indices of the fitted frames among the sampled."""
    k = config.warm_stride
    T = len(used)
    if k <= 1 or T < 3 * k:
        prob = fit_problem(frames, per, used, cam, config)
        history = run_adam(prob.plan, prob.energy, progress)
        return prob.model, {"energy": history} | prob.info
    keys = keyframe_indices(T, -(-(T - 1) // k) + 1)
    first = fit_problem(frames, per, used[keys], cam, replace(config, warm_stride=0))
    cost = [len(keys) * sum(n for _, n, _, _ in first.plan), T * sum(config.warm_iters)]
    share = cost[0] / sum(cost)
    history = run_adam(first.plan, first.energy,
                       progress and (lambda f: progress(share * f)))
    prob = fit_problem(frames, per, used, cam, config)
    warm_start(prob, first, keys)
    plan = [(stage, n, params, lr) for (stage, _, params, lr), n
            in zip(prob.plan[1:], config.warm_iters, strict=True)]
    history = history[:1] + run_adam(plan, prob.energy,
                                     progress and (lambda f: progress(share + (1 - share) * f)))
    return prob.model, {"energy": history, "warm_keyframes": int(len(keys))} | prob.info


def warm_start(prob: FitProblem, first: FitProblem, keys: np.ndarray) -> None:
    """Set `prob`'s pose, root, translation, phenotype and floor to those of `first`, a fit
    of the keyframes keys (K,) (indices among prob's frames), blended between them."""
    T, src, dst = prob.model.frames, first.model, prob.model
    with torch.no_grad():
        dst.rv.copy_(torch.tensor(interpolate_rotvecs(src.rv.numpy(), keys, T)))
        dst.root.copy_(torch.tensor(interpolate_rotvecs(src.root.numpy(), keys, T)))
        dst.transl.copy_(torch.tensor(interpolate_frames(src.transl.numpy(), keys, T)))
        dst.pheno.copy_(src.pheno)
        if prob.floor is not None and first.floor is not None:
            prob.floor.copy_(first.floor)


def fit_problem(frames: Frames, per: Perception, used: np.ndarray, cam: Camera,
                config: FitConfig = CONFIG) -> FitProblem:
    """`fit`'s model, energy and stages for the used frames, not run (the multi_person job
    sums several people's energies in one optimisation, `worker.fitting.people`)."""
    torch.manual_seed(0)
    iters, lrs = config.iters, config.lr
    times = torch.tensor(frames.times_s[used], dtype=torch.float32)
    flips = keypoints.facing_flips(per.world[used])
    lm, wl = keypoints.unflip(per.landmarks[used], per.world[used], flips)
    xy_np, conf_np = keypoints.targets(lm)
    world_np = keypoints.world_targets(wl)
    T = len(used)
    w, h = frames.size
    reg = body.keypoint_regressor()
    m = body.model()
    with torch.no_grad():
        rest = m(pose_parameters=torch.eye(4).repeat(1, len(m.bone_labels), 1, 1))
        kp_rest = reg(rest)[0].numpy()
    torso_m = float(np.linalg.norm((kp_rest[5] + kp_rest[6]) / 2 - (kp_rest[11] + kp_rest[12]) / 2))
    start_rv, start_root = None, None
    if config.start == "learned":
        from worker.fitting.learned_start.model import load_default

        start_rv, start_root = load_default().predict(xy_np, conf_np, world_np)
    root_rv, transl = init_root(world_np, xy_np, cam, torso_m,
                                (kp_rest[11] + kp_rest[12]) / 2,
                                start_root if config.learned_root else None)
    model = BodyModel(T, root_rv, transl)
    if start_rv is not None:
        with torch.no_grad():
            model.rv.copy_(torch.tensor(start_rv))

    xy = torch.tensor(xy_np)
    conf = torch.tensor(conf_np)
    world = torch.tensor(world_np)
    sigma = 0.05 * max(w, h)
    seg = torch.tensor(keypoints.SEGMENTS)
    s = min(1.0, SIL_SIDE / max(w, h))
    dist = torch.tensor(np.stack([
        silhouette.outside_distance(silhouette.resize_mask(per.masks[i], s)) for i in used]))
    bnd, bnd_ok = silhouette.boundary_samples(per.masks, used, s, config.boundary_points)
    pose_prior = prior.pose_energy(config.solver)
    R_cam = torch.tensor(cam.R, dtype=torch.float32)
    subset = body.vertex_subset(torch.arange(0, m.template_vertices.shape[-2], 5))
    kp_only = body.vertex_subset(torch.zeros(0, dtype=torch.int64))  # stage 0's
    torso = torch.tensor([5, 6, 11, 12])
    posed: dict[str, torch.Tensor] = {}

    # the targets' constant parts: torso-only confidences for stage 0, MediaPipe's limb
    # directions and their confidences
    conf_torso = conf * torch.isin(torch.arange(23), torso)
    floor = None
    use_floor = config.weights.ground > 0 or config.polish_weights.ground > 0
    if use_floor:
        # the floor starts level under the start pose's lowest foot point (median frame)
        R0 = roma.rotvec_to_rotmat(torch.tensor(root_rv)).numpy()
        feet0 = np.einsum("tij,pj->tpi", R0, kp_rest[FOOT_POINTS]) + transl[:, None]
        floor = torch.nn.Parameter(torch.tensor(
            [0.0, 0.0, float(np.median(feet0[..., 2].min(1)))], dtype=torch.float32))
    foot_seen = conf[:, FOOT_POINTS] > FOOT_SEEN
    feet_frames = foot_seen.any(1)
    d_mp = world[:, seg[:, 1]] - world[:, seg[:, 0]]
    cseg = conf[:, seg[:, 0]] * conf[:, seg[:, 1]]

    def energy(stage: int) -> tuple[torch.Tensor, dict]:
        # stage 0 has keypoint terms only: it skins only their support (a quarter of the
        # vertices)
        sub = subset if stage else kp_only
        out = model.forward_subset(sub)
        posed["vertices"] = out["vertices"]
        kp = sub.keypoints(out["vertices"])
        uv, _ = cam.project_torch(kp)
        r2 = ((uv - xy) ** 2).sum(-1)
        c = conf if stage else conf_torso
        e2d = (c * gmof(r2, sigma)).sum() / (c.sum() + 1e-6) / sigma**2
        # 3D limb directions, compared in camera axes (MediaPipe world ~ camera axes)
        kc = kp @ R_cam.T
        d_fit = kc[:, seg[:, 1]] - kc[:, seg[:, 0]]
        cs = torch.nn.functional.cosine_similarity(d_fit, d_mp, dim=-1)
        e3d = (cseg * (1 - cs)).sum() / (cseg.sum() + 1e-6)
        terms = {"kp2d": e2d, "dir3d": e3d}
        W = config.polish_weights if stage == 2 else config.weights
        total = W.kp2d * e2d + W.dir3d * e3d
        if stage:
            v = out["vertices"][:, subset.surface]
            pv, _ = cam.project_torch(v)
            d = silhouette.sample(dist, pv * s)
            esil = (d**2).mean() / (SIL_SIDE * 0.02) ** 2
            # the mask's boundary is covered: each boundary point near some vertex
            cand = pv[:, ::2] * s
            nn = nearest(bnd, cand)  # grads flow through the gather below
            near = (torch.gather(cand, 1, nn[..., None].expand(-1, -1, 2)) - bnd).norm(dim=-1)
            ecov = (bnd_ok * gmof(near**2, 0.05 * SIL_SIDE)).sum() / bnd_ok.sum() / (
                SIL_SIDE * 0.02) ** 2
            eprior = pose_prior(model.rv)
            j = out["bone_poses"][:, :, :3, 3]
            eacc = (acceleration(j, times) ** 2).sum(-1).mean() if T > 2 else j.sum() * 0
            epheno = ((model.phenotype() - 0.5) ** 2).sum()
            terms |= {"sil": esil, "cover": ecov, "prior": eprior, "accel": eacc,
                      "pheno": epheno}
            total = total + W.sil * esil + W.cover * ecov + W.prior * eprior \
                + W.accel * eacc + W.pheno * epheno
            if floor is not None and feet_frames.any():
                feet = kp[:, FOOT_POINTS]
                if config.ground_moves_root:
                    feet = feet.detach() + (model.transl - model.transl.detach())[:, None]
                eg = ground_energy(feet, foot_seen, floor)
                terms["ground"] = eg
                total = total + W.ground * eg
        return total, terms

    def everything(lr: float) -> list[dict]:
        body_params = [model.rv, model.root, model.transl] + ([floor] if use_floor else [])
        return [{"params": body_params},
                {"params": [model.pheno], "lr": lr * config.pheno_lr}]

    plan = [(0, iters[0], [{"params": [model.root, model.transl]}], lrs[0]),
            (1, iters[1], everything(lrs[1]), lrs[1]),
            (2, iters[2], everything(lrs[2]), lrs[2])]
    return FitProblem(model, energy, plan, {"torso_m": torso_m, "flips": flips,
                                             "targets": (xy_np, conf_np)}, subset, posed,
                      floor)


def ground_energy(feet: torch.Tensor, seen: torch.Tensor, floor: torch.Tensor
                  ) -> torch.Tensor:
    """Feet on the floor: per frame with a seen foot point, the squared height of the
    lowest seen one above the plane (a foot stands on it) plus the squared depth of every
    seen one below it, in `GROUND_SIGMA_M` squared, averaged over those frames.
    feet: (T, P, 3) metres, anny's world; seen: (T, P) bool; floor: (3,) as
    `FitProblem.floor`."""
    n = torch.cat([floor[:2], torch.ones(1)])
    n = n / n.norm()
    h = feet @ n - floor[2]  # (T, P) metres above the plane
    frames = seen.any(1)
    lowest = torch.where(seen, h, torch.full_like(h, 1e3)).min(1).values[frames]
    below = (torch.relu(-h) ** 2 * seen).sum(1)[frames]
    return (lowest**2 + below).mean() / GROUND_SIGMA_M**2


def nearest(points: torch.Tensor, cand: torch.Tensor) -> torch.Tensor:
    """(T, N) int64: per frame the index of the candidate (T, M, 2) nearest each point
    (T, N, 2); a k-d tree per frame (`torch.cdist` then argmin took 0.1 s a call on 53
    frames of the real GIF; this a tenth of that; an unbalanced, uncompacted tree builds
    faster and finds the same nearest points: 25 -> 18 ms a call)."""
    from scipy.spatial import cKDTree

    p, c = points.detach().numpy(), cand.detach().numpy()
    return torch.from_numpy(np.stack([
        cKDTree(c[t], balanced_tree=False, compact_nodes=False).query(p[t])[1]
        for t in range(len(p))]))


def frame_metrics(avatar: Avatar, per: Perception, model: BodyModel, cam: Camera,
                  xy: np.ndarray, conf: np.ndarray) -> dict:
    """Per-frame keypoint error (px, visible points) and naked-body mask IoU.
    xy, conf: (T, 23, 2) px and (T, 23) keypoint targets of the used frames (`fit`'s)."""
    with torch.no_grad():
        kp = body.keypoint_regressor()(model())
        uv, _ = cam.project_torch(kp)
    err = np.linalg.norm(uv.numpy() - xy, axis=-1)
    vis = conf > 0.5 * keypoints.WEIGHTS[None]
    per_frame = [float(err[t][vis[t]].mean()) if vis[t].any() else float("nan")
                 for t in range(len(err))]
    verts = avatar.posed(with_offsets=False)
    ious = [silhouette.mesh_iou(verts[t], avatar.faces, cam, per.masks[avatar.sample_indices[t]])
            for t in range(len(verts))]
    return {"keypoint_error_px": per_frame, "mask_iou": ious}
