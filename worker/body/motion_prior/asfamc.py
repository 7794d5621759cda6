"""The CMU motion-capture formats: ASF (skeleton) and AMC (joint angles per frame).

ASF gives each bone's rest direction (unit, the ASF's world: Y up, the body's left at +X,
facing +Z), its length and its local axes (`axis` Euler angles, degrees, applied X then
Y then Z about fixed axes); AMC gives per frame the Euler angles (degrees) of the dofs
each bone names. A bone's world rotation relative to rest is that of its parent times
C M C^-1, C its axes and M its frame's rotation (the convention of the CMU tools).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class Bone:
    """direction: (3,) unit, ASF world; axis: (3, 3) the bone's local axes C; dof: the
    rotational dofs AMC gives for it, in order (e.g. ("rx", "rz"))."""

    name: str
    direction: np.ndarray
    axis: np.ndarray
    dof: tuple[str, ...]


@dataclass(frozen=True)
class Skeleton:
    """bones by name (the root included, direction 0); parent: bone -> parent bone."""

    bones: dict[str, Bone]
    parent: dict[str, str]
    order: tuple[str, ...]
    """Bones with every parent before its children, the root first."""


def _euler(deg: np.ndarray) -> np.ndarray:
    """(..., 3) degrees about fixed X, Y, Z (in that order) -> (..., 3, 3)."""
    return Rotation.from_euler("xyz", np.reshape(deg, (-1, 3)), degrees=True).as_matrix() \
        .reshape(*np.shape(deg)[:-1], 3, 3)


def read_asf(path: Path) -> Skeleton:
    lines = [ln.strip() for ln in Path(path).read_text().replace("\r", "").splitlines()]
    bones: dict[str, Bone] = {}
    parent: dict[str, str] = {}
    section = ""
    cur: dict = {}
    for ln in lines:
        if not ln or ln.startswith("#"):
            continue
        if ln.startswith(":"):
            section = ln.split()[0]
            if section == ":root":
                cur = {"name": "root", "direction": np.zeros(3), "dof": ()}
            continue
        words = ln.split()
        if section == ":root":
            if words[0] == "orientation":
                cur["axis"] = _euler(np.array(words[1:4], float))
                bones["root"] = Bone("root", cur["direction"], cur["axis"], ("rx", "ry", "rz"))
        elif section == ":bonedata":
            if words[0] == "begin":
                cur = {"dof": ()}
            elif words[0] == "name":
                cur["name"] = words[1]
            elif words[0] == "direction":
                cur["direction"] = np.array(words[1:4], float)
            elif words[0] == "axis":
                cur["axis"] = _euler(np.array(words[1:4], float))
            elif words[0] == "dof":
                cur["dof"] = tuple(w.lower() for w in words[1:])
            elif words[0] == "end":
                d = cur["direction"]
                bones[cur["name"]] = Bone(cur["name"], d / (np.linalg.norm(d) + 1e-12),
                                          cur["axis"], cur["dof"])
        elif section == ":hierarchy" and words[0] not in ("begin", "end"):
            for child in words[1:]:
                parent[child] = words[0]
    order = ["root"]
    while len(order) < len(bones):
        order += [b for b in bones if b not in order and parent.get(b) in order]
    return Skeleton(bones, parent, tuple(order))


def read_amc(path: Path) -> dict[str, np.ndarray]:
    """Per bone, its dof values per frame (F, n) (degrees; the root's first 3 are its
    translation in ASF length units)."""
    rows: dict[str, list[list[float]]] = {}
    for ln in Path(path).read_text().replace("\r", "").splitlines():
        ln = ln.strip()
        if not ln or ln[0] in "#:" or ln.isdigit():
            continue
        words = ln.split()
        rows.setdefault(words[0], []).append([float(w) for w in words[1:]])
    return {k: np.array(v, float) for k, v in rows.items()}


def world_rotations(sk: Skeleton, motion: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Each bone's world rotation relative to its rest, per frame: (F, 3, 3), ASF world."""
    n = len(motion["root"])
    out: dict[str, np.ndarray] = {}
    for name in sk.order:
        b = sk.bones[name]
        deg = np.zeros((n, 3))
        vals = motion.get(name)
        if name == "root":
            deg = vals[:, 3:6]
        elif vals is not None:
            for k, d in enumerate(b.dof):
                deg[:, "xyz".index(d[1])] = vals[:, k]
        local = b.axis @ _euler(deg) @ b.axis.T
        out[name] = local if name == "root" else out[sk.parent[name]] @ local
    return out
