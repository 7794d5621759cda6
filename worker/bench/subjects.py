"""Synthetic subjects: anny bodies with procedural garments whose true surface is known.

Garments are built once on the rest mesh (anny's `rest_vertices`, metres, Z up, front -Y,
left +X) and skinned with the body's own linear-blend weights, so they follow every pose:
- displacement garments (tops, trousers, shorts, the scalp under long hair): a per-vertex
  offset along the rest normals, `offset (V,) metres >= 0`, ramped smoothly at the hems;
- shells (skirt / dress skirt, long hair): extra two-walled sheets draped from the body
  (a "curtain" that hangs straight down from the widest part above it), each vertex
  skinned with the weights of its nearest body vertex.
The clothed surface of a frame is the displaced body plus the posed shells.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.spatial import cKDTree

from worker.render.raster import vertex_normals

# Materials (per face): 0 skin, 1 eyes, then one id per garment in Subject.garments order + 2.
SKIN, EYES = 0, 1

ARM_BONES = ("upperarm01", "upperarm02", "lowerarm01", "lowerarm02", "wrist")
LEG_BONES = ("upperleg01", "upperleg02", "lowerleg01", "lowerleg02")
HEAD_BONES = ("neck01", "neck02", "neck03", "head", "eye.L", "eye.R")


@dataclass(frozen=True)
class Garment:
    """One garment. kind: 'top', 'long_top', 'loose_top', 'trousers', 'shorts', 'skirt',
    'dress', 'long_hair'. thickness: metres from the skin. pattern: appearance key (see
    appearance.py), colors: RGB 0-255 tuples used by the pattern."""

    kind: str
    thickness: float
    pattern: str = "solid"
    colors: tuple[tuple[int, int, int], ...] = ((200, 60, 60),)
    length: float = 0.5  # skirt/dress hem or hair length, fraction described per kind


@dataclass(frozen=True)
class Subject:
    """A synthetic person. phenotype: (6,) in [0, 1] (gender, age, muscle, weight, height,
    proportions). skin: RGB 0-255."""

    name: str
    phenotype: tuple[float, ...]
    garments: tuple[Garment, ...] = ()
    skin: tuple[int, int, int] = (224, 172, 140)


@functools.lru_cache(maxsize=1)
def body_model():
    """The anny model (default rig/topology, float32, LBS), loaded once per process."""
    import anny

    return anny.Anny(skinning_method="lbs").to(dtype=torch.float32)


@functools.lru_cache(maxsize=1)
def face_parts() -> dict[str, np.ndarray]:
    """Per-face part masks (F,) bool from anny's segmentation: head, hands, feet, eyes."""
    from anny.face_segmentation import get_face_segmentation_mask

    m = body_model()
    get = functools.partial(get_face_segmentation_mask, m)
    return {
        "head": get(["head"]).cpu().numpy(),
        "hands": get(["hand.L", "hand.R"]).cpu().numpy(),
        "feet": get(["foot.L", "foot.R"]).cpu().numpy(),
        "eyes": get(["eye_front.L", "eye_front.R"]).cpu().numpy(),
        "inner": get(["eye_back.L", "eye_back.R", "eye_cavity.L", "eye_cavity.R",
                      "mouth_cavity", "tongue"]).cpu().numpy(),
    }


def _smooth(s: np.ndarray) -> np.ndarray:
    """Smoothstep of s clipped to [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


@dataclass
class Shell:
    """An extra garment sheet in the rest pose.

    vertices: (S, 3) metres; faces: (G, 3); bone_idx, bone_w: (S, K) skinning (anny bones);
    material: face material id.
    """

    vertices: np.ndarray
    faces: np.ndarray
    bone_idx: np.ndarray
    bone_w: np.ndarray
    material: int


@dataclass
class Frame:
    """One posed frame of a subject (all metres, world frame).

    naked: (V, 3) body vertices; clothed: (V + S, 3) displaced body then shells;
    faces: (F + G, 3) faces of `clothed` (the first F are the body's, valid for `naked`);
    joints: (J, 3) bone heads; keypoints: (23, 3) COCO-17 + 6 foot points (anny regressor).
    """

    naked: np.ndarray
    clothed: np.ndarray
    faces: np.ndarray
    joints: np.ndarray
    keypoints: np.ndarray


@dataclass
class ClothedTemplate:
    """A subject's body and garments in the rest pose, ready to pose.

    rest: (V, 3) rest vertices, metres; normals: (V, 3) unit rest normals; offset: (V,)
    metres >= 0 (garment thickness along the normal); body_faces: (F, 3); face_material:
    (F + G,) int per clothed face; shells: extra sheets; rest_clothed: (V + S, 3) the
    clothed surface in the rest pose (the coordinates procedural textures are painted in).
    """

    subject: Subject
    rest: np.ndarray
    normals: np.ndarray
    offset: np.ndarray
    body_faces: np.ndarray
    shells: list[Shell] = field(default_factory=list)
    face_material: np.ndarray | None = None
    rest_clothed: np.ndarray | None = None
    phenotype: torch.Tensor | None = None
    bone_idx: np.ndarray | None = None
    bone_w: np.ndarray | None = None

    @property
    def faces(self) -> np.ndarray:
        """(F + G, 3) faces of the clothed surface."""
        out, base = [self.body_faces], len(self.rest)
        for s in self.shells:
            out.append(s.faces + base)
            base += len(s.vertices)
        return np.concatenate(out).astype(np.int64)

    def pose(self, pose_parameters: np.ndarray) -> list[Frame]:
        """Pose the subject: pose_parameters (T, J, 4, 4) anny local-ref -> T frames."""
        m = body_model()
        P = torch.as_tensor(np.asarray(pose_parameters), dtype=torch.float32)
        T = P.shape[0]
        frames: list[Frame] = []
        faces = self.faces
        reg = _keypoints(m)
        for s in range(0, T, 16):
            with torch.no_grad():
                out = m(pose_parameters=P[s:s + 16],
                        phenotype_kwargs=self.phenotype.expand(len(P[s:s + 16]), -1))
                kp = reg(out).cpu().numpy().astype(np.float64)
            bp = out["bone_poses"].cpu().numpy().astype(np.float64)
            rbp = out["rest_bone_poses"].cpu().numpy().astype(np.float64)
            skin = bp @ np.linalg.inv(rbp)  # (B, J, 4, 4)
            naked = out["vertices"].cpu().numpy().astype(np.float64)
            for b in range(len(naked)):
                body = _lbs(self.rest + self.offset[:, None] * self.normals, skin[b],
                            self.bone_idx, self.bone_w)
                parts = [body] + [_lbs(sh.vertices, skin[b], sh.bone_idx, sh.bone_w)
                                  for sh in self.shells]
                frames.append(Frame(naked[b], np.concatenate(parts), faces,
                                    bp[b, :, :3, 3], kp[b]))
        return frames


def _keypoints(model):
    import anny

    return anny.KeypointsRegressor.coco(model)


def _lbs(points: np.ndarray, skin: np.ndarray, idx: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Linear blend skinning: points (N, 3) rest, skin (J, 4, 4), idx/w (N, K) -> (N, 3)."""
    M = np.einsum("nk,nkij->nij", w, skin[idx])  # (N, 4, 4)
    return np.einsum("nij,nj->ni", M[:, :3, :3], points) + M[:, :3, 3]


class _RestInfo:
    """Rest-pose landmarks and per-vertex region data used by the garment builders."""

    def __init__(self, rest: np.ndarray, heads: np.ndarray, labels: list[str],
                 idx: np.ndarray, w: np.ndarray, faces: np.ndarray) -> None:
        self.rest, self.heads, self.labels = rest, heads, labels
        self.bi = {n: i for i, n in enumerate(labels)}
        V = len(rest)
        J = len(labels)
        W = np.zeros((V, J))
        np.add.at(W, (np.repeat(np.arange(V), idx.shape[1]), idx.ravel()), w.ravel())
        self.W = W

        def share(prefixes: tuple[str, ...], side: str | None = None) -> np.ndarray:
            cols = [i for n, i in self.bi.items() if n.split(".")[0] in prefixes
                    and (side is None or n.endswith("." + side))]
            return W[:, cols].sum(1)

        fingers = tuple(n.split(".")[0] for n in labels if n.startswith(("finger", "metacarpal")))
        toes = tuple(n.split(".")[0] for n in labels if n.startswith(("toe", "foot")))
        self.arm = {s: share(ARM_BONES + fingers, s) for s in "LR"}
        self.leg = {s: share(LEG_BONES + toes, s) for s in "LR"}
        self.head = share(HEAD_BONES)
        parts = face_parts()

        def vmask(fm: np.ndarray) -> np.ndarray:
            out = np.zeros(V, bool)
            out[np.unique(faces[fm])] = True
            return out

        self.excluded = vmask(parts["head"] | parts["hands"] | parts["feet"] | parts["inner"]
                              | parts["eyes"])
        self.head_v = vmask(parts["head"])

    def face_like(self) -> np.ndarray:
        """(V,) bool head vertices of the face or below the hairline (never under hair)."""
        hz = self.h("head")
        front = self.rest[:, 1] < hz[1] - 0.02
        below_hairline = self.rest[:, 2] < hz[2] + 0.09
        return (front & below_hairline) | (self.rest[:, 2] < hz[2] - 0.02)

    def h(self, name: str) -> np.ndarray:
        return self.heads[self.bi[name]]

    def limb_t(self, start: str, end: str) -> tuple[np.ndarray, float]:
        """Per-vertex parameter along the segment start->end bone heads (0 at start) and its
        length in metres, for both sides combined (the vertex's own side is used)."""
        t = np.zeros(len(self.rest))
        length = 0.0
        for s in "LR":
            a, b = self.h(f"{start}.{s}"), self.h(f"{end}.{s}")
            d = b - a
            length = float(np.linalg.norm(d))
            ts = (self.rest - a) @ d / (length ** 2)
            own = (self.arm[s] > 0.5) if start.startswith("upperarm") else (self.leg[s] > 0.5)
            t = np.where(own, ts, t)
        return t, length


def _torso(info: _RestInfo) -> np.ndarray:
    arm = info.arm["L"] + info.arm["R"]
    leg = info.leg["L"] + info.leg["R"]
    return np.clip(1.0 - arm - leg - info.head, 0.0, 1.0)


def _top_membership(info: _RestInfo, sleeve: float, hem_z: float, ramp: float) -> np.ndarray:
    z = info.rest[:, 2]
    t_arm, L = info.limb_t("upperarm01", "wrist")
    arm = info.arm["L"] + info.arm["R"]
    torso = _torso(info)
    neck_z = info.h("neck01")[2] - 0.01
    body = _smooth((z - hem_z) / ramp + 0.5) * _smooth((neck_z - z) / ramp + 0.5)
    sleeves = _smooth((sleeve - t_arm) * L / ramp + 0.5)
    m = np.maximum(torso * body, np.minimum(arm, 1.0) * sleeves * (z < neck_z))
    return np.clip(m, 0.0, 1.0) * (~info.excluded)


def _bottom_membership(info: _RestInfo, length: float, waist_z: float,
                       ramp: float) -> np.ndarray:
    z = info.rest[:, 2]
    t_leg, L = info.limb_t("upperleg01", "foot")
    leg = info.leg["L"] + info.leg["R"]
    torso = _torso(info)
    below_waist = _smooth((waist_z - z) / ramp + 0.5)
    legs = np.minimum(leg, 1.0) * _smooth((length - t_leg) * L / ramp + 0.5)
    m = np.maximum(torso * below_waist, legs)
    m = np.maximum(m, below_waist * (z > info.h("upperleg01.L")[2] - 0.12) * (1 - info.arm["L"]
                                                                              - info.arm["R"]))
    return np.clip(m, 0.0, 1.0) * (~info.excluded)


def _curtain(info: _RestInfo, select: np.ndarray, center_xy: np.ndarray, z_top: float,
             z_bottom: float, theta_range: tuple[float, float], gap: float, thickness: float,
             flare: float, n_theta: int, dz: float, closed: bool, material: int,
             rng: np.random.Generator, bone_idx: np.ndarray, bone_w: np.ndarray) -> Shell:
    """A two-walled sheet hanging straight down from the widest body part above each point.

    select: (V,) bool body vertices that the sheet must clear. Angles are about the vertical
    axis through center_xy (2,) metres, measured from +X towards +Y (radians).
    """
    p = info.rest[select]
    rel = p[:, :2] - center_xy
    r = np.hypot(rel[:, 0], rel[:, 1])
    th = np.arctan2(rel[:, 1], rel[:, 0])
    nz = max(2, int(np.ceil((z_top - z_bottom) / dz)) + 1)
    zs = np.linspace(z_top, z_bottom, nz)
    if closed:
        ths = np.linspace(-np.pi, np.pi, n_theta, endpoint=False)
    else:
        ths = np.linspace(theta_range[0], theta_range[1], n_theta)
    width = 2.0 * np.pi / 48
    ext = np.zeros((nz, n_theta))
    for i, z0 in enumerate(zs):
        near_z = np.abs(p[:, 2] - z0) <= dz
        if not near_z.any():
            continue
        dth = np.angle(np.exp(1j * (th[near_z][None, :] - ths[:, None])))
        inside = np.abs(dth) <= width
        ext[i] = np.where(inside, r[near_z][None, :], 0.0).max(axis=1)
    ext = np.maximum.accumulate(ext, axis=0)  # hang straight down from the widest point
    if closed:  # smooth a little around the ring
        ext = np.maximum(ext, 0.5 * (np.roll(ext, 1, 1) + np.roll(ext, -1, 1)))
    drop = (z_top - zs)[:, None]
    wobble = 1.0 + 0.03 * np.sin(ths[None, :] * rng.integers(5, 9) + rng.uniform(0, 6.3)) * (
        drop / max(z_top - z_bottom, 1e-6))
    outer_r = (ext + gap + thickness + flare * drop) * wobble
    inner_r = outer_r - thickness
    grid = []
    for rr in (outer_r, inner_r):
        x = center_xy[0] + rr * np.cos(ths)[None, :]
        y = center_xy[1] + rr * np.sin(ths)[None, :]
        grid.append(np.stack([x, y, np.broadcast_to(zs[:, None], x.shape)], -1))
    verts = np.concatenate([g.reshape(-1, 3) for g in grid])
    n_ring = n_theta
    nt = n_theta if closed else n_theta - 1

    def quads(base: int, flip: bool) -> list[list[int]]:
        out = []
        for i in range(nz - 1):
            for j in range(nt):
                a = base + i * n_ring + j
                b = base + i * n_ring + (j + 1) % n_ring
                c, d = a + n_ring, b + n_ring
                tri = [[a, c, b], [b, c, d]]
                out += [t[::-1] for t in tri] if flip else tri
        return out

    off = nz * n_ring
    faces = quads(0, False) + quads(off, True)
    last = (nz - 1) * n_ring
    for j in range(nt):  # stitch the hem (bottom ring) between the walls
        a, b = last + j, last + (j + 1) % n_ring
        faces += [[a, b, b + off], [a, b + off, a + off]]
    if not closed:  # stitch the side edges
        for i in range(nz - 1):
            for j in (0, n_ring - 1):
                a, c = i * n_ring + j, (i + 1) * n_ring + j
                tri = [[a, a + off, c], [c, a + off, c + off]]
                faces += tri if j == 0 else [t[::-1] for t in tri]
    faces = np.asarray(faces, dtype=np.int64)
    # orient the walls outward by the majority sign of the normals vs the radial direction
    fn = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    radial = verts[faces].mean(1)
    radial[:, :2] -= center_xy
    radial[:, 2] = 0
    if np.sum(np.einsum("ij,ij->i", fn[: len(faces) // 2], radial[: len(faces) // 2]) > 0) < \
            len(faces) // 4:
        faces = faces[:, ::-1]
    nn = cKDTree(info.rest).query(verts)[1]
    return Shell(verts, faces, bone_idx[nn], bone_w[nn], material)


def build_template(subject: Subject, seed: int = 0) -> ClothedTemplate:
    """Build a subject's clothed rest template (see the module docstring)."""
    m = body_model()
    rng = np.random.default_rng(seed)
    ph = torch.as_tensor(subject.phenotype, dtype=torch.float32).reshape(1, 6)
    with torch.no_grad():
        out = m(phenotype_kwargs=ph)
    rest = out["rest_vertices"][0].cpu().numpy().astype(np.float64)
    heads = out["rest_bone_poses"][0, :, :3, 3].cpu().numpy().astype(np.float64)
    faces = m.faces.cpu().numpy().astype(np.int64)
    idx = m.vertex_bone_indices.cpu().numpy().astype(np.int64)
    w = m.vertex_bone_weights.cpu().numpy().astype(np.float64)
    normals = vertex_normals(rest, faces)
    info = _RestInfo(rest, heads, list(m.bone_labels), idx, w, faces)
    V = len(rest)
    offset = np.zeros(V)
    vertex_material = np.full(V, SKIN)
    parts = face_parts()
    shells: list[Shell] = []
    pelvis_z = heads[info.bi["root"], 2]
    spine_z = heads[info.bi["spine03"], 2]
    hip_z = heads[info.bi["upperleg01.L"], 2]
    waist_z = 0.5 * (pelvis_z + spine_z) + 0.02
    ramp = 0.02
    for gi, g in enumerate(subject.garments):
        mat = 2 + gi
        mem = np.zeros(V)
        d = g.thickness
        if g.kind in ("top", "long_top", "loose_top", "dress"):
            sleeve = {"top": 0.3, "long_top": 0.92, "loose_top": 0.55, "dress": 0.25}[g.kind]
            hem = hip_z - 0.06 if g.kind == "loose_top" else waist_z - 0.05
            mem = _top_membership(info, sleeve, hem, ramp)
            if g.kind == "loose_top":  # soft vertical folds
                ang = np.arctan2(rest[:, 1], rest[:, 0])
                fold = 1.0 + 0.25 * np.sin(ang * rng.integers(6, 10) + rng.uniform(0, 6.3))
                drop = np.clip((spine_z + 0.1 - rest[:, 2]) / 0.4, 0.2, 1.0)
                d = g.thickness * fold * drop
        elif g.kind in ("trousers", "shorts"):
            length = 0.95 if g.kind == "trousers" else 0.33
            mem = _bottom_membership(info, length, waist_z + 0.01, ramp)
        elif g.kind == "skirt":
            mem = _bottom_membership(info, 0.0, waist_z + 0.01, ramp) * (rest[:, 2] > hip_z - 0.05)
        elif g.kind == "long_hair":
            mem = (info.head_v & ~info.face_like()).astype(float)
        offset = np.maximum(offset, mem * d)
        vertex_material = np.where(mem > 0.5, mat, vertex_material)
        if g.kind in ("skirt", "dress"):
            sel = (info.arm["L"] + info.arm["R"] < 0.3) & (rest[:, 2] < waist_z + 0.02)
            knee_z = heads[info.bi["lowerleg01.L"], 2]
            foot_z = heads[info.bi["foot.L"], 2]
            z_bottom = knee_z + (foot_z - knee_z) * (g.length - 0.5) * 2.0 if g.length > 0.5 \
                else hip_z + (knee_z - hip_z) * g.length * 2.0
            center = np.array([0.0, heads[info.bi["root"], 1]])
            top = waist_z - 0.02
            shells.append(_curtain(info, sel, center, top, z_bottom, (0, 0), 0.004,
                                   g.thickness, 0.12, 64, 0.015, True, mat, rng, idx, w))
        if g.kind == "long_hair":
            hz = heads[info.bi["head"]]
            top_z = float(rest[info.head_v, 2].max())
            sel = (info.arm["L"] + info.arm["R"] < 0.3) & (rest[:, 2] > hz[2] - 0.5)
            neck_z = heads[info.bi["neck01"], 2]
            z_bottom = neck_z - 0.05 - 0.35 * g.length
            center = hz[:2] + np.array([0.0, 0.01])
            span = np.radians(75.0)
            shells.append(_curtain(info, sel, center, top_z - 0.03, z_bottom,
                                   (np.pi / 2 - span, np.pi / 2 + span), 0.006, g.thickness,
                                   0.02, 40, 0.015, False, mat, rng, idx, w))
    fm = vertex_material[faces]
    face_mat = np.where((fm == fm[:, :1]).all(1), fm[:, 0], np.max(fm, axis=1))
    face_mat = np.where(parts["eyes"], EYES, face_mat)
    all_mat = [face_mat] + [np.full(len(s.faces), s.material) for s in shells]
    tpl = ClothedTemplate(subject, rest, normals, offset, faces, shells,
                          np.concatenate(all_mat).astype(np.int32))
    tpl.bone_idx, tpl.bone_w = idx, w
    tpl.phenotype = ph
    tpl.rest_clothed = np.concatenate([rest + offset[:, None] * normals]
                                      + [s.vertices for s in shells])
    return tpl


def default_subjects(seed: int = 0) -> list[Subject]:
    """A varied cast (phenotypes and outfits), deterministic from `seed`."""
    rng = np.random.default_rng(seed)

    def ph(g: float, a: float) -> tuple[float, ...]:
        return (g, a, *np.round(rng.uniform(0.25, 0.75, 4), 3).tolist())

    return [
        Subject("ana", ph(0.1, 0.45), (
            Garment("top", 0.006, "stripes", ((30, 60, 160), (230, 230, 230))),
            Garment("trousers", 0.012, "solid", ((40, 40, 50),)),
            Garment("long_hair", 0.015, "solid", ((60, 35, 20),), length=0.6)),
            skin=(225, 180, 150)),
        Subject("ben", ph(0.9, 0.5), (
            Garment("loose_top", 0.025, "print", ((200, 170, 40), (120, 30, 30))),
            Garment("shorts", 0.012, "solid", ((70, 90, 60),))), skin=(150, 100, 70)),
        Subject("cleo", ph(0.05, 0.35), (
            Garment("dress", 0.008, "dots", ((150, 30, 90), (240, 220, 230)), length=0.4),),
            skin=(95, 60, 45)),
        Subject("dev", ph(0.85, 0.6), (
            Garment("long_top", 0.008, "checker", ((30, 120, 110), (20, 60, 60))),
            Garment("trousers", 0.015, "solid", ((30, 40, 80),))), skin=(200, 150, 110)),
        Subject("eli", ph(0.4, 0.4), (
            Garment("top", 0.005, "solid", ((230, 230, 235),)),
            Garment("skirt", 0.006, "stripes", ((90, 40, 140), (40, 20, 60)), length=0.5)),
            skin=(240, 200, 170)),
    ]
