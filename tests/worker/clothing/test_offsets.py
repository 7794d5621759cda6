"""Where offsets may grow, and the mesh operators the shape solver uses."""

from __future__ import annotations

import numpy as np
import torch

from worker.body import model as body
from worker.clothing import offsets


def rest_mesh():
    m = body.model()
    out = m(pose_parameters=torch.eye(4).repeat(1, len(m.bone_labels), 1, 1))
    return out["rest_vertices"][0].numpy(), m.faces.numpy().astype(np.int64)


def test_regions_keep_face_and_hands_fixed_but_let_hair_grow():
    rest, faces = rest_mesh()
    reg = offsets.regions(rest, faces)
    assert reg.hands.sum() > 500 and reg.face.sum() > 200
    assert not (reg.free & reg.hands).any() and not (reg.free & reg.face).any()
    top = rest[:, 2].argmax()  # the crown of the head: hair grows there
    assert reg.free[top]
    assert reg.free.mean() > 0.45  # measured 0.53: the hands hold many vertices


def test_laplacian_annihilates_constants_and_mirror_is_an_involution():
    rest, faces = rest_mesh()
    lap = offsets.laplacian(faces, len(rest))
    ones = torch.ones(len(rest), 1)
    assert torch.sparse.mm(lap, ones).abs().max() < 1e-5
    mir = offsets.mirror_map(rest)
    assert (mir[mir] == np.arange(len(rest))).mean() > 0.95
    assert np.abs(rest[mir, 0] + rest[:, 0]).mean() < 0.002
