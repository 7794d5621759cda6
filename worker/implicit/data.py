"""Training data for the implicit network: random clothed anny subjects of the bench's
kind (`worker.bench.subjects`: phenotypes, skin tones, garments with the bench's
patterns, static poses with random joint turns) rendered as the bench renders its photos
(`worker.bench.appearance`: shading, backgrounds, noise) from random directions all
around, with the true clothed surface's occupancy at points near it.

The network's inputs come from the photo, its person mask and a stand-in for the fitted
body: the naked body in a slightly different pose (each joint turned by up to
`FIT_TURN_DEG`), scaled by up to `FIT_SCALE` and shifted by up to `FIT_SHIFT_M`, as a
one-photo fit is off.
Occupancy: inside the clothed body surface (the body pushed out by the garments'
thickness), or within `SHELL_M` of a garment sheet (skirts, dresses, hair).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from worker.bench import appearance as A
from worker.bench import motion as Mo
from worker.bench import subjects as S
from worker.bench.metrics import Surface
from worker.implicit.features import Scene, make_scene
from worker.render.camera import Camera, look_at_camera
from worker.render.raster import Fragments, rasterize, vertex_normals

SIZE = (256, 384)  # photo width, height (the bench's small preset)
POINTS = 4000  # occupancy samples per photo
SHELL_M = 0.012  # a garment sheet's half thickness for occupancy, metres
FIT_SHIFT_M = 0.03  # the stand-in fit is moved by up to this much per axis, metres
FIT_SCALE = 0.03  # ... scaled about its centre by up to this share
FIT_TURN_DEG = 6.0  # ... each joint turned by about this much (normal, per axis)
POSE_TURN_DEG = 10.0  # the true pose: each limb joint turned by about this much
PATTERNS = ("solid", "solid", "stripes", "checker", "dots", "print")
LIMB_JOINTS = ("upperarm01", "lowerarm01", "upperleg01", "lowerleg01", "spine01", "neck01")
TOPS = ("top", "long_top", "loose_top")
BOTTOMS = ("trousers", "shorts", "skirt")


def _colours(rng: np.random.Generator) -> tuple[tuple[int, int, int], ...]:
    return tuple(tuple(int(c) for c in rng.integers(20, 240, 3)) for _ in range(2))


def random_subject(rng: np.random.Generator, name: str) -> S.Subject:
    """A random person: phenotype uniform in 0.1..0.9 (height 0.2..0.8), a skin tone, a
    top and a bottom (or a dress) each with a random pattern and colours, sometimes long
    hair; thicknesses as the bench's cast (5-30 mm)."""
    ph = tuple(np.round(rng.uniform(0.1, 0.9, 6), 3).tolist())
    ph = (*ph[:4], float(np.round(rng.uniform(0.2, 0.8), 3)), ph[5])
    skin = tuple(int(c) for c in np.array([224, 172, 140]) * rng.uniform(0.35, 1.1))
    skin = tuple(min(255, c) for c in skin)
    if rng.random() < 0.2:
        garments = [S.Garment("dress", float(rng.uniform(0.005, 0.012)),
                              str(rng.choice(PATTERNS)), _colours(rng),
                              length=float(rng.uniform(0.3, 0.6)))]
    else:
        top = str(rng.choice(TOPS))
        bot = str(rng.choice(BOTTOMS))
        garments = [S.Garment(top, float(rng.uniform(0.005, 0.03)), str(rng.choice(PATTERNS)),
                              _colours(rng)),
                    S.Garment(bot, float(rng.uniform(0.005, 0.018)),
                              str(rng.choice(PATTERNS)), _colours(rng),
                              length=float(rng.uniform(0.3, 0.6)))]
    if rng.random() < 0.3:
        hair = tuple(int(c) for c in rng.integers(15, 120, 3))
        garments.append(S.Garment("long_hair", 0.015, "solid", (hair,),
                                  length=float(rng.uniform(0.3, 0.7))))
    return S.Subject(name, ph, tuple(garments), skin)


def turn_joints(poses: np.ndarray, bones: list[int], sigma_deg: float,
                rng: np.random.Generator) -> np.ndarray:
    """A copy of poses (1, J, 4, 4) with the rotations of `bones` each turned by a random
    rotation (its rotation vector normal, `sigma_deg` degrees per axis)."""
    from scipy.spatial.transform import Rotation

    out = np.array(poses, np.float64, copy=True)
    R = Rotation.from_rotvec(np.radians(rng.normal(0, sigma_deg, (len(bones), 3)))).as_matrix()
    out[0, bones, :3, :3] = R @ out[0, bones, :3, :3]
    return out


def posed(subject: S.Subject, count: int, rng: np.random.Generator, seed: int = 0
          ) -> Iterator[tuple[S.ClothedTemplate, S.Frame, S.Frame, np.ndarray]]:
    """`count` random static poses of `subject` (each limb joint turned by about
    `POSE_TURN_DEG`): yields (template, frame, stand_in, lift): the subject's template, the
    true posed frame, the stand-in fitted body's frame (every body joint turned by about
    `FIT_TURN_DEG` more) and the lift (3,) metres that stands the naked body on the floor.
    Each pose is drawn from rng before the caller draws that view's camera."""
    tpl = S.build_template(subject, seed)
    m = S.body_model()
    rig = Mo.Rig(m.bone_labels, np.zeros((len(m.bone_labels), 3)))
    limbs = [i for i, b in enumerate(m.bone_labels) if b.split(".")[0] in LIMB_JOINTS]
    body_bones = [i for i, b in enumerate(m.bone_labels) if i > 0 and "finger" not in b
                  and b.split(".")[0] not in S.HEAD_BONES]
    for _ in range(count):
        pose = Mo.static_pose(rig, str(rng.choice(Mo.STATIC_POSES)))
        pose = turn_joints(pose, limbs, POSE_TURN_DEG, rng)
        fr, stand = tpl.pose(np.concatenate([pose, turn_joints(pose, body_bones, FIT_TURN_DEG,
                                                               rng)]))
        yield tpl, fr, stand, np.array([0.0, 0.0, -fr.naked[:, 2].min()])


def random_photo(tpl: S.ClothedTemplate, clothed: np.ndarray, faces: np.ndarray,
                 rng: np.random.Generator, size: tuple[int, int],
                 distance_m: tuple[float, float], height_m: tuple[float, float],
                 target_z_m: float | tuple[float, float], fov_deg: tuple[float, float],
                 ambient: tuple[float, float]) -> tuple[Camera, Fragments, np.ndarray]:
    """A photo of the clothed mesh (V, 3) metres, world (z up) from a random direction:
    a camera at a distance and height drawn from the ranges, aimed at the height
    `target_z_m` (a range: drawn), with a vertical field of view from `fov_deg`; a random
    light (ambient share from `ambient`), a random background. size: (width, height) px.
    Returns (camera, the mesh's fragments, the photo (H, W, 3) uint8). The draws from
    `rng` come in one fixed order, so a seed gives the same photos."""
    a = np.radians(rng.uniform(-180, 180))
    dist, height = rng.uniform(*distance_m), rng.uniform(*height_m)
    eye = np.array([dist * np.sin(a), -dist * np.cos(a), height])
    target = rng.uniform(*target_z_m) if isinstance(target_z_m, tuple) else target_z_m
    cam = look_at_camera(eye, [0.0, 0.0, target], *size, fov_y_deg=rng.uniform(*fov_deg))
    frags = rasterize(clothed, faces, cam)
    light = A.Lighting(tuple(rng.uniform([-1, -1.5, 0.3], [1, -0.3, 1.5]).tolist()),
                       float(rng.uniform(*ambient)))
    bg = A.background(str(rng.choice(["wall", "image"])), *size, int(rng.integers(1 << 30)))
    col = A.shade(frags, tpl, clothed, faces, cam, light)
    photo = A.finish(np.where(frags.mask[..., None], col, bg), int(rng.integers(1 << 30)))
    return cam, frags, photo


def stand_in_fit(naked: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The naked body (V, 3) metres as a fit might have it: scaled about its centre by up
    to `FIT_SCALE` and moved by up to `FIT_SHIFT_M` per axis."""
    c = naked.mean(0)
    fit = c + (naked - c) * (1 + rng.uniform(-FIT_SCALE, FIT_SCALE))
    return fit + rng.uniform(-FIT_SHIFT_M, FIT_SHIFT_M, 3)


@dataclass
class Sample:
    """One training photo: the scene the network sees, its query points (camera
    coordinates, metres, (N, 3)) and their true occupancy (N,) bool."""

    scene: Scene
    points: np.ndarray
    occupied: np.ndarray


def photos(subject: S.Subject, views: int, rng: np.random.Generator, seed: int = 0
           ) -> list[Sample]:
    """`views` photos of `subject`, each in a random static pose (limb joints turned at
    random) from a random direction, under a random light, on a random background."""
    out = []
    for tpl, fr, stand, lift in posed(subject, views, rng, seed):
        clothed = fr.clothed + lift
        cam, frags, photo = random_photo(tpl, clothed, fr.faces, rng, SIZE, (2.8, 3.5),
                                         (0.9, 1.5), 0.85, (36, 48), (0.25, 0.5))
        mask = frags.mask
        fit = cam.to_camera(stand_in_fit(stand.naked + lift, rng))
        sc = make_scene(fit, tpl.body_faces, tpl.rest, cam.K, mask, photo)
        pts, occ = occupancy_samples(cam.to_camera(clothed), fr.faces, len(tpl.rest),
                                     tpl.body_faces, sc, rng)
        out.append(Sample(sc, pts, occ))
    return out


def occupancy_samples(clothed: np.ndarray, faces: np.ndarray, body_vertices: int,
                      body_faces: np.ndarray, sc: Scene, rng: np.random.Generator,
                      count: int = POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Query points near the clothed surface (60 % within ~1.5 cm, 30 % within ~5 cm,
    10 % anywhere in the scene's box) and their occupancy. clothed: (V + S, 3) camera
    coordinates, its first `body_vertices` the clothed body (faces `body_faces`), the rest
    the garment sheets (`faces` covers all)."""
    n1, n2 = int(0.6 * count), int(0.3 * count)
    surf, _ = Surface(clothed, faces).sample(n1 + n2, int(rng.integers(1 << 30)))
    sig = np.r_[np.full(n1, 0.015), np.full(n2, 0.05)][:, None]
    near = surf + rng.normal(size=surf.shape) * sig
    box = rng.uniform(sc.lo, sc.hi, (count - n1 - n2, 3))
    pts = np.concatenate([near, box])
    return pts, occupied(pts, clothed, body_vertices, body_faces)


def occupied(points: np.ndarray, clothed: np.ndarray, body_vertices: int,
             body_faces: np.ndarray) -> np.ndarray:
    """(N,) bool: inside the clothed body (nearest-vertex normal sign) or within `SHELL_M`
    of a garment sheet's vertex."""
    body = clothed[:body_vertices]
    n = vertex_normals(body, body_faces)
    d, i = cKDTree(body).query(points, workers=1)
    inside = np.einsum("nk,nk->n", points - body[i], n[i]) < 0
    if len(clothed) > body_vertices:
        ds, _ = cKDTree(clothed[body_vertices:]).query(points, workers=1)
        inside |= ds < SHELL_M
    return inside
