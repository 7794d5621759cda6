"""Training data for the rectification networks (seed 000 Table 3.1 with the bench
generator's clothed anny subjects in place of CAPE / THuman).

A sample is one random subject (phenotype, outfit: top, trousers / shorts / skirt or a
dress, sometimes long hair) turning in A-pose in front of a fixed camera, rendered to
silhouettes as `worker.bench.generate` renders them. Its target X_GT is the clothed
body registered on anny's topology, smoothed (`registration`): the rest vertices plus
the garments' own normal offsets, and under a skirt or dress every vertex pushed out
horizontally onto the skirt's wall, then a Laplacian filter over the displacement.
The fitted body is the subject's own (or, for half the samples, one with a perturbed
phenotype: a body fit is never exact).

consensus samples: the silhouette gradient over K key frames at states on the way from
the naked body to X_GT (X = rest + a (X_GT - rest), a in `CONSENSUS_STATES`).
frame samples: one frame's gradient at a state near X_GT (a in `FRAME_STATES`, the
consensus shape's typical remaining error), target the same X_GT (our garments are
skinned with the body, so a frame's surface in the rest pose is X_GT).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from worker.bench import motion as Mo
from worker.bench import subjects as S
from worker.body.avatar import Avatar, naked_avatar
from worker.clothing import offsets
from worker.clothing.rectifier.features import gradient, vertex_features
from worker.render.camera import look_at_camera
from worker.render.raster import rasterize

CONSENSUS_STATES = (0.0, 0.55)
FRAME_STATES = (0.8,)
SIZES = ((270, 480), (360, 360), (300, 400))  # width, height px
SMOOTH_PASSES = 8


@dataclass
class Sample:
    """feats: (V, 14) float32 network input; target: (V, 3) float32 metres, X_GT - X;
    kind: "consensus" or "frame"; subject: a short description."""

    feats: np.ndarray
    target: np.ndarray
    kind: str
    subject: str


def random_subject(rng: np.random.Generator, name: str) -> S.Subject:
    """A random phenotype and outfit (thicknesses in metres as the bench's subjects)."""
    ph = (float(rng.uniform(0, 1)), float(rng.uniform(0.3, 0.7)),
          *np.round(rng.uniform(0.2, 0.8, 4), 3).tolist())
    g: list[S.Garment] = []
    bottom = rng.choice(["trousers", "shorts", "skirt", "dress"], p=[0.3, 0.25, 0.25, 0.2])
    if bottom == "dress":
        g.append(S.Garment("dress", float(rng.uniform(0.004, 0.012)),
                           length=float(rng.uniform(0.25, 0.7))))
    else:
        top = rng.choice(["top", "long_top", "loose_top"])
        g.append(S.Garment(str(top), float(rng.uniform(0.004, 0.03))))
        g.append(S.Garment(str(bottom), float(rng.uniform(0.004, 0.02)),
                           length=float(rng.uniform(0.3, 0.7))))
    if rng.uniform() < 0.3:
        g.append(S.Garment("long_hair", 0.015, length=float(rng.uniform(0.3, 0.8))))
    return S.Subject(name, ph, tuple(g))


@functools.lru_cache(maxsize=1)
def _arm_bones() -> np.ndarray:
    labels = S.body_model().bone_labels
    arm = S.ARM_BONES + ("finger", "metacarpal")
    return np.array([any(b.startswith(a) for a in arm) for b in labels])


def registration(tpl: S.ClothedTemplate) -> np.ndarray:
    """(V, 3) float64 metres: the subject's clothed surface on anny's rest topology,
    smoothed (see the module docstring). Long hair's sheet is not registered (only the
    scalp offset)."""
    x = tpl.rest + tpl.offset[:, None] * tpl.normals
    arm = (tpl.bone_w * _arm_bones()[tpl.bone_idx]).sum(1) > 0.3
    n_body = len(tpl.rest)
    for sh, g in zip(tpl.shells, [g for g in tpl.subject.garments
                                  if g.kind in ("skirt", "dress", "long_hair")], strict=True):
        if g.kind == "long_hair":
            continue
        wall = sh.vertices[: len(sh.vertices) // 2]  # the outer wall (see _curtain)
        c = wall[:, :2].mean(0)
        rel = wall[:, :2] - c
        R = np.hypot(rel[:, 0], rel[:, 1])
        th = np.arctan2(rel[:, 1], rel[:, 0])
        key = np.stack([0.3 * np.cos(th), 0.3 * np.sin(th), wall[:, 2]], 1)
        rv = x[:, :2] - c
        r = np.hypot(rv[:, 0], rv[:, 1])
        tv = np.arctan2(rv[:, 1], rv[:, 0])
        inside = ((x[:, 2] <= wall[:, 2].max()) & (x[:, 2] >= wall[:, 2].min()) & ~arm)
        q = np.stack([0.3 * np.cos(tv), 0.3 * np.sin(tv), x[:, 2]], 1)
        Rv = R[cKDTree(key).query(q)[1]]
        push = inside & (r < Rv)
        x[push, 0] = c[0] + Rv[push] * np.cos(tv[push])
        x[push, 1] = c[1] + Rv[push] * np.sin(tv[push])
    lap = offsets.laplacian(tpl.body_faces, n_body)
    d = torch.tensor(x - tpl.rest, dtype=torch.float32)
    for _ in range(SMOOTH_PASSES):
        d = d - 0.5 * torch.sparse.mm(lap, d)
    return tpl.rest + d.numpy().astype(np.float64)


@dataclass
class Scene:
    """A subject's clip: the fitted body as an avatar, the masks (K, H, W) of its key
    frames (avatar frames 0..K-1), the registered target X_GT (V, 3), the template and
    the true posed frames (clothed surface, naked body; world, metres)."""

    avatar: Avatar
    masks: np.ndarray
    target: np.ndarray
    template: S.ClothedTemplate
    truth: list[S.Frame]


def scene(subject: S.Subject, rng: np.random.Generator, frames: int, seed: int,
          size: tuple[int, int] | None = None, perturb: float = 0.0,
          turns: float | None = None) -> Scene:
    """Render `subject` turning (`frames` evenly spread over `turns`, default one or two
    at random) and build the fitted body (phenotype perturbed by up to `perturb` per
    entry); size: (width, height) px, default one of `SIZES` at random."""
    m = S.body_model()
    tpl = S.build_template(subject, seed)
    rig = Mo.Rig(m.bone_labels, np.zeros((len(m.bone_labels), 3)))
    turns = float(rng.choice([1.0, 2.0])) if turns is None else turns
    poses = Mo.self_rotation(rig, frames, turns, start_deg=float(rng.uniform(0, 360)))
    lift = -tpl.pose(rig.identity(1))[0].naked[:, 2].min()
    poses[:, 0, 2, 3] += lift
    gt = tpl.pose(poses)
    w, h = size or SIZES[int(rng.integers(len(SIZES)))]
    a = np.radians(rng.uniform(-10, 10))
    dist = rng.uniform(2.8, 3.6)
    cam = look_at_camera([dist * np.sin(a), -dist * np.cos(a), rng.uniform(0.9, 1.2)],
                         [0.0, 0.0, 0.85], w, h, fov_y_deg=40.0)
    masks = np.stack([rasterize(f.clothed, f.faces, cam).mask for f in gt])
    ph = tpl.phenotype.clone()
    if perturb > 0:
        ph = (ph + torch.tensor(rng.uniform(-perturb, perturb, (1, 6)),
                                dtype=torch.float32)).clamp(0, 1)
    P = torch.as_tensor(poses, dtype=torch.float32)
    with torch.no_grad():
        out = m(pose_parameters=P, phenotype_kwargs=ph.expand(len(P), -1))
    idx = np.arange(frames)
    av = naked_avatar(m, out, cam, idx, idx, 12.0, ph[0].numpy())
    return Scene(av, masks, registration(tpl), tpl, gt)


def consensus_samples(sc: Scene, states: tuple[float, ...] = CONSENSUS_STATES
                      ) -> list[Sample]:
    av = sc.avatar
    rest = av.rest_vertices.astype(np.float64)
    mirror = offsets.mirror_map(rest)
    centre = rest.mean(0)
    out = []
    for a in states:
        x = rest + a * (sc.target - rest)
        g = gradient(av, x, sc.masks, np.arange(av.num_frames))
        out.append(Sample(vertex_features(x, av.faces, g, mirror, centre),
                          (sc.target - x).astype(np.float32), "consensus",
                          sc.template.subject.name))
    return out


def frame_samples(sc: Scene, rng: np.random.Generator, n: int = 2,
                  states: tuple[float, ...] = FRAME_STATES) -> list[Sample]:
    av = sc.avatar
    rest = av.rest_vertices.astype(np.float64)
    mirror = offsets.mirror_map(rest)
    centre = rest.mean(0)
    out = []
    for t in rng.choice(av.num_frames, size=min(n, av.num_frames), replace=False):
        a = float(rng.choice(states))
        x = rest + a * (sc.target - rest)
        g = gradient(av, x, sc.masks, np.array([t]))
        out.append(Sample(vertex_features(x, av.faces, g, mirror, centre),
                          (sc.target - x).astype(np.float32), "frame",
                          sc.template.subject.name))
    return out
