"""Fitting the full-body anny model's hand to a hand video or photos (`fit_hand`).

The hand is the default rig's own (bones "finger1-1.R" ... "finger5-3.R", the thumb being
finger 1), so the parts fusion writes the result straight into the body. Per frame the
fingers' 15 bones get rotations (anny's "local-ref" convention, as `pose_parameters`
takes them) and the hand one similarity into the camera's world: the body in its zero pose
with those fingers, moved so its wrist lands where the video saw it,

    X_t = scale * R_t @ (x - w_t) + p_t,

x a vertex of the body with the fingers posed, w_t its wrist joint, R_t (3, 3) and p_t (3,)
metres the hand's rotation and wrist position in the camera's world. One `scale` (the
hand's size relative to the body's hand of that phenotype) and one set of rest-pose
`offsets` on the hand region's vertices hold for all frames.

Monocular images fix a hand's size only together with its distance, so the scale stays 1:
the hand of the body phenotype given (or of the mean phenotype). With
`FitConfig.scale_from_landmarks` it comes from MediaPipe's metric world landmarks instead,
a size MediaPipe learned, which on the bench's hands came out 10 to 38 % too large.

Energy (Adam, staged as `worker.fitting.optimise.run_adam` runs it): 2D landmarks
(Geman-McClure; each landmark tied to a calibrated anchor on its bone,
`LANDMARK_OFFSETS_M`, since MediaPipe's joints are not anny's bone heads), MediaPipe's 3D
bone directions, the hand silhouette both ways (model vertices outside the mask by their
distance to it; the mask's boundary covered by the model's vertices), a small prior and
temporal smoothness on the finger rotations; the offsets add a Laplacian smoothness and a
size penalty.

World and camera: anny's axes (metres, Z up); `camera` maps them to pixels. Without one,
the monocular job's default camera (`worker.fitting.monocular.camera_for`) is used.

Use (a hand video; photos: `detect_hand(images, static=True)`, one call per photo size):

    det = detect_hand(frames.images, side="R")       # raises no_hand
    fit = fit_hand(frames.images, det, phenotype=body_avatar.phenotype)
    patch = worker.texture.hand.bake_hand_texture(fit, frames.images, size=1024)
    # into the body: the fingers' pose parameters fit.finger_rotations[t] (fit.bone_labels),
    # the rest hand's vertices fit.vertex_ids moved by fit.offsets (scaled about the wrist
    # by fit.scale), patch.texture where patch.weight > 0
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import roma
import scipy.sparse as sp
import torch

from worker.body import model as body
from worker.fitting import silhouette
from worker.fitting.optimise import gmof, run_adam
from worker.perception.hands import BONES, HandDetection, beyond_wrist, hand_masks
from worker.render.camera import Camera

FINGERS = tuple(f"finger{f}-{k}" for f in range(1, 6) for k in range(1, 4))
# each MediaPipe landmark's anny joint: a bone's head, or "tipN", finger N's tip vertex
LANDMARK_JOINTS = ("wrist",) + tuple(
    j for f in range(1, 6) for j in (f"finger{f}-1", f"finger{f}-2", f"finger{f}-3",
                                     f"tip{f}"))
# Where MediaPipe puts each landmark relative to its anchor on anny's right hand (mm, rest
# axes; mirrored in x for the left): `worker.bench.hands.calibrate_landmarks` on rendered
# clips of default subjects 1-3, fingers straight and curled 30 and 55 degrees. Bone heads
# lie inside the finger, MediaPipe's joints nearer its surface; the thumb's CMC sits 15 mm
# further out than anny's thumb root.
LANDMARK_OFFSETS_M = 0.001 * np.array([
    [-7.2, -6.9, -9.0],
    [14.5, -2.0, -6.1],
    [1.7, -8.0, -5.2],
    [-1.6, 2.0, -2.8],
    [-2.8, 7.5, 2.6],
    [3.6, 4.7, -2.4],
    [2.4, -1.4, -4.0],
    [2.3, -1.4, -3.3],
    [-1.2, 5.3, 3.9],
    [6.0, 1.7, -4.2],
    [3.9, -3.3, -2.6],
    [4.6, -1.7, -2.6],
    [5.0, 3.6, 3.7],
    [6.0, 0.3, -6.8],
    [3.9, -5.5, -5.0],
    [4.2, -4.6, -4.0],
    [6.7, 0.3, 4.7],
    [5.2, -3.5, -5.4],
    [2.0, -7.5, -4.2],
    [1.4, -8.3, -2.2],
    [2.1, -6.1, 4.9]])
WRIST_RING_M = 0.05  # forearm vertices within this of the wrist join the fit (silhouette)
SIL_SIDE = 384  # pixels: the longer side the silhouette maps are kept at
BOUNDARY_POINTS = 200  # mask boundary samples per frame


@dataclass(frozen=True)
class FitConfig:
    """Steps and learning rates of the stages (0 rigid, 1 + fingers, 2 + silhouette,
    3 + offsets), and the energy weights."""

    iters: tuple[int, int, int, int] = (150, 250, 200, 200)
    lr: tuple[float, float, float, float] = (0.03, 0.02, 0.01, 0.002)
    kp2d: float = 1.0
    kp2d_sil: float = 1.0  # the landmarks' weight once the silhouette joins (stages 2, 3)
    dir3d: float = 0.3
    sil: float = 0.5
    cover: float = 0.5
    finger_prior: float = 0.02
    smooth: float = 0.05
    offset_laplacian: float = 200.0
    offset_size: float = 20.0
    offsets: bool = True
    # the scale from MediaPipe's world landmarks (when no phenotype is given); off: on the
    # bench's four hand clips it gave 0.98-1.23 where 0.89 was right (P2S 5-12 mm against
    # 3.2 mm for the mean phenotype's own hand)
    scale_from_landmarks: bool = False


CONFIG = FitConfig()


@dataclass
class HandFit:
    """A fitted hand, T frames (the frames where the hand was found).

    side: "L" / "R". frames: (T,) int64 indices into the frames given to `fit_hand`.
    bone_labels: the 15 finger bones, full-body rig names ("finger2-1.R", ...).
    finger_rotations: (T, 15, 3, 3) float32, each bone's "local-ref" rotation (anny's
        `pose_parameters[:, bone, :3, :3]`; identity is the rest hand).
    wrist_rotation: (T, 3, 3) float32, the wrist bone's orientation in the camera's world
        (its rotation matrix there: R_t @ the zero-pose body's wrist orientation).
    hand_rotation: (T, 3, 3) float32 R_t; wrist_position: (T, 3) float32 metres p_t.
    scale: the hand's size relative to the body's hand (1 = the phenotype's own).
    phenotype: (6,) float32, the body phenotype the hand was fitted on.
    vertex_ids: (S,) int64, the hand region's vertices in the full-body mesh
        (anny's face segmentation "hand.L" / "hand.R").
    offsets: (S, 3) float32 metres, rest-pose offsets of those vertices (body axes,
        before scaling).
    vertices: (T, S, 3) float32 metres, the fitted hand in the camera's world.
    keypoints: (T, 21, 2) float32 px, the model's landmarks projected.
    reprojection_px: (T,) float32, mean distance of model to detected landmarks, px.
    mask_iou: (T,) float32, IoU of the fitted hand's silhouette (beyond the wrist line)
        with the hand mask.
    masks: (T, H, W) uint8 the hand masks fitted to (1 on the hand, cut at the wrist).
    camera: the camera the fit projects with. energy: each stage's last energy terms.
    The texture patch is `worker.texture.hand.bake_hand_texture(fit, frames)`.
    """

    side: str
    frames: np.ndarray
    bone_labels: list[str]
    finger_rotations: np.ndarray
    wrist_rotation: np.ndarray
    hand_rotation: np.ndarray
    wrist_position: np.ndarray
    scale: float
    phenotype: np.ndarray
    vertex_ids: np.ndarray
    offsets: np.ndarray
    vertices: np.ndarray
    keypoints: np.ndarray
    reprojection_px: np.ndarray
    mask_iou: np.ndarray
    masks: np.ndarray
    camera: Camera
    energy: list[dict[str, float]]

    def pose_parameters(self, t: int) -> np.ndarray:
        """(B, 4, 4) float32 anny pose parameters of the whole body with frame t's fingers
        (every other bone at identity)."""
        m = body.model()
        P = np.tile(np.eye(4, dtype=np.float32), (len(m.bone_labels), 1, 1))
        for k, name in enumerate(self.bone_labels):
            P[m.bone_labels.index(name), :3, :3] = self.finger_rotations[t, k]
        return P


@functools.lru_cache(maxsize=2)
def hand_face_rows(side: str) -> np.ndarray:
    """(F,) int64 indices of the full-body mesh's faces in the hand region (anny's face
    segmentation "hand.L" / "hand.R")."""
    from anny.face_segmentation import get_face_segmentation_mask

    sel = get_face_segmentation_mask(body.model(), [f"hand.{side}"]).cpu().numpy()
    return np.flatnonzero(sel.astype(bool)).astype(np.int64)


def hand_region(side: str) -> tuple[np.ndarray, np.ndarray]:
    """The full-body mesh's hand: (vertex ids (S,) int64 sorted, faces (F, 3) int64 of the
    full mesh lying in the hand region, in full-mesh vertex ids)."""
    faces = body.model().faces.cpu().numpy().astype(np.int64)[hand_face_rows(side)]
    return np.unique(faces), faces


def _rest(phenotype: torch.Tensor) -> dict[str, torch.Tensor]:
    m = body.model()
    with torch.no_grad():
        return m(pose_parameters=torch.eye(4).repeat(1, len(m.bone_labels), 1, 1),
                 phenotype_kwargs=phenotype[None])


def _tip_vertices(side: str, rest_v: np.ndarray, heads: dict[str, np.ndarray]) -> list[int]:
    """Per finger, the hand vertex farthest out along its last bone (its tip)."""
    m = body.model()
    ids, _ = hand_region(side)
    dom = m.vertex_bone_indices.numpy()[ids, m.vertex_bone_weights.numpy()[ids].argmax(1)]
    out = []
    for f in range(1, 6):
        b = m.bone_labels.index(f"finger{f}-3.{side}")
        cand = ids[dom == b]
        axis = heads[f"finger{f}-3"] - heads[f"finger{f}-2"]
        out.append(int(cand[np.argmax((rest_v[cand] - heads[f"finger{f}-3"]) @ axis)]))
    return out


def landmark_anchors(side: str, phenotype: np.ndarray, offsets: bool = False
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What each MediaPipe landmark is tied to on the phenotype's body: (bones (21,) int64,
    the bone it moves with; anchors (21, 3) float64 metres in the rest pose: the bone's
    head, or for a fingertip its tip vertex, plus `LANDMARK_OFFSETS_M` when offsets;
    rest_bone_poses (B, 4, 4) float64). A landmark in a pose is then
    bone_poses[b] @ inv(rest_bone_poses[b]) @ anchor."""
    m = body.model()
    labels = list(m.bone_labels)
    with torch.no_grad():
        rest = body.rest_model(torch.tensor(phenotype, dtype=torch.float32))
    rv = rest["rest_vertices"][0].double().numpy()
    rbp = rest["rest_bone_poses"][0].double().numpy()
    heads = {n.split(".")[0]: rbp[labels.index(n), :3, 3] for n in labels
             if n.endswith(f".{side}")}
    tips = _tip_vertices(side, rv, heads)
    bones, anchors = [], []
    for j in LANDMARK_JOINTS:
        if j.startswith("tip"):
            bones.append(labels.index(f"finger{j[3]}-3.{side}"))
            anchors.append(rv[tips[int(j[3]) - 1]])
        else:
            bones.append(labels.index(f"{j}.{side}"))
            anchors.append(heads[j])
    anchors = np.array(anchors)
    if offsets:
        anchors = anchors + LANDMARK_OFFSETS_M * ([1.0, 1.0, 1.0] if side == "R"
                                                  else [-1.0, 1.0, 1.0])
    return np.array(bones, np.int64), anchors, rbp


def _laplacian(faces: np.ndarray, ids: np.ndarray) -> torch.Tensor:
    """Uniform graph Laplacian (S, S) of the mesh restricted to vertices ids, sparse."""
    pos = {int(v): i for i, v in enumerate(ids)}
    keep = np.array([all(int(v) in pos for v in f) for f in faces])
    f = np.vectorize(pos.get)(faces[keep])
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(ids),) * 2).tocsr()
    A.data[:] = 1.0
    deg = np.asarray(A.sum(1)).ravel()
    L = (sp.diags(np.ones(len(ids))) - sp.diags(1.0 / np.maximum(deg, 1)) @ A).tocoo()
    idx = torch.tensor(np.stack([L.row, L.col]), dtype=torch.int64)
    return torch.sparse_coo_tensor(idx, torch.tensor(L.data, dtype=torch.float32), L.shape,
                                   check_invariants=True).coalesce()


def _kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) best taking centred points a (N, 3) onto b (N, 3)."""
    a, b = a - a.mean(0), b - b.mean(0)
    U, _, Vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(U @ Vt))
    return (U @ np.diag([1, 1, d]) @ Vt).T


def default_camera(width: int, height: int) -> Camera:
    """The monocular job's camera for frames of this size (assumed field of view)."""
    from doppel.media import Frames
    from worker.fitting.monocular import camera_for

    blank = Frames([np.zeros((height, width, 3), np.uint8)], np.zeros(1, int), 1.0, 1.0,
                   (width, height), 1.0, 1)
    return camera_for(blank, None)


def fit_hand(frames: Sequence[np.ndarray], detection: HandDetection,
             camera: Camera | None = None, phenotype: np.ndarray | None = None,
             masks: np.ndarray | None = None, config: FitConfig = CONFIG,
             progress: Callable[[float], None] | None = None) -> HandFit:
    """Fit the full-body model's hand (side `detection.side`) to the frames where it was
    found.

    frames: N (H, W, 3) uint8 RGB images (a hand video's frames or photos, all one size);
    detection: `worker.perception.hands.detect_hand` on them; camera: the frames' camera
    (default: `default_camera`); phenotype: (6,) body phenotype in 0..1 (default 0.5 each);
    masks: (N, H, W) hand masks (default
    `worker.perception.hands.hand_masks`). Photos of one hand may be in different poses:
    every frame has its own fingers and placement; photos of different sizes take one call
    each. Returns a `HandFit`."""
    torch.manual_seed(0)
    side = detection.side
    used = np.flatnonzero(detection.found)
    T = len(used)
    h, w = frames[0].shape[:2]
    cam = camera or default_camera(w, h)
    if masks is None:
        masks = hand_masks(frames, detection)
    masks = np.asarray(masks)[used]
    m = body.model()
    labels = list(m.bone_labels)
    given = phenotype is not None
    pheno = torch.tensor(np.full(6, 0.5) if phenotype is None else phenotype,
                         dtype=torch.float32)
    rest = _rest(pheno)
    rest_v = rest["vertices"][0].numpy()
    bp0 = rest["bone_poses"][0].numpy()
    heads = {n.split(".")[0]: bp0[labels.index(n), :3, 3] for n in labels
             if n.endswith(f".{side}")}
    tips = _tip_vertices(side, rest_v, heads)
    lm_bones, anchors, rest_bp = landmark_anchors(side, pheno.numpy(), offsets=True)
    lm_rel_rest = torch.tensor(np.linalg.inv(rest_bp[lm_bones]), dtype=torch.float32)
    anchors_t = torch.tensor(anchors, dtype=torch.float32)
    lm_bones_t = torch.tensor(lm_bones)
    hand_ids, hand_faces = hand_region(side)
    wrist_rest = heads["wrist"]
    ring = np.flatnonzero(np.linalg.norm(rest_v - wrist_rest, axis=1) < WRIST_RING_M)
    ids = np.unique(np.concatenate([hand_ids, ring, tips]))
    in_hand = np.isin(ids, hand_ids)
    ids_t = torch.tensor(ids)
    hand_pos = torch.tensor(np.flatnonzero(in_hand))
    wrist_b = labels.index(f"wrist.{side}")
    finger_b = [labels.index(f"{n}.{side}") for n in FINGERS]
    lap = _laplacian(hand_faces, hand_ids)
    with torch.no_grad():
        rest_t = body.rest_model(pheno)

    # targets
    xy = torch.tensor(detection.landmarks[used], dtype=torch.float32)
    R_cam = torch.tensor(cam.R, dtype=torch.float32)
    wl = torch.tensor(detection.world[used], dtype=torch.float32)  # camera axes
    bones = torch.tensor(BONES[:20])
    d_mp = wl[:, bones[:, 1]] - wl[:, bones[:, 0]]
    size_px = float(np.median([np.linalg.norm(x[9] - x[0]) + np.linalg.norm(x[17] - x[5])
                               for x in detection.landmarks[used]]))
    sigma = 0.1 * size_px
    unit2 = (0.02 * size_px) ** 2  # px^2: the energies' unit, 2 % of the hand's size
    lm_t = torch.tensor(detection.landmarks[used], dtype=torch.float32)
    cut_o = lm_t[:, 0]
    cut_n = torch.nn.functional.normalize(lm_t[:, 9] - lm_t[:, 0], dim=-1)
    s_sil = min(1.0, SIL_SIDE / max(w, h))
    dist = torch.tensor(np.stack([silhouette.outside_distance(silhouette.resize_mask(mk, s_sil))
                                  for mk in masks]))
    bnd, bnd_ok = _boundary(masks, detection.landmarks[used], s_sil)

    # the rest hand's landmarks, for the rigid start and the scale
    kp_rest = np.stack([heads[j] if not j.startswith("tip") else rest_v[tips[int(j[3]) - 1]]
                        for j in LANDMARK_JOINTS])
    scale0 = 1.0
    if not given and config.scale_from_landmarks:
        mp_len = np.nanmedian(np.linalg.norm(d_mp.numpy(), axis=-1), axis=0)
        rest_len = np.linalg.norm(kp_rest[list(b for _, b in BONES[:20])]
                                  - kp_rest[list(a for a, _ in BONES[:20])], axis=1)
        scale0 = float(np.clip(np.median(mp_len / rest_len), 0.7, 1.4))
    root_rv, transl = _init_rigid(kp_rest, wrist_rest, detection.landmarks[used],
                                  detection.world[used], cam, scale0)

    rv = torch.zeros(T, len(FINGERS), 3, requires_grad=True)
    hrv = torch.tensor(root_rv, dtype=torch.float32, requires_grad=True)
    pos = torch.tensor(transl, dtype=torch.float32, requires_grad=True)
    log_s = torch.tensor(np.log(scale0), dtype=torch.float32)
    off = torch.zeros(len(hand_ids), 3, requires_grad=True)
    hand_pos_np = np.flatnonzero(in_hand)

    def forward() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        P = torch.eye(4).repeat(T, len(labels), 1, 1)
        P[:, finger_b, :3, :3] = roma.rotvec_to_rotmat(rv)
        full_off = torch.zeros(len(ids), 3).index_put((hand_pos,), off)
        out = body.pose_subset(P, pheno, ids_t, full_off, rest_t)
        bp = out["bone_poses"]
        wr = bp[:, wrist_b, :3, 3]
        rel = bp[:, lm_bones_t] @ lm_rel_rest  # (T, 21, 4, 4)
        kp = torch.einsum("tkij,kj->tki", rel[..., :3, :3], anchors_t) + rel[..., :3, 3]
        R = roma.rotvec_to_rotmat(hrv)
        s = torch.exp(log_s)

        def place(x: torch.Tensor) -> torch.Tensor:
            return s * torch.einsum("tij,tnj->tni", R, x - wr[:, None]) + pos[:, None]

        return place(out["vertices"]), place(kp), bp

    def energy(stage: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        verts, kp, _ = forward()
        uv, _ = cam.project_torch(kp)
        e2d = gmof(((uv - xy) ** 2).sum(-1), sigma).mean() / unit2
        kc = kp @ R_cam.T
        d_fit = kc[:, bones[:, 1]] - kc[:, bones[:, 0]]
        e3d = (1 - torch.nn.functional.cosine_similarity(d_fit, d_mp, dim=-1)).mean()
        terms = {"kp2d": e2d, "dir3d": e3d}
        total = (config.kp2d if stage < 2 else config.kp2d_sil) * e2d + config.dir3d * e3d
        if stage >= 1:
            eprior = (rv**2).sum(-1).mean()
            esmooth = ((rv[1:] - rv[:-1]) ** 2).sum(-1).mean() if T > 1 else rv.sum() * 0
            terms |= {"finger_prior": eprior, "smooth": esmooth}
            total = total + config.finger_prior * eprior + config.smooth * esmooth
        if stage >= 2:
            pv, _ = cam.project_torch(verts)
            with torch.no_grad():
                beyond = ((pv - cut_o[:, None]) * cut_n[:, None]).sum(-1) > 0
            pv = pv * s_sil
            d = silhouette.sample(dist, pv)
            norm = unit2 * s_sil**2
            esil = (beyond * d**2).sum() / beyond.sum().clamp(min=1) / norm
            cand, ok = pv[:, ::2], beyond[:, ::2]  # every second vertex, as the body fit
            with torch.no_grad():
                far = torch.where(ok[..., None], cand, torch.full_like(cand, 1e6))
                nn = torch.cdist(bnd, far).argmin(-1)
            near = (torch.gather(cand, 1, nn[..., None].expand(-1, -1, 2)) - bnd).norm(dim=-1)
            ecov = (bnd_ok * gmof(near**2, 0.1 * size_px * s_sil)).sum() / \
                bnd_ok.sum().clamp(min=1) / norm
            terms |= {"sil": esil, "cover": ecov}
            total = total + config.sil * esil + config.cover * ecov
        if stage >= 3:
            elap = (torch.sparse.mm(lap, off) ** 2).sum(-1).mean() / 1e-6
            esize = (off**2).sum(-1).mean() / 1e-4
            terms |= {"lap": elap, "size": esize}
            total = total + config.offset_laplacian * elap * 1e-4 + config.offset_size * esize
        return total, terms

    its, lrs = config.iters, config.lr
    plan = [(0, its[0], [hrv, pos], lrs[0]), (1, its[1], [hrv, pos, rv], lrs[1]),
            (2, its[2], [hrv, pos, rv], lrs[2])]
    if config.offsets:
        plan.append((3, its[3], [hrv, pos, rv, off], lrs[3]))
    history = run_adam(plan, energy, progress)

    with torch.no_grad():
        verts, kp, bp = forward()
        uv, _ = cam.project_torch(kp)
        R = roma.rotvec_to_rotmat(hrv)
    uv_np = uv.numpy()
    err = np.linalg.norm(uv_np - detection.landmarks[used], axis=-1).mean(1)
    hv = verts.numpy()[:, hand_pos_np]
    ious = np.array([_mask_iou(hv[t], hand_faces, hand_ids, cam, masks[t],
                               detection.landmarks[used][t]) for t in range(T)], np.float32)
    return HandFit(
        side=side, frames=used.astype(np.int64),
        bone_labels=[labels[b] for b in finger_b],
        finger_rotations=roma.rotvec_to_rotmat(rv.detach()).numpy().astype(np.float32),
        wrist_rotation=(R @ bp[:, wrist_b, :3, :3]).numpy().astype(np.float32),
        hand_rotation=R.numpy().astype(np.float32),
        wrist_position=pos.detach().numpy().astype(np.float32),
        scale=float(torch.exp(log_s)), phenotype=pheno.numpy().astype(np.float32),
        vertex_ids=hand_ids.astype(np.int64),
        offsets=off.detach().numpy().astype(np.float32),
        vertices=hv.astype(np.float32), keypoints=uv_np.astype(np.float32),
        reprojection_px=err.astype(np.float32), mask_iou=ious, masks=masks, camera=cam,
        energy=history)


def _boundary(masks: np.ndarray, landmarks: np.ndarray, s: float, n: int = BOUNDARY_POINTS
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """Up to n boundary pixels (at scale s) of each hand mask, leaving out the wrist cut:
    (T, n, 2) and validity (T, n)."""
    rng = np.random.default_rng(0)
    pts = np.zeros((len(masks), n, 2), np.float32)
    ok = np.zeros((len(masks), n), np.float32)
    for i, mk in enumerate(masks):
        b = silhouette.boundary_pixels(silhouette.resize_mask(mk, s))
        if len(b):
            x = landmarks[i]
            axis = (x[9] - x[0]) / (np.linalg.norm(x[9] - x[0]) + 1e-9)
            b = b[(b / s - x[0]) @ axis > 3.0 / s]  # not on the wrist line
        if len(b):
            pick = rng.choice(len(b), size=min(n, len(b)), replace=False)
            pts[i, : len(pick)] = b[pick]
            ok[i, : len(pick)] = 1.0
    return torch.tensor(pts), torch.tensor(ok)


def _init_rigid(kp_rest: np.ndarray, wrist_rest: np.ndarray, xy: np.ndarray,
                world: np.ndarray, cam: Camera, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame hand rotation vectors (T, 3) and wrist positions (T, 3) metres: the palm's
    orientation from MediaPipe's world landmarks (Kabsch), its distance from its size in
    pixels, its place from the landmarks' centre."""
    palm = [0, 1, 5, 9, 13, 17]
    f = cam.K[0, 0]
    rv = np.zeros((len(xy), 3))
    pos = np.zeros((len(xy), 3))
    for t in range(len(xy)):
        w_world = world[t] @ cam.R  # camera axes -> world axes (rows: R^T x)
        R = _kabsch(kp_rest[palm], w_world[palm])
        rv[t] = roma.rotmat_to_rotvec(torch.tensor(R)).numpy()
        local = scale * (kp_rest - wrist_rest) @ R.T  # world axes, wrist at 0
        lc = local @ cam.R.T
        spread3 = np.linalg.norm(lc[:, :2] - lc[:, :2].mean(0), axis=1).mean()
        spread2 = np.linalg.norm(xy[t] - xy[t].mean(0), axis=1).mean()
        z = f * spread3 / max(spread2, 1.0)
        c = xy[t].mean(0)
        centre_cam = np.array([(c[0] - cam.K[0, 2]) * z / f, (c[1] - cam.K[1, 2]) * z / f, z])
        wrist_cam = centre_cam - lc.mean(0)
        pos[t] = cam.to_world(wrist_cam)
    return rv, pos


def _mask_iou(vertices: np.ndarray, faces: np.ndarray, ids: np.ndarray, cam: Camera,
              mask: np.ndarray, landmarks: np.ndarray) -> float:
    """IoU of the hand region's silhouette beyond the wrist line with the hand mask."""
    rendered = silhouette.render_mask(vertices, np.searchsorted(ids, faces), cam)
    ys, xs = np.nonzero(rendered)
    keep = beyond_wrist(np.stack([xs, ys], 1).astype(np.float32), landmarks)
    cut = np.zeros_like(rendered)
    cut[ys[keep], xs[keep]] = True
    return silhouette.iou(cut, mask)
