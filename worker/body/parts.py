"""Body-part labels of anny's vertices: the one place both multi-view halves read them from.

The 14 parts follow seed 002's Sec. 5.1 scheme (head, torso, upper/lower arms, hands,
upper/lower legs, feet). A vertex belongs to the part that holds most of its skinning
weight: anny's bones are grouped into parts by name (`part_of_bone`), the weights of each
vertex summed per part (`vertex_parts`). Which parts touch (`adjacency`) comes from the
skeleton: a bone whose parent lies in another part joins the two.

`REGULARISATION` is the multiplier of the smoothness weight per part: seed 002 Sec. 5.2 uses
3x on the hands and 5x on the face (here the whole head part); we add 3x on the feet, whose
masks at the floor are the least reliable (shadows, the floor itself): on the real Pose2Sim
capture the feet came out crumpled at 1x.
"""

from __future__ import annotations

import functools

import numpy as np

PARTS: tuple[str, ...] = (
    "head", "torso", "upperarm.L", "upperarm.R", "lowerarm.L", "lowerarm.R", "hand.L",
    "hand.R", "upperleg.L", "upperleg.R", "lowerleg.L", "lowerleg.R", "foot.L", "foot.R",
)
PART_INDEX: dict[str, int] = {p: i for i, p in enumerate(PARTS)}
BACKGROUND = -1  # label of pixels / points outside the person

REGULARISATION: dict[str, float] = {"head": 5.0, "hand.L": 3.0, "hand.R": 3.0,
                                    "foot.L": 3.0, "foot.R": 3.0}

# bone-name stem (before ".L"/".R") -> part stem; anything not listed is torso.
_STEM_PART = {
    "neck01": "head", "neck02": "head", "neck03": "head", "head": "head", "eye": "head",
    "shoulder01": "upperarm", "upperarm01": "upperarm", "upperarm02": "upperarm",
    "lowerarm01": "lowerarm", "lowerarm02": "lowerarm", "wrist": "hand",
    "upperleg01": "upperleg", "upperleg02": "upperleg",
    "lowerleg01": "lowerleg", "lowerleg02": "lowerleg", "foot": "foot",
}
_PREFIX_PART = (("finger", "hand"), ("metacarpal", "hand"), ("toe", "foot"))

# RGB 0-255 per part for previews (background black).
PALETTE = np.array([
    (230, 200, 60), (70, 110, 200), (220, 70, 60), (60, 170, 90), (240, 140, 70),
    (90, 200, 170), (250, 90, 200), (160, 230, 80), (150, 80, 200), (200, 130, 230),
    (80, 200, 230), (230, 230, 140), (120, 70, 40), (40, 100, 60)], np.uint8)


def part_of_bone(name: str) -> int:
    """Part index (into PARTS) of an anny bone name such as 'lowerarm01.L' or 'toe2-3.R'."""
    stem, _, side = name.partition(".")
    part = _STEM_PART.get(stem)
    if part is None:
        part = next((p for pre, p in _PREFIX_PART if stem.startswith(pre)), "torso")
    if part in ("head", "torso"):
        return PART_INDEX[part]
    if side not in ("L", "R"):
        raise ValueError(f"bone {name!r} of a sided part has no side")
    return PART_INDEX[f"{part}.{side}"]


def bone_parts(bone_labels: list[str] | tuple[str, ...]) -> np.ndarray:
    """(B,) int64 part index of every bone."""
    return np.array([part_of_bone(n) for n in bone_labels], np.int64)


def vertex_parts(skin_indices: np.ndarray, skin_weights: np.ndarray,
                 bone_labels: list[str] | tuple[str, ...]) -> np.ndarray:
    """(V,) int8 part of each vertex: the part holding most of its skinning weight.

    skin_indices, skin_weights: (V, K) bone influences (as in `worker.body.avatar.Avatar`).
    """
    bp = bone_parts(bone_labels)
    V = len(skin_indices)
    share = np.zeros((V, len(PARTS)))
    rows = np.repeat(np.arange(V), skin_indices.shape[1])
    np.add.at(share, (rows, bp[np.asarray(skin_indices).ravel()]),
              np.asarray(skin_weights, np.float64).ravel())
    return share.argmax(1).astype(np.int8)


def face_parts(faces: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(F,) int8 part of each triangle: the label most of its corners share (the first
    corner's when all three differ). faces: (F, 3); labels: (V,) vertex parts."""
    lab = np.asarray(labels)[np.asarray(faces)]
    out = lab[:, 0].copy()
    two = lab[:, 1] == lab[:, 2]
    out[two] = lab[two, 1]
    return out.astype(np.int8)


def adjacency(bone_labels: list[str] | tuple[str, ...], bone_parents: np.ndarray) -> np.ndarray:
    """(P, P) bool: parts that touch (a bone and its parent in different parts), and each
    part with itself."""
    bp = bone_parts(bone_labels)
    adj = np.eye(len(PARTS), dtype=bool)
    for b, parent in enumerate(np.asarray(bone_parents)):
        if parent >= 0:
            adj[bp[b], bp[parent]] = adj[bp[parent], bp[b]] = True
    return adj


def regularisation(labels: np.ndarray) -> np.ndarray:
    """(N,) float64 smoothness multiplier per labelled item (1 for most parts)."""
    mult = np.ones(len(PARTS))
    for name, k in REGULARISATION.items():
        mult[PART_INDEX[name]] = k
    return mult[np.asarray(labels, np.int64)]


@functools.lru_cache(maxsize=1)
def anny_vertex_parts() -> np.ndarray:
    """(V,) int8 parts of anny's default topology (13718 vertices)."""
    from worker.body import model as body

    m = body.model()
    return vertex_parts(m.vertex_bone_indices.cpu().numpy(),
                        m.vertex_bone_weights.cpu().numpy(), list(m.bone_labels))


def colorize(label_map: np.ndarray) -> np.ndarray:
    """Part label map (..., ) int -> (..., 3) uint8 RGB preview, background black."""
    lab = np.asarray(label_map)
    out = np.zeros(lab.shape + (3,), np.uint8)
    fg = lab >= 0
    out[fg] = PALETTE[lab[fg]]
    return out
