"""The body being fitted: anny with a pose per frame and one phenotype (`BodyModel`), and
the `Avatar` a fit hands on."""

from __future__ import annotations

import numpy as np
import roma
import torch

from doppel.media import Frames
from worker.body import model as body
from worker.body.avatar import Avatar, naked_avatar
from worker.render.camera import Camera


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


def to_avatar(model: BodyModel, frames: Frames, used: np.ndarray, cam: Camera) -> Avatar:
    m = model.m
    with torch.no_grad():
        out = model()
    return naked_avatar(m, out, cam, frames.indices[used], used, frames.fps,
                        model.phenotype().detach().numpy())
