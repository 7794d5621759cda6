"""anny's 52 facial actions (the ARKit blendshape set: browDownLeft ... tongueOut) as linear
vertex deltas on the default topology, and a captured face's expression track.

anny's facial actions are additive rest-pose blendshapes: measured here, the delta of an
action is the same for every phenotype to 0.0002 mm, and they move 3536 of the 13718
vertices (at most 34 mm, jawOpen). So one (52, V, 3) table serves every avatar, and a
face in frame t is ``rest + offsets + weights[t] @ deltas``: what glTF morph targets hold.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch


@functools.lru_cache(maxsize=1)
def action_deltas() -> tuple[tuple[str, ...], np.ndarray]:
    """(labels (52,), deltas (52, V, 3) float32 metres, anny world) of anny's facial
    actions on the default rig and topology (its model with ``facial_actions="all"``;
    the first call builds anny's cache for it)."""
    import anny

    m = anny.Anny(skinning_method="lbs", facial_actions="all").to(dtype=torch.float32)
    labels = tuple(m.facial_action_labels)
    with torch.no_grad():
        base = m()["rest_vertices"][0]
        eye = torch.eye(len(labels))
        out = m(facial_actions=eye)["rest_vertices"]
    return labels, (out - base).cpu().numpy().astype(np.float32)


@dataclass(frozen=True)
class Expressions:
    """A face's facial actions over a clip.

    names: K action labels (anny's, a subset or all 52, in anny's order).
    deltas: (K, V, 3) float32 metres, rest-pose vertex deltas of each action at weight 1
        (V: the avatar's vertices).
    weights: (T, K) float32 in 0..1, each frame's action weights.
    fps: frames a second of `weights`.
    """

    names: tuple[str, ...]
    deltas: np.ndarray
    weights: np.ndarray
    fps: float

    @property
    def num_frames(self) -> int:
        return int(self.weights.shape[0])

    def offsets(self) -> np.ndarray:
        """(T, V, 3) float32 metres: each frame's expression as rest-pose offsets."""
        return np.einsum("tk,kvc->tvc", self.weights, self.deltas).astype(np.float32)

    def subset(self, vertices: np.ndarray) -> Expressions:
        """The same track on the vertices `vertices` ((V',) int) of the mesh."""
        return Expressions(self.names, self.deltas[:, vertices], self.weights, self.fps)
