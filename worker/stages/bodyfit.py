"""Camera and body fit: one anny phenotype for the video, a pose and root translation per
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

import numpy as np
import roma
import torch

from doppel.media import Frames
from worker.body import keypoints, prior
from worker.body import model as body
from worker.body.avatar import Avatar
from worker.context import JobContext
from worker.fitting import silhouette
from worker.render.camera import Camera
from worker.stages.perception import Perception

DEFAULT_FOV_DEG = 50.0  # along the longer image side, when nothing better is known
SIL_SIDE = 256  # silhouette maps are computed at most this large
# Smoothness: weight per (m/s^2)^2 of joint acceleration: 200 per squared metre of the
# second difference at 33 frames a second (200 / 33.3^4, tuned on the real GIF); in
# physical units so that a
# sparsely sampled walk is not frozen by the large steps between its samples.
ACCEL_WEIGHT = 1.6e-4
# Weights of the other energy terms (see `fit`); the stage-0 fit uses kp2d and dir3d only.
WEIGHTS = {"kp2d": 1.0, "dir3d": 0.5, "sil": 0.3, "cover": 0.1, "prior": 0.01, "pheno": 0.05}
# The last stage, from a pose the keypoints settled, leans on the silhouette with a smaller
# step (held-out IoU of the consensus shape on the real GIF 0.888 -> 0.902, on the walk
# 0.816 -> 0.856): given that weight from the start, a walker seen from the side gets
# his legs swapped.
POLISH_WEIGHTS = WEIGHTS | {"sil": 1.0, "cover": 0.6}
ITERS = (60, 100, 60)  # Adam steps of the three stages
POLISH_LR = 0.01  # the last stage's step (radians, metres); 0.03 and 0.02 before it


def acceleration(joints, times_s):
    """Second derivative of joint positions over unevenly spaced samples.

    joints: (T, J, 3) metres (numpy or torch); times_s: (T,) seconds, increasing.
    Returns (T - 2, J, 3) m/s^2 (empty when T < 3)."""
    t = times_s
    dt = t[1:] - t[:-1]
    v = (joints[1:] - joints[:-1]) / dt[:, None, None]
    return 2 * (v[1:] - v[:-1]) / (t[2:] - t[:-2])[:, None, None]


def camera_for(frames: Frames, focal_px: float | None) -> Camera:
    """The video's camera in anny's world: at the origin, looking along +Y, Z up."""
    w, h = frames.size
    if focal_px is None:
        f = 0.5 * max(w, h) / np.tan(np.radians(DEFAULT_FOV_DEG) / 2)
    else:
        f = focal_px * frames.scale  # the option is in source pixels
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
    return Camera(K, body.ANNY_TO_CAMERA, np.zeros(3), w, h)


def init_root(world: np.ndarray, xy: np.ndarray, cam: Camera, torso_m: float,
              hip_rest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame root rotation vectors (T, 3) and translations (T, 3) in anny's world, from
    MediaPipe's world landmarks (which way the torso faces) and the 2D torso length
    (how far away it is). hip_rest: (3,) the hips' midpoint at rest, anny world."""
    T = len(world)
    rv = np.zeros((T, 3))
    tr = np.zeros((T, 3))
    f = cam.K[0, 0]
    depth = np.zeros(T)
    for i in range(T):
        w = world[i]
        left = (w[5] + w[11]) - (w[6] + w[12])  # person's left, camera axes
        up = (w[5] + w[6]) - (w[11] + w[12])
        up = -up if up[1] > 0 else up  # camera y points down: up has negative y
        a = left / (np.linalg.norm(left) + 1e-9)
        u = up - a * (up @ a)
        u /= np.linalg.norm(u) + 1e-9
        R_cam = np.stack([a, np.cross(u, a), u], 1)  # anny X, Y, Z -> camera
        rv[i] = roma.rotmat_to_rotvec(torch.tensor(body.ANNY_TO_CAMERA.T @ R_cam)).numpy()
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


def gmof(r2: torch.Tensor, sigma: float) -> torch.Tensor:
    """Geman-McClure robust penalty of squared residuals."""
    s2 = sigma**2
    return s2 * r2 / (s2 + r2)


class BodyModel(torch.nn.Module):
    """anny with per-frame pose (fitted bones), root rotation and translation, and one
    phenotype; `forward()` returns anny's output dict for all frames."""

    def __init__(self, frames: int, root_rv: np.ndarray, transl: np.ndarray) -> None:
        super().__init__()
        self.m = body.model()
        self.idx = [self.m.bone_labels.index(b) for b in body.FIT_BONES[1:]]
        self.rv = torch.nn.Parameter(torch.zeros(frames, len(self.idx), 3))
        self.root = torch.nn.Parameter(torch.tensor(root_rv, dtype=torch.float32))
        self.transl = torch.nn.Parameter(torch.tensor(transl, dtype=torch.float32))
        self.pheno = torch.nn.Parameter(torch.zeros(6))  # logits; sigmoid(0) = 0.5
        self.frames = frames

    def phenotype(self) -> torch.Tensor:
        return torch.sigmoid(self.pheno)

    def pose_parameters(self) -> torch.Tensor:
        P = torch.eye(4).repeat(self.frames, len(self.m.bone_labels), 1, 1)
        P[:, self.idx, :3, :3] = roma.rotvec_to_rotmat(self.rv)
        P[:, 0, :3, :3] = roma.rotvec_to_rotmat(self.root)
        P[:, 0, :3, 3] = self.transl
        return P

    def forward(self) -> dict[str, torch.Tensor]:
        # one phenotype for all frames: anny builds the rest model once and skins it T times
        return self.m(pose_parameters=self.pose_parameters(),
                      phenotype_kwargs=self.phenotype()[None])

    def forward_subset(self, subset: body.VertexSubset) -> dict[str, torch.Tensor]:
        """Like `forward` but skinning only `subset.ids` ("vertices": (T, S, 3))."""
        return body.pose_subset(self.pose_parameters(), self.phenotype(), subset.ids)


def fit(frames: Frames, per: Perception, used: np.ndarray, cam: Camera,
        iters: tuple[int, int, int] | None = None, progress=None) -> tuple[BodyModel, dict]:
    """Fit the body to the used frames (left and right swapped where MediaPipe took the
    back for the front, `keypoints.facing_flips`). Returns the fitted model and a dict:
    energy terms per stage, torso_m, flips (T,) bool, targets (keypoints (T, 23, 2) px,
    confidences (T, 23))."""
    torch.manual_seed(0)
    iters = iters or ITERS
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
    root_rv, transl = init_root(world_np, xy_np, cam, torso_m,
                                (kp_rest[11] + kp_rest[12]) / 2)
    model = BodyModel(T, root_rv, transl)

    xy = torch.tensor(xy_np)
    conf = torch.tensor(conf_np)
    world = torch.tensor(world_np)
    sigma = 0.05 * max(w, h)
    seg = torch.tensor(keypoints.SEGMENTS)
    s = min(1.0, SIL_SIDE / max(w, h))
    dist = torch.tensor(np.stack([
        silhouette.outside_distance(cv2_resize(per.masks[i], s)) for i in used]))
    bnd, bnd_ok = boundary_samples(per.masks, used, s)
    limits, pull = (torch.tensor(a) for a in prior.bone_rules(list(body.FIT_BONES[1:])))
    R_cam = torch.tensor(cam.R, dtype=torch.float32)
    subset = body.vertex_subset(torch.arange(0, m.template_vertices.shape[-2], 5))
    torso = torch.tensor([5, 6, 11, 12])
    history = []

    # the targets' constant parts: torso-only confidences for stage 0, MediaPipe's limb
    # directions and their confidences
    conf_torso = conf * torch.isin(torch.arange(23), torso)
    d_mp = world[:, seg[:, 1]] - world[:, seg[:, 0]]
    cseg = conf[:, seg[:, 0]] * conf[:, seg[:, 1]]

    def energy(stage: int) -> tuple[torch.Tensor, dict]:
        out = model.forward_subset(subset)
        kp = subset.keypoints(out["vertices"])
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
        W = POLISH_WEIGHTS if stage == 2 else WEIGHTS
        total = W["kp2d"] * e2d + W["dir3d"] * e3d
        if stage:
            v = out["vertices"][:, subset.surface]
            pv, _ = cam.project_torch(v)
            d = silhouette.sample(dist, pv * s)
            esil = (d**2).mean() / (SIL_SIDE * 0.02) ** 2
            # the mask's boundary is covered: each boundary point near some vertex
            cand = pv[:, ::2] * s
            with torch.no_grad():  # the nearest vertex per boundary point; grads via gather
                nn = torch.cdist(bnd, cand).argmin(-1)
            near = (torch.gather(cand, 1, nn[..., None].expand(-1, -1, 2)) - bnd).norm(dim=-1)
            ecov = (bnd_ok * gmof(near**2, 0.05 * SIL_SIDE)).sum() / bnd_ok.sum() / (
                SIL_SIDE * 0.02) ** 2
            eprior = prior.pose_prior(model.rv, limits, pull)
            j = out["bone_poses"][:, :, :3, 3]
            eacc = (acceleration(j, times) ** 2).sum(-1).mean() if T > 2 else j.sum() * 0
            epheno = ((model.phenotype() - 0.5) ** 2).sum()
            terms |= {"sil": esil, "cover": ecov, "prior": eprior, "accel": eacc,
                      "pheno": epheno}
            total = total + W["sil"] * esil + W["cover"] * ecov + W["prior"] * eprior \
                + ACCEL_WEIGHT * eacc + W["pheno"] * epheno
        return total, terms

    plan = [(0, iters[0], [model.root, model.transl], 0.03),
            (1, iters[1], list(model.parameters()), 0.02),
            (2, iters[2], list(model.parameters()), POLISH_LR)]
    history += run_adam(plan, energy, progress)
    return model, {"energy": history, "torso_m": torso_m, "flips": flips,
                   "targets": (xy_np, conf_np)}


def run_adam(plan, energy, progress=None, total_steps: int | None = None,
             ) -> list[dict[str, float]]:
    """Minimise `energy(stage) -> (loss, terms)` with Adam, stage by stage.

    plan: (stage, steps, parameters, learning rate) per stage, in order; progress(f) gets
    the share of `total_steps` done (default: the plan's steps). Returns each stage's last
    energy terms."""
    history = []
    done, n_total = 0, total_steps or sum(p[1] for p in plan)
    for stage, n, params, lr in plan:
        opt = torch.optim.Adam(params, lr=lr)
        for _ in range(n):
            opt.zero_grad()
            loss, terms = energy(stage)
            loss.backward()
            opt.step()
            done += 1
            if progress:
                progress(done / n_total)
        history.append({k: float(v.detach()) for k, v in terms.items()})
    return history


def boundary_samples(masks: np.ndarray, used: np.ndarray, s: float, n: int = 160
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """Up to n boundary pixels of each used mask at scale s: (T, n, 2) and validity (T, n)."""
    rng = np.random.default_rng(0)
    pts = np.zeros((len(used), n, 2), np.float32)
    ok = np.zeros((len(used), n), np.float32)
    for i, f in enumerate(used):
        b = silhouette.boundary_pixels(cv2_resize(masks[f], s))
        if len(b):
            pick = rng.choice(len(b), size=min(n, len(b)), replace=False)
            pts[i, : len(pick)] = b[pick]
            ok[i, : len(pick)] = 1.0
    return torch.tensor(pts), torch.tensor(ok)


def cv2_resize(mask: np.ndarray, s: float) -> np.ndarray:
    import cv2

    if s >= 1.0:
        return mask
    h, w = mask.shape
    return cv2.resize(mask, (round(w * s), round(h * s)), interpolation=cv2.INTER_NEAREST)


def to_avatar(model: BodyModel, frames: Frames, used: np.ndarray, cam: Camera) -> Avatar:
    m = model.m
    with torch.no_grad():
        out = model()
    return Avatar(
        rest_vertices=out["rest_vertices"][0].numpy().astype(np.float32),
        offsets=np.zeros_like(out["rest_vertices"][0].numpy(), dtype=np.float32),
        faces=m.faces.numpy().astype(np.int64),
        uv=m.texture_coordinates.numpy().astype(np.float32),
        face_uv=m.face_texture_coordinate_indices.numpy().astype(np.int64),
        skin_indices=m.vertex_bone_indices.numpy().astype(np.int64),
        skin_weights=m.vertex_bone_weights.numpy().astype(np.float32),
        bone_labels=list(m.bone_labels),
        bone_parents=np.asarray(m.bone_parents, np.int64),
        rest_bone_poses=out["rest_bone_poses"][0].double().numpy(),
        bone_poses=out["bone_poses"].double().numpy(),
        camera=cam,
        frame_indices=frames.indices[used].astype(np.int64),
        sample_indices=np.asarray(used, np.int64),
        fps=float(frames.fps),
        phenotype=model.phenotype().detach().numpy().astype(np.float32),
    )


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


def jitter_mm(avatar: Avatar, times_s: np.ndarray, fps: float) -> float:
    """Mean joint speed change between frames at the video's own rate (mm/frame):
    |J(t+1) - 2J(t) + J(t-1)| with the acceleration of the used (possibly sparse)
    samples scaled to one source frame step. times_s: (T,) seconds of the used frames."""
    j = avatar.bone_poses[:, :, :3, 3]
    if len(j) < 3:
        return 0.0
    a = np.linalg.norm(acceleration(j, np.asarray(times_s, np.float64)), axis=-1)
    return float(a.mean() / fps**2 * 1000)


def run(ctx: JobContext) -> None:
    frames: Frames = ctx.data["frames"]
    per: Perception = ctx.data["perception"]
    used = np.flatnonzero(per.found)
    cam = camera_for(frames, getattr(ctx.options, "focal_length_px", None))
    model, info = fit(frames, per, used, cam, progress=lambda f: ctx.progress(0.95 * f))
    avatar = to_avatar(model, frames, used, cam)
    fm = frame_metrics(avatar, per, model, cam, *info["targets"])
    ctx.progress(1.0)
    ctx.data["avatar"] = avatar
    ctx.data["fit_model"] = model
    err = np.array(fm["keypoint_error_px"])
    ctx.metrics["body_fit"] = {
        "frames_used": int(len(used)),
        "frames_turned_back": int(info["flips"].sum()),
        "frames_dropped": int(len(per.found) - len(used)),
        "focal_px": float(cam.K[0, 0]),
        "focal_source": "options" if getattr(ctx.options, "focal_length_px", None)
        else f"assumed {DEFAULT_FOV_DEG:.0f} deg field of view",
        "keypoint_error_px_mean": float(np.nanmean(err)),
        "keypoint_error_px_p90": float(np.nanpercentile(err, 90)),
        "naked_mask_iou_mean": float(np.mean(fm["mask_iou"])),
        "phenotype": dict(zip(("gender", "age", "muscle", "weight", "height", "proportions"),
                              avatar.phenotype.round(3).tolist(), strict=True)),
        "joint_jitter_mm_per_frame": jitter_mm(avatar, frames.times_s[used],
                                                frames.source_fps),
        "energy": info["energy"],
        "per_frame": fm,
    }
